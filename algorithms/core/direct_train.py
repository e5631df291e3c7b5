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
from dataclasses import dataclass, fields, replace

import jax.numpy as jnp
import numpy as np

from algorithms.core.direct_config import DirectConfig
from algorithms.core.direct_coordinates import (
    _as_numpy,
    _loss_and_gradient,
    _split_coordinates,
    _template_coordinates,
    _training_coordinates,
    coordinate_scales,
)
from algorithms.core.direct_init import DirectStart, _initial_params, default_prior
from algorithms.core.direct_params import (
    DirectData,
    DirectLossSettings,
    DirectParams,
    direct_model,
    noise_covariances,
)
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
        ar_model: the autoregressive FITC GP of the initialisation (None for a warm start that
            keeps its pseudo-inputs).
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


def _validate_data(Z, U, m0, S0, valid) -> DirectData:
    """The training's :class:`DirectData` (float64 numpy arrays, no weights): ``Z (R, T, D)``,
    ``U (R, T-1, F)``, the prior ``m0 (D,)``, ``S0 (D, D)`` (both None: :func:`default_prior`,
    with a warning) and the flags ``valid (R, T)`` (None: every frame delivered), checked.
    Raises: ValueError as :func:`train_direct` says."""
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
    valid = checked_frame_flags(valid, (R, T), 2, " (a transition to learn from)")
    return DirectData(Z, U, m0, S0, valid=valid)


def _check_finite_params(name: str, params: DirectParams) -> None:
    for f in fields(params):
        if not bool(jnp.all(jnp.isfinite(getattr(params, f.name)))):
            raise ValueError(f"{name}: parameter {f.name} is not finite")


class _ShardedObjective:
    """The Direct objective's value and gradient at the optimiser's coordinates ``free``: this
    process's shard ``own`` (a :meth:`DirectData.as_arrays`, with the barrier) plus, with a
    ``pool``, the workers' shards, summed in shard order (``L = L_own + sum_k L_k``).

    With a pool, this process's shard is traced at once (on the ``template`` coordinates), while
    the workers start, and compiled by :meth:`set_fixed`, once they have compiled theirs.
    """

    def __init__(self, own: DirectData, settings: DirectLossSettings,
                 pool: DirectWorkerPool | None = None,
                 template: tuple[dict, dict] | None = None) -> None:
        self.own, self.settings, self.pool = own, settings, pool
        self.fixed: dict = {}
        self._lowered = None
        if pool is not None:
            self._lowered = _loss_and_gradient.lower(*template, own, settings=settings)

    def set_fixed(self, fixed: dict) -> None:
        """Hold the values not optimised (and hand them to the workers). The workers answer
        once they have compiled: with the persistent cache on, this process then loads their
        program (the shards have equal shapes) instead of compiling."""
        self.fixed = fixed
        if self.pool is not None:
            self.pool.set_fixed(_as_numpy(fixed))
            self._lowered.compile()

    def __call__(self, free: dict) -> tuple:
        if self.pool is None:
            return _loss_and_gradient(free, self.fixed, self.own, settings=self.settings)
        self.pool.submit(_as_numpy(free))  # the workers' shards run while this one does
        value, grad = _loss_and_gradient(free, self.fixed, self.own, settings=self.settings)
        value, grad = float(value), {name: np.asarray(g) for name, g in grad.items()}
        other_value, other_grad = self.pool.collect()
        return value + other_value, {name: g + other_grad[name] for name, g in grad.items()}


def train_direct(
    Z,
    U,
    config: DirectConfig | None = None,
    *,
    m0=None,
    S0=None,
    valid=None,
    start: DirectStart | None = None,
) -> DirectResult:
    """Learn the dynamics GP and the noise of noisy trajectories by the Direct method.

    Args:
        Z: ``(R, T, D)`` observations ``z_1..z_T`` of ``R`` trajectories (equal lengths).
        U: ``(R, T-1, F)`` actions ``u_1..u_{T-1}``.
        config: :class:`DirectConfig` (defaults if None).
        m0, S0: ``(D,)``, ``(D, D)`` prior on ``x_1``; default :func:`default_prior`.
        valid: ``(R, T)`` bool, which frames a camera that loses frames delivered (None: all).
            A lost frame's reading (the camera holds an older one) enters nowhere: the
            objective adds no term and no update there, the initialisation's AR GP and the
            coordinates' units use only transitions between delivered frames. Its values
            must still be finite.
        start: a :class:`DirectStart`: the AR GP's seed, a warm start from an earlier fit (to
            continue from one: ``DirectStart(warm_start=DirectWarmStart(result.params,
            result.model))``), the starting linear mean, the padding (default
            ``DirectStart()``: seed 0, the authors' initialisation, no padding).
    Returns: a :class:`DirectResult`.
    Raises: ValueError for mismatched shapes, non-finite data, ``pad_to < R``, flags of
        another shape or without a delivered transition, or a non-finite loss.
    """
    began = time.perf_counter()
    config = DirectConfig() if config is None else config
    start = DirectStart() if start is None else start
    data = _validate_data(Z, U, m0, S0, valid)
    R = data.Z.shape[0]
    capacity = R if start.pad_to is None else int(start.pad_to)
    if capacity < R:
        raise ValueError(f"pad_to = {start.pad_to} is below the {R} trajectories")
    bounds = shard_bounds(R, config.workers)
    shard_size = -(-capacity // len(bounds))  # every shard padded to the same size
    with contextlib.ExitStack() as stack:
        pool = template = None
        if len(bounds) > 1:  # started first: the workers compile during the initialisation
            # This process evaluates the first shard, with the barrier.
            template = _template_coordinates(data, config, start.warm_start)
            pool = stack.enter_context(DirectWorkerPool(
                replace(data, barrier_weight=0.0), bounds[1:], config.loss_settings, template,
                shard_size))
        own = padded_shard(data, *bounds[0], shard_size).as_arrays()
        objective = _ShardedObjective(own, config.loss_settings, pool, template)
        return _fit(data, config, replace(start, pad_to=capacity), objective, began)


def _fit(data: DirectData, config: DirectConfig, start: DirectStart,
         objective: _ShardedObjective, began: float) -> DirectResult:
    """Initialise (:func:`~algorithms.core.direct_init._initial_params`; ``start.pad_to``
    resolved), then minimise ``objective`` with L-BFGS-B in the coordinates of
    :mod:`algorithms.core.direct_coordinates`; ``began``: the call's start
    (``time.perf_counter``)."""
    params0, pseudo_inputs0, ar_model = _initial_params(data, config, start)
    _check_finite_params("initialisation", params0)
    init_time = time.perf_counter() - began
    scales = coordinate_scales(params0, data.Z, data.U, config, data.valid)
    free0, fixed = _training_coordinates(params0, pseudo_inputs0, config, scales)
    first_start = time.perf_counter()  # the first evaluation includes the wait for the workers
    objective.set_fixed(fixed)
    timing = {}

    def timed_evaluate(free):
        result = objective(free)
        timing.setdefault("first_evaluation_s", time.perf_counter() - first_start)
        return result

    try:
        optimum = minimize(timed_evaluate, free0, LBFGSConfig(
            max_iterations=config.max_iterations, history_size=config.history_size,
            tolerance=config.tolerance, gradient_tolerance=1e-9, max_evaluations=15000))
    except ValueError as error:
        raise ValueError("the Direct loss is not finite at the initialisation") from error
    params, pseudo_inputs = _split_coordinates(optimum.params, fixed)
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
        m0=data.m0,
        S0=data.S0,
        ar_model=ar_model,
        initial_params=params0,
        loss_history=optimum.history,
        iterations=optimum.iterations,
        evaluations=optimum.evaluations,
        message=optimum.message,
        init_time_s=init_time,
        first_evaluation_s=timing["first_evaluation_s"],
        wall_time_s=time.perf_counter() - began,
    )
