"""Training the Direct method (McHutchon 2014 §3.5; ``docs/direct-method.md``): a parametric
pseudo-data GP dynamics model and the observation / process noise, learnt from noisy
observations alone.

:func:`train_direct` initialises (:mod:`algorithms.core.direct_init`), then minimises the
objective (:mod:`algorithms.core.direct_params`) with scipy's L-BFGS-B in the coordinates of
:mod:`algorithms.core.direct_coordinates`, on ``DirectConfig.workers`` processes
(:mod:`algorithms.core.direct_workers`).

The prior on ``x_1`` is the caller's ``N(m0, S0)``. Pass the task's known initial-state
distribution: with the default ``N(mean_r z_1, I)`` (a warning says so) the optimiser can end
in a poor local optimum where the filter follows the noisy velocity observations and the
camera noise is learnt far too small; an informative prior makes the first observations pin
the camera noise (``docs/direct-method.md``).
"""

from __future__ import annotations

import contextlib
import time
import warnings
from dataclasses import dataclass, fields

import jax.numpy as jnp
import numpy as np

from algorithms.core.direct_config import DirectConfig
from algorithms.core.direct_coordinates import (
    _as_numpy,
    _loss_and_gradient,
    _objective_data,
    _split_coordinates,
    _template_coordinates,
    _training_coordinates,
    coordinate_scales,
)
from algorithms.core.direct_init import DirectWarmStart, _initial_params, default_prior
from algorithms.core.direct_params import DirectParams, direct_model, noise_covariances
from algorithms.core.direct_workers import DirectWorkerPool, padded_shard, shard_bounds
from algorithms.core.frames import checked_frame_flags
from algorithms.core.gp import GPModel
from algorithms.core.optimize import LBFGSConfig, minimize


@dataclass(frozen=True)
class DirectResult:
    """Outcome of :func:`train_direct`.

    Attributes:
        model: the learnt dynamics :class:`GPModel` (inputs = pseudo-inputs ``(Nbar, d)``;
            ``noise_var`` is its pseudo-noise ``sigma_bar^2``, not the process noise: that is
            ``Sw``).
        params: the learnt :class:`DirectParams`. pseudo_inputs: ``(Nbar, d)``.
        Seps: ``(D, D)`` diagonal observation-noise covariance. Sw: ``(D, D)`` process noise.
        obs_noise_std: ``(D,)`` ``sigma_eps``. process_noise_std: ``(D,)`` ``sigma_w``.
        m0, S0: the prior ``N(m0, S0)`` on ``x_1`` that was used.
        ar_model: the autoregressive FITC GP of the initialisation (None with ``init_model``).
        initial_params: the :class:`DirectParams` the optimiser started from.
        loss_history: ``(iterations + 1,)`` loss at the start and after each L-BFGS iteration.
        iterations: L-BFGS-B iterations run. evaluations: objective evaluations (value and
            gradient) of the optimiser. message: the optimiser's termination message.
        init_time_s: seconds spent in the initialisation (AR GP fit included).
        first_evaluation_s: seconds of the first objective evaluation, which includes compiling
            the objective (or waiting for the workers to finish compiling it).
        wall_time_s: seconds of the whole call (compilation, initialisation and optimisation).
    """

    model: GPModel
    params: DirectParams
    pseudo_inputs: np.ndarray
    Seps: np.ndarray
    Sw: np.ndarray
    obs_noise_std: np.ndarray
    process_noise_std: np.ndarray
    m0: np.ndarray
    S0: np.ndarray
    ar_model: GPModel | None
    initial_params: DirectParams
    loss_history: np.ndarray
    iterations: int
    evaluations: int
    message: str
    init_time_s: float
    first_evaluation_s: float
    wall_time_s: float

    @property
    def final_loss(self) -> float:
        return float(self.loss_history[-1])


def _validate_data(Z, U, m0, S0):
    Z = np.asarray(Z, dtype=np.float64)
    U = np.asarray(U, dtype=np.float64)
    if Z.ndim != 3 or U.ndim != 3:
        raise ValueError(f"Z must be (R, T, D) and U (R, T-1, F); got {Z.shape}, {U.shape}")
    R, T, D = Z.shape
    if T < 2 or U.shape[:2] != (R, T - 1):
        raise ValueError(
            f"U must be (R, T-1, F) = ({R}, {T - 1}, F) for Z {Z.shape}; got {U.shape}"
        )
    use_default_prior = m0 is None and S0 is None
    if use_default_prior:
        m0, S0 = default_prior(Z)
    elif m0 is None or S0 is None:
        raise ValueError("pass both m0 and S0 (the prior on x_1) or neither")
    m0 = np.asarray(m0, dtype=np.float64)
    S0 = np.asarray(S0, dtype=np.float64)
    if m0.shape != (D,) or S0.shape != (D, D):
        raise ValueError(f"m0 must be ({D},) and S0 ({D}, {D}); got {m0.shape}, {S0.shape}")
    for name, value in (("Z", Z), ("U", U), ("m0", m0), ("S0", S0)):
        if not np.all(np.isfinite(value)):
            raise ValueError(f"{name} contains NaN or inf")
    if np.any(np.linalg.eigvalsh(0.5 * (S0 + S0.T)) <= 0):
        raise ValueError("S0 must be symmetric positive definite")
    if use_default_prior:
        warnings.warn(
            "train_direct without a prior on x_1 (m0, S0): using N(mean of z_1, I), with which "
            "the observation noise can end in a poor local optimum (see the docstring of "
            "algorithms.core.direct_train); pass the task's initial-state distribution",
            UserWarning, stacklevel=3,
        )
    return Z, U, m0, S0


def _check_finite_params(name: str, params: DirectParams) -> None:
    for f in fields(params):
        if not bool(jnp.all(jnp.isfinite(getattr(params, f.name)))):
            raise ValueError(f"{name}: parameter {f.name} is not finite")


def train_direct(
    Z,
    U,
    config: DirectConfig | None = None,
    *,
    m0=None,
    S0=None,
    seed: int = 0,
    init_model: GPModel | None = None,
    warm_start: DirectWarmStart | None = None,
    pad_to: int | None = None,
    prior_mean=None,
    valid=None,
) -> DirectResult:
    """Learn the dynamics GP and the noise of noisy trajectories by the Direct method.

    Args:
        Z: ``(R, T, D)`` observations ``z_1..z_T`` of ``R`` trajectories (equal lengths).
        U: ``(R, T-1, F)`` actions ``u_1..u_{T-1}``.
        config: :class:`DirectConfig` (defaults if None).
        m0, S0: ``(D,)``, ``(D, D)`` prior on ``x_1``; default :func:`default_prior`.
        seed: seed of the AR GP fit (inducing-input selection and restarts).
        init_model: a GP on ``(x_t, u_t) -> x_{t+1}`` to initialise from instead of fitting
            the AR FITC GP: its inputs become the pseudo-inputs, its predictive means there the
            pseudo-targets, and its ``noise_var``, taken as the GP's own noise (as an AR GP's),
            is split equally between observation and process noise. A Direct model's
            ``noise_var`` is its small pseudo-noise, so to start from an earlier Direct fit
            pass ``warm_start`` instead, which keeps its learnt observation and process noise.
        warm_start: a :class:`DirectWarmStart` from an earlier fit (instead of the AR
            initialisation; ``init_model`` is then ignored; with ``refresh_pseudo_inputs=False``
            the earlier pseudo-inputs are kept).
        pad_to: pad the data to this many trajectories (weight 0), and the AR fit's data to
            as many transitions, so that trainings on growing data share compiled programs.
        prior_mean: ``(D, d)`` the AR GP's fixed linear mean ``phi`` and so the Direct
            method's starting one (default :func:`identity_mean`; e.g. with Euler terms
            ``position += dt * velocity``).
        valid: ``(R, T)`` bool, which frames a camera that loses frames delivered (None: all).
            A lost frame's reading (the camera holds an older one) enters nowhere: the
            objective adds no term and no update there, the initialisation's AR GP and the
            coordinates' units use only transitions between delivered frames. Its values
            must still be finite.
    Returns: a :class:`DirectResult`.
    Raises: ValueError for mismatched shapes, non-finite data, ``pad_to < R``, flags of
        another shape or without a delivered transition, or a non-finite loss.
    """
    start = time.perf_counter()
    config = DirectConfig() if config is None else config
    Z, U, m0, S0 = _validate_data(Z, U, m0, S0)
    valid = checked_frame_flags(valid, Z.shape[:2], 2, " (a transition to learn from)")
    capacity = Z.shape[0] if pad_to is None else int(pad_to)
    if capacity < Z.shape[0]:
        raise ValueError(f"pad_to = {pad_to} is below the {Z.shape[0]} trajectories")
    bounds = shard_bounds(Z.shape[0], config.workers)
    shard_size = -(-capacity // len(bounds))  # every shard padded to the same size
    with contextlib.ExitStack() as stack:
        pool = template = None
        if len(bounds) > 1:  # started first: the workers compile during the initialisation
            # This process evaluates the first shard, with the barrier.
            template = _template_coordinates(
                Z, U, config, init_model if warm_start is None else warm_start.model, valid)
            pool = stack.enter_context(DirectWorkerPool(
                Z, U, m0, S0, bounds[1:], config.snr_limit, config.snr_power, *template,
                with_barrier=False, shard_size=shard_size, angle_inputs=config.angle_inputs,
                valid=valid,
            ))
        own_shard = padded_shard(Z, U, *bounds[0], shard_size, valid)
        return _train_direct(Z, U, m0, S0, config, seed, init_model, warm_start, capacity,
                             pool, own_shard, template, start, prior_mean, valid)


def _train_direct(
    Z, U, m0, S0, config, seed, init_model, warm_start, capacity, pool, own_shard, template,
    start, prior_mean=None, valid=None
) -> DirectResult:
    static = {"snr_limit": config.snr_limit, "snr_power": config.snr_power,
              "angle_inputs": config.angle_inputs}
    own_data, flags = _objective_data(own_shard.Z, own_shard.U, m0, S0, own_shard.weights,
                                      own_shard.valid)
    if pool is not None:
        # This process's shard (the first, with the barrier), traced now while the workers
        # start; it is compiled (or loaded from the cache) once they have compiled theirs.
        own_program = _loss_and_gradient.lower(*template, *own_data, 1.0, **flags, **static)
    params0, pseudo_inputs0, ar_model = _initial_params(
        Z, U, config, seed, init_model, warm_start, capacity, prior_mean, valid)
    _check_finite_params("initialisation", params0)
    init_time = time.perf_counter() - start

    scales = coordinate_scales(params0, Z, U, config, valid)
    free0, fixed = _training_coordinates(params0, pseudo_inputs0, config, scales)
    first_start = time.perf_counter()  # the first evaluation includes the wait for the workers
    if pool is None:

        def evaluate(free):
            return _loss_and_gradient(free, fixed, *own_data, 1.0, **flags, **static)
    else:
        # The workers answer once they have compiled: with the persistent cache on, this
        # process then loads their program (the shards have equal shapes) instead of compiling.
        pool.set_fixed(_as_numpy(fixed))
        own_program.compile()

        def evaluate(free):
            pool.submit(_as_numpy(free))  # the workers' shards run while this one does
            value, grad = _loss_and_gradient(free, fixed, *own_data, 1.0, **flags, **static)
            value, grad = float(value), {name: np.asarray(g) for name, g in grad.items()}
            other_value, other_grad = pool.collect()
            return value + other_value, {name: g + other_grad[name] for name, g in grad.items()}

    timing = {}

    def timed_evaluate(free):
        result = evaluate(free)
        timing.setdefault("first_evaluation_s", time.perf_counter() - first_start)
        return result

    try:
        result = minimize(timed_evaluate, free0, LBFGSConfig(
            max_iterations=config.max_iterations, history_size=config.history_size,
            tolerance=config.tolerance, gradient_tolerance=1e-9, max_evaluations=15000))
    except ValueError as error:
        raise ValueError("the Direct loss is not finite at the initialisation") from error
    params, pseudo_inputs = _split_coordinates(result.params, fixed)
    _check_finite_params("train_direct", params)
    Seps, Sw = noise_covariances(params)
    return DirectResult(
        model=direct_model(params, pseudo_inputs, config.angle_inputs),
        params=params,
        pseudo_inputs=np.asarray(pseudo_inputs),
        Seps=np.asarray(Seps),
        Sw=np.asarray(Sw),
        obs_noise_std=np.exp(np.asarray(params.log_obs_noise_std)),
        process_noise_std=np.exp(np.asarray(params.log_process_noise_std)),
        m0=m0,
        S0=S0,
        ar_model=ar_model,
        initial_params=params0,
        loss_history=result.history,
        iterations=result.iterations,
        evaluations=result.evaluations,
        message=result.message,
        init_time_s=init_time,
        first_evaluation_s=timing["first_evaluation_s"],
        wall_time_s=time.perf_counter() - start,
    )
