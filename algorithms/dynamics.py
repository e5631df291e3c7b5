"""Learning the dynamics model of a run: the Direct method by default, plain FITC as an option.

Every method of a run uses the same learnt :class:`Dynamics`: a GP on ``[x_t; u_t] ->
x_{t+1}``, the camera noise ``Sigma_eps`` the filters assume and the process noise
``Sigma_w`` (paper section 4; ``docs/direct-method.md``).

* ``"direct"``: the Direct method learns the GP and both noises from the noisy observations.
  A fit either starts afresh from an autoregressive FITC GP (the authors' initialisation), or
  is warm-started from the previous fit (``algorithms.core.DirectWarmStart``): its
  length-scales, signal, linear mean and both noises are kept and the pseudo-targets are its
  predictions, at its pseudo-inputs (``"continue"``) or at new ones, the inducing inputs of an
  autoregressive FITC GP on all data (``"refresh"``). The default schedule follows the authors'
  code (``trainDirect`` in PILCOcart): afresh for the first ``fresh_fits`` learning episodes,
  then ``"continue"``. A warm start inherits the mistakes of a fit on little data (such as a
  camera noise explained as dynamics), and fresh fits have local optima that depend on the
  autoregressive GP's seed (its inducing inputs); ``restarts`` runs that many more fresh fits
  and keeps the lowest loss, which the warm start also competes for. ``obs_noise`` can take
  the camera noise out of the fit (estimated from the data, or given). Measurements behind
  these choices: ``docs/findings.md``.
* ``"fitc"``: a FITC GP on the noisy observations ``(z_t, u_t) -> z_{t+1}`` (what PILCO did);
  its effective noise is split equally into camera and process noise, as the Direct method's
  initialisation does.

Data are padded to a capacity (a multiple of ``pad_multiple`` trajectories), so a run of
``N`` episodes compiles the objectives about ``N / pad_multiple`` times, not ``N`` times.

A camera that loses frames (``dropout:P``) holds an older reading at a lost frame; with its
delivered-frame flags every fit leaves those readings out: the Direct objective predicts
through a lost frame without a term or an update, the autoregressive GPs (FITC's and the
Direct initialisation's) see only transitions between delivered frames, and the kinematic
noise estimate only residuals of delivered frames (``docs/direct-method.md``, "Lost frames").
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from algorithms.core.calibration import CalibrationConfig, Episodes, calibrated_process_noise
from algorithms.core.direct_config import DirectConfig
from algorithms.core.direct_init import (
    DirectStart,
    DirectWarmStart,
    autoregressive_data,
    delivered_inducing,
    fit_autoregressive_gp,
    fitc_effective_noise_var,
)
from algorithms.core.direct_params import DirectParams, direct_model
from algorithms.core.direct_train import train_direct
from algorithms.core.frames import checked_frame_flags
from algorithms.core.gp import GPModel
from algorithms.core.noise_estimate import kinematic_noise_std
from algorithms.core.train import GPTrainConfig
from algorithms.problem import ANGLE_INDICES, POSITION_VELOCITY_PAIRS, STATE_NAMES, ControlProblem
from algorithms.validation import integer


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Dynamics:
    """A learnt dynamics model.

    Attributes:
        model: the GP on ``[x; u] -> x_next`` (``GPModel``; its inputs are the pseudo-inputs).
        obs_noise_cov: ``(D, D)`` camera noise ``Sigma_eps`` (diagonal).
        process_noise_cov: ``(D, D)`` process noise ``Sigma_w`` (diagonal).
    """

    model: GPModel
    obs_noise_cov: jax.Array
    process_noise_cov: jax.Array


OBS_NOISE_MODES = ("learnt", "estimated", "known")


@dataclass(frozen=True)
class DynamicsConfig:
    """How a run learns its dynamics.

    Attributes:
        method: ``"direct"`` or ``"fitc"`` (module docstring).
        num_inducing: pseudo-inputs / inducing inputs ``M`` (paper: 50).
        iterations: L-BFGS iterations of the first Direct fit.
        warm_iterations: L-BFGS iterations of a warm-started Direct fit.
        warm_start: after the fresh fits, ``"continue"``, ``"refresh"`` or ``"none"`` (always
            afresh); see the module docstring.
        fresh_fits: learning episodes whose fit starts afresh (the authors': 7).
        ar_iterations: L-BFGS iterations of the autoregressive FITC GP.
        workers: processes evaluating the Direct objective (``DirectConfig.workers``).
        pad_multiple: data are padded to a multiple of this many trajectories.
        angle_inputs: how the GP's kernel sees the pole angle: ``"raw"`` (the angle itself,
            as the paper's equations write the GP), ``"trig"`` (its sine and cosine in its
            place, as the authors' code's ``gpa`` and pilco-matlab do: the kernel's part of
            the dynamics is then periodic in the angle, so data of one turn inform the next)
            or ``"periodic"`` (as ``"trig"``, and the linear mean's angle column is held at
            the prior's, so no output but the angle itself depends linearly on the angle: the
            whole model is periodic, and a learnt slope in the raw angle cannot bias the
            prediction of an upright pole reached one turn on).
        angle_lengthscale: with ``angle_inputs`` ``"trig"`` or ``"periodic"``, whether the
            kernel's length-scales of an angle's sine and cosine are ``"separate"`` (default)
            or ``"shared"`` (one length-scale per angle, as the authors' ``gpa`` ties them:
            the periodic kernel, a function of the angular distance alone,
            ``DirectConfig.shared_lengthscales``). Direct fits only.
        restarts: extra Direct fits per episode, each afresh from an autoregressive GP with
            another seed; the fit with the lowest final loss is kept (0: one fit, the
            authors'). See the module docstring for why.
        keep: with ``restarts``, ``"best"`` (default) keeps the fit of the lowest final loss;
            ``"all"`` keeps every fit with a finite loss as an ensemble
            (:attr:`DynamicsFit.ensemble`), and the policy search minimises the mean of its
            objective over them (:func:`algorithms.policy_search.optimise_policy`), so that a
            policy that exploits one model's error is charged by the others. The filters and
            the recorded prediction use the lowest-loss fit either way.
        process_noise: ``"learnt"`` (default: the Direct fit's ``Sigma_w``) or
            ``"calibrated"``: after each Direct fit, process noise is added to the velocities
            until the model's open-loop prediction of every episode from its first frame,
            with its actions, predicts the observed positions with normalised squared errors
            of mean 1 (:mod:`algorithms.core.calibration`); ``"floor:F"`` (``F >= 0``):
            each velocity's process-noise sd is at least ``F`` times its camera-noise sd (a
            margin for the model's errors in the velocities, which a one-step likelihood under
            heavy velocity noise does not resolve: ``docs/findings.md``, 2026-12-22 fifth
            session). Either way the Direct parameters a warm start continues keep the fit's
            own ``Sigma_w``.
        snr_limit: the Direct objective's soft cap on each output's signal-to-noise ratios
            (``DirectConfig.snr_limit``; 2000 as the authors' code). A lower cap keeps the
            pseudo-noise from vanishing, which bounds the condition number of the model's
            pseudo-input kernel (about ``Nbar * snr_limit^2``) and so the round-off of its
            predictions (``docs/findings.md``); fresh fits then start at a third of it.
        obs_noise: ``"learnt"`` (the paper: the Direct method learns the camera noise with
            the dynamics), ``"estimated"`` (estimated before each fit from all observations
            so far by :func:`~algorithms.core.noise_estimate.kinematic_noise_std`, which
            needs no dynamics model, and held in the fit) or ``"known"`` (the camera's noise
            is given to :func:`learn_dynamics` and held, as for a calibrated sensor). The
            held noise goes to ``DirectConfig.obs_noise_std``.
    """

    method: Literal["direct", "fitc"] = "direct"
    num_inducing: int = 50
    iterations: int = 150
    warm_iterations: int = 75
    warm_start: Literal["refresh", "continue", "none"] = "continue"
    fresh_fits: int = 7
    ar_iterations: int = 300
    workers: int = 1
    pad_multiple: int = 4
    angle_inputs: Literal["raw", "trig", "periodic"] = "raw"
    restarts: int = 0
    snr_limit: float = 2000.0
    obs_noise: Literal["learnt", "estimated", "known"] = "learnt"
    keep: Literal["best", "all"] = "best"
    process_noise: str = "learnt"
    angle_lengthscale: Literal["separate", "shared"] = "separate"

    def __post_init__(self) -> None:
        if self.keep not in ("best", "all"):
            raise ValueError(f"keep must be 'best' or 'all', got {self.keep!r}")
        process_noise_floor(self.process_noise)  # a bad spec is refused here
        if self.process_noise != "learnt" and self.method != "direct":
            raise ValueError(f"process_noise={self.process_noise!r} changes the Direct fit's "
                             "process noise: it needs method='direct'")
        if self.obs_noise not in OBS_NOISE_MODES:
            raise ValueError(f"obs_noise must be one of {', '.join(map(repr, OBS_NOISE_MODES))}, "
                             f"got {self.obs_noise!r}")
        if self.obs_noise != "learnt" and self.method != "direct":
            raise ValueError(f"obs_noise={self.obs_noise!r} holds the Direct method's camera "
                             f"noise; the {self.method!r} dynamics do not learn one (set "
                             f"obs_noise='learnt', --dynamics-obs-noise learnt)")
        limit = self.snr_limit
        if isinstance(limit, bool) or not isinstance(limit, int | float) \
                or not math.isfinite(limit) or limit <= 1:
            raise ValueError(f"snr_limit must be a finite number > 1, got {limit!r}")
        object.__setattr__(self, "snr_limit", float(limit))
        if self.angle_inputs not in ("raw", "trig", "periodic"):
            raise ValueError(f"angle_inputs must be 'raw', 'trig' or 'periodic', got "
                             f"{self.angle_inputs!r}")
        if self.angle_lengthscale not in ("separate", "shared"):
            raise ValueError(f"angle_lengthscale must be 'separate' or 'shared', got "
                             f"{self.angle_lengthscale!r}")
        if self.angle_lengthscale == "shared" and (self.angle_inputs == "raw"
                                                   or self.method != "direct"):
            raise ValueError("angle_lengthscale='shared' ties the length-scales of the angle's "
                             "sine and cosine in the Direct fit: it needs method='direct' and "
                             "angle_inputs 'trig' or 'periodic'")
        if self.method not in ("direct", "fitc"):
            raise ValueError(f"dynamics method must be 'direct' or 'fitc', got {self.method!r}")
        if self.warm_start not in ("refresh", "continue", "none"):
            raise ValueError(f"warm_start must be 'refresh', 'continue' or 'none', got "
                             f"{self.warm_start!r}")
        for name in ("num_inducing", "iterations", "warm_iterations", "ar_iterations", "workers",
                     "pad_multiple", "fresh_fits", "restarts"):
            value = getattr(self, name)
            minimum = 0 if name.endswith("iterations") or name in ("fresh_fits", "restarts") else 1
            object.__setattr__(self, name, integer(name, value, minimum))
        if self.keep == "all" and (self.method != "direct" or self.restarts == 0):
            raise ValueError("keep='all' keeps the Direct fits of the restarts as an ensemble: "
                             "it needs method='direct' and restarts >= 1 (--dynamics-restarts)")

    def direct_config(self, iterations: int, obs_noise_std=None) -> DirectConfig:
        """The :class:`DirectConfig` of one Direct fit of ``iterations`` L-BFGS iterations
        (``obs_noise_std``: the camera noise held unless ``obs_noise="learnt"``)."""
        if self.obs_noise != "learnt" and obs_noise_std is None:
            raise ValueError(f"obs_noise={self.obs_noise!r} needs the camera noise to hold: "
                             "pass obs_noise_std")
        return DirectConfig(max_iterations=iterations, ar_config=self.ar_config(),
                            workers=self.workers, angle_inputs=self.kernel_angles,
                            held_mean_columns=self.held_mean_columns,
                            shared_lengthscales=self.shared_lengthscales,
                            obs_noise_std=(None if self.obs_noise == "learnt"
                                           else tuple(np.asarray(obs_noise_std, float))),
                            **self.direct_barrier())

    def direct_barrier(self) -> dict:
        """The :class:`DirectConfig` fields that follow ``snr_limit`` (the defaults at 2000)."""
        default = DirectConfig()
        if self.snr_limit == default.snr_limit:
            return {}
        return {"snr_limit": self.snr_limit,
                "pseudo_noise_ratio": min(default.pseudo_noise_ratio, self.snr_limit / 3)}

    @property
    def kernel_angles(self) -> tuple[int, ...]:
        """The state indices the kernel sees as sine and cosine (``GPModel.angle_inputs``)."""
        return ANGLE_INDICES if self.angle_inputs in ("trig", "periodic") else ()

    @property
    def held_mean_columns(self) -> tuple[int, ...]:
        """The input columns of the linear mean held at the prior's
        (``DirectConfig.held_mean_columns``): the angle's with ``"periodic"``."""
        return ANGLE_INDICES if self.angle_inputs == "periodic" else ()

    @property
    def shared_lengthscales(self) -> tuple[tuple[int, int], ...]:
        """The kernel-input columns of each angle's sine and cosine with
        ``angle_lengthscale="shared"`` (``DirectConfig.shared_lengthscales``; the kernel
        inputs are the state without its angles, then each angle's sine and cosine, then the
        action: :func:`~algorithms.core.trig.kernel_input_index`)."""
        if self.angle_lengthscale != "shared":
            return ()
        others = len(STATE_NAMES) - len(self.kernel_angles)
        return tuple((others + 2 * j, others + 2 * j + 1) for j in range(len(self.kernel_angles)))

    def ar_config(self) -> GPTrainConfig:
        return GPTrainConfig(kind="fitc", num_inducing=self.num_inducing, restarts=1,
                             max_iterations=max(1, self.ar_iterations))


@dataclass(frozen=True)
class DynamicsFit:
    """A fit and what a warm start of the next one needs.

    Attributes:
        dynamics: the learnt :class:`Dynamics`.
        direct_params: the Direct method's parameters (None for ``"fitc"``).
        report: JSON-able facts of the fit (time, iterations, losses, learnt noise).
        ensemble: with ``DynamicsConfig.keep="all"``, the :class:`Dynamics` of every fit of
            the episode with a finite loss, ``dynamics`` first (empty: the one model).
    """

    dynamics: Dynamics
    direct_params: DirectParams | None
    report: dict = field(default_factory=dict)
    ensemble: tuple[Dynamics, ...] = ()

    @property
    def models(self) -> tuple[Dynamics, ...]:
        """The models the policy search averages over: the ensemble, else ``dynamics``."""
        return self.ensemble if self.ensemble else (self.dynamics,)


def capacity_for(num_trajectories: int, pad_multiple: int) -> int:
    """The padded number of trajectories: ``num_trajectories`` rounded up to ``pad_multiple``."""
    return pad_multiple * math.ceil(num_trajectories / pad_multiple)


@dataclass(frozen=True)
class TrajectoryData:
    """The episodes a fit learns from (all the data of a run so far).

    Attributes:
        observations: ``(R, T+1, D)`` the camera's readings ``z_t`` of ``R`` episodes.
        actions: ``(R, T, F)`` the actions ``u_t`` applied.
        frame_valid: ``(R, T+1)`` bool, the frames a camera that loses frames delivered
            (None: all; module docstring).

    The arrays are taken as float64 and their shapes checked (``ValueError``).
    """

    observations: np.ndarray
    actions: np.ndarray
    frame_valid: np.ndarray | None = None

    def __post_init__(self) -> None:
        Z = np.asarray(self.observations, dtype=np.float64)
        U = np.asarray(self.actions, dtype=np.float64)
        if Z.ndim != 3 or U.ndim != 3 or U.shape[:2] != (Z.shape[0], Z.shape[1] - 1):
            raise ValueError(f"Z must be (R, T+1, D) and U (R, T, F); got {Z.shape}, {U.shape}")
        object.__setattr__(self, "observations", Z)
        object.__setattr__(self, "actions", U)
        object.__setattr__(self, "frame_valid", checked_frame_flags(self.frame_valid, Z.shape[:2]))


@dataclass(frozen=True)
class FitStart:
    """Where one fit of a run starts (the schedule of :class:`DynamicsConfig`).

    Attributes:
        previous: the run's previous fit, which a warm start continues (None: the first fit).
        seed: seed of the autoregressive GP's inducing-input start (the ``restarts`` take
            seeds spawned from it).
        fit_index: how many fits came before this one in the run: the first ``fresh_fits``
            start afresh.
    """

    previous: DynamicsFit | None = None
    seed: int = 0
    fit_index: int = 0


def learn_dynamics(data: TrajectoryData, problem: ControlProblem, config: DynamicsConfig,
                   start: FitStart | None = None, obs_noise_std=None) -> DynamicsFit:
    """Learn the dynamics of ``data`` by ``config.method`` (module docstring; paper section 4).

    Args:
        data: the run's episodes so far (:class:`TrajectoryData`); with frame flags the
            report counts the ``lost_frames``.
        problem: the task (its initial-state distribution is the Direct method's prior on
            ``x_0``).
        config: :class:`DynamicsConfig`.
        start: the previous fit, the seed and the fit's place in the run (:class:`FitStart`;
            None: a first fit of seed 0).
        obs_noise_std: ``(D,)`` the camera's noise, needed with ``config.obs_noise="known"``
            (ignored otherwise; with ``"estimated"`` it is estimated from the observations).
    """
    start = FitStart() if start is None else start
    if config.method == "fitc":
        return _learn_fitc(data, problem, config, start.seed)
    return _learn_direct(data, problem, config, start, obs_noise_std)


def _learn_direct(data: TrajectoryData, problem: ControlProblem, config: DynamicsConfig,
                  start: FitStart, obs_noise_std) -> DynamicsFit:
    """The ``"direct"`` fit (module docstring): a first fit, warm-started where the schedule
    says so (:func:`_warm_start`), and ``restarts`` fresh ones; the lowest final loss wins."""
    began = time.perf_counter()
    Z, U, valid, seed = data.observations, data.actions, data.frame_valid, start.seed
    capacity = capacity_for(Z.shape[0], config.pad_multiple)
    if config.obs_noise == "estimated":
        obs_noise_std = kinematic_noise_std(Z, problem.dt, POSITION_VELOCITY_PAIRS, valid)
    fresh_config = config.direct_config(config.iterations, obs_noise_std)
    direct_config, warm = fresh_config, _warm_start(config, start)
    if warm is not None:
        direct_config = config.direct_config(config.warm_iterations, obs_noise_std)
    fit_seeds = [seed] + [int(child.generate_state(1)[0])
                          for child in np.random.SeedSequence(seed).spawn(config.restarts)]
    results = []
    for attempt, fit_seed in enumerate(fit_seeds):
        fit_start = DirectStart(seed=fit_seed, warm_start=warm if attempt == 0 else None,
                                prior_mean=problem.euler_mean(), pad_to=capacity)
        results.append(train_direct(
            Z, U, direct_config if attempt == 0 else fresh_config, m0=problem.mu0,
            S0=problem.V0, valid=valid, start=fit_start))
    losses = [r.final_loss if np.isfinite(r.final_loss) else np.inf for r in results]
    chosen = int(np.argmin(losses))
    result = results[chosen]
    calibrate = _calibration(config, data, problem)
    dynamics = calibrate(_dynamics_of(result))
    report = {
        "method": "direct",
        "warm_start": "none" if warm is None or chosen > 0 else config.warm_start,
        "wall_time_s": time.perf_counter() - began,
        "init_time_s": result.init_time_s,
        "iterations": result.iterations,
        "evaluations": result.evaluations,
        "initial_loss": float(result.loss_history[0]),
        "final_loss": result.final_loss,
        "message": result.message,
        "obs_noise_std": result.obs_noise_std.tolist(),
        "process_noise_std": result.process_noise_std.tolist(),
        "trajectories": int(Z.shape[0]),
        "padded_trajectories": capacity,
    }
    if config.obs_noise != "learnt":
        report["obs_noise"] = config.obs_noise
    if config.process_noise != "learnt":
        report["calibrated_process_noise_std"] = np.sqrt(
            np.diag(np.asarray(dynamics.process_noise_cov))).tolist()
    report.update(_frame_facts(valid))
    if config.restarts:
        report["fit_losses"] = [float(r.final_loss) for r in results]
        report["chosen_fit"] = chosen
    ensemble = ()
    if config.keep == "all":
        fitted = {i: _dynamics_of(results[i]) for i in range(len(results))
                  if i != chosen and np.isfinite(losses[i])}
        shapes = _shapes(dynamics)  # a warm start from a smaller fit cannot be stacked
        others = [i for i, model in fitted.items() if _shapes(model) == shapes]
        ensemble = (dynamics, *(calibrate(fitted[i]) for i in others))
        report["ensemble_fits"] = [chosen, *others]
    return DynamicsFit(dynamics, result.params, report, ensemble)


def _calibration(config: DynamicsConfig, data: TrajectoryData, problem: ControlProblem):
    """The map from a fit's :class:`Dynamics` to the one the run uses: itself, or with its
    process noise calibrated on ``data`` (``DynamicsConfig.process_noise``)."""
    if config.process_noise == "learnt":
        return lambda dynamics: dynamics
    floor = process_noise_floor(config.process_noise)
    if floor is not None:
        return lambda dynamics: _with_velocity_floor(dynamics, floor)
    steps = data.observations.shape[1] - 1
    calibration = CalibrationConfig(horizon=steps, stride=steps, bisections=12)
    episodes = Episodes(data.observations, data.actions, problem.mu0, problem.V0,
                        data.frame_valid)

    def calibrated(dynamics: Dynamics) -> Dynamics:
        Sw, _ = calibrated_process_noise(dynamics.model, dynamics.obs_noise_cov,
                                         dynamics.process_noise_cov, episodes,
                                         POSITION_VELOCITY_PAIRS, calibration)
        return replace(dynamics, process_noise_cov=jnp.asarray(Sw))

    return calibrated


def process_noise_floor(spec: str) -> float | None:
    """The ``F`` of a ``"floor:F"`` process-noise spec (None for ``"learnt"`` and
    ``"calibrated"``); ``ValueError`` for anything else."""
    if spec in ("learnt", "calibrated"):
        return None
    name, _, value = str(spec).partition(":")
    try:
        floor = float(value) if name == "floor" else math.nan
    except ValueError:
        floor = math.nan
    if not (math.isfinite(floor) and floor >= 0):
        raise ValueError(f"process_noise must be 'learnt', 'calibrated' or 'floor:F' with a "
                         f"finite F >= 0, got {spec!r}")
    return floor


def _with_velocity_floor(dynamics: Dynamics, floor: float) -> Dynamics:
    """``dynamics`` with each velocity's process-noise variance at least
    ``(floor * camera-noise sd)^2``."""
    Sw = np.array(dynamics.process_noise_cov, dtype=np.float64)
    Seps = np.asarray(dynamics.obs_noise_cov)
    for _, velocity in POSITION_VELOCITY_PAIRS:
        Sw[velocity, velocity] = max(Sw[velocity, velocity], floor**2 * Seps[velocity, velocity])
    return replace(dynamics, process_noise_cov=jnp.asarray(Sw))


def _shapes(dynamics: Dynamics) -> list:
    return [np.shape(leaf) for leaf in jax.tree_util.tree_leaves(dynamics)]


def _dynamics_of(result) -> Dynamics:
    """The :class:`Dynamics` of one Direct training result."""
    return Dynamics(result.model, jnp.asarray(result.Seps), jnp.asarray(result.Sw))


def _warm_start(config: DynamicsConfig, start: FitStart) -> DirectWarmStart | None:
    """The warm start of a Direct fit (module docstring): the previous Direct fit, once
    ``fresh_fits`` fits came before and unless ``warm_start="none"``; None: afresh."""
    previous = start.previous
    if (previous is None or previous.direct_params is None or config.warm_start == "none"
            or start.fit_index < config.fresh_fits):
        return None
    return DirectWarmStart(previous.direct_params, previous.dynamics.model,
                           refresh_pseudo_inputs=config.warm_start == "refresh")


def _frame_facts(valid: np.ndarray | None) -> dict:
    """The report's count of ``lost_frames`` where there are flags (nothing otherwise)."""
    return {} if valid is None else {"lost_frames": int(valid.size - np.count_nonzero(valid))}


def _learn_fitc(data: TrajectoryData, problem: ControlProblem, config: DynamicsConfig,
                seed: int) -> DynamicsFit:
    """The ``"fitc"`` fit (module docstring) on the transitions between delivered frames."""
    began = time.perf_counter()
    Z, valid = data.observations, data.frame_valid
    capacity = capacity_for(Z.shape[0], config.pad_multiple)
    X, Y = autoregressive_data(Z, data.actions, valid)
    ar_config = config.ar_config()
    ar_config = replace(ar_config, num_inducing=delivered_inducing(X.shape[0],
                                                                 config.num_inducing))
    model, train_report = fit_autoregressive_gp(X, Y, ar_config, problem.euler_mean(),
                                                config.kernel_angles, seed=seed,
                                                pad_to=capacity * (Z.shape[1] - 1))
    half_noise = 0.5 * fitc_effective_noise_var(model, X)
    noise = jnp.diag(jnp.asarray(half_noise))
    report = {
        "method": "fitc",
        "wall_time_s": time.perf_counter() - began,
        "iterations": int(train_report.restart_iterations[train_report.best_restart]),
        "evaluations": int(train_report.restart_evaluations[train_report.best_restart]),
        "final_loss": train_report.nlml,
        "obs_noise_std": np.sqrt(half_noise).tolist(),
        "process_noise_std": np.sqrt(half_noise).tolist(),
        "trajectories": int(Z.shape[0]),
        "padded_trajectories": capacity,
    }
    report.update(_frame_facts(valid))
    return DynamicsFit(Dynamics(model, noise, noise), None, report)


def dynamics_from_direct(params: DirectParams, pseudo_inputs,
                         angle_inputs: tuple[int, ...] = ()) -> Dynamics:
    """The :class:`Dynamics` of Direct-method parameters (e.g. read from a checkpoint)."""
    from algorithms.core.direct_params import noise_covariances

    Seps, Sw = noise_covariances(params)
    return Dynamics(direct_model(params, jnp.asarray(pseudo_inputs), angle_inputs), Seps, Sw)
