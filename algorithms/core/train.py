"""Type-II maximum-likelihood training of the SE-ARD dynamics GPs, full and FITC (SPEC §1.1, §2).

The hyperparameters are log-parameterised (``log ell (E, d)``, ``log s_f (E,)``, ``log s_n (E,)``)
and, for FITC, the inducing inputs ``X_u (M, d)`` are free parameters too. The ``E`` outputs are
independent, so one summed objective trains them jointly:

    objective = sum_a nlml_a + curb penalty,

minimised by scipy's L-BFGS-B on a jitted ``jax.value_and_grad`` from several restarts, keeping
the best. The curb penalty is PILCO's ``hypCurb``,
``((log ell - log std_x) / log ell_max_ratio)^30 + ((log s_f - log s_n) / log snr_max)^30``:
negligible inside the allowed ranges and a wall outside, so the signal-to-noise ratio stays below
about ``snr_max`` and every Cholesky of ``K + s_n^2 I`` stays well conditioned (SPEC §9.2) on
real, noisy cartpole data.

Choices (documented here once):

* **Mean function.** ``learn_mean="none"`` uses the caller's fixed ``phi (E, d)``, ``b (E,)``
  (both zero when not given: the zero-mean GP of original PILCO on difference targets, SPEC §1.5;
  pass ``phi = [I, 0]`` for the equivalent linear-mean GP on absolute targets).
  ``learn_mean="linear"`` fits ``phi, b`` by ordinary least squares of ``Y`` on ``[X, 1]`` first and
  then keeps them fixed while the GP is trained on the residuals.
* **Noise floor.** Per output ``a`` the noise standard deviation is bounded below (a hard L-BFGS-B
  bound on ``log s_n``) by ``max(noise_floor_std, noise_floor_rel * std(r_a))``: an absolute floor
  in the units of the targets and a floor relative to the standard deviation of the residual
  targets ``r_a``.
* **Initial values.** Restart 0 starts at ``ell = std`` of each input column, ``s_f = std(r_a)``,
  ``s_n = s_f / 10``; later restarts add ``N(0, perturbation_std^2)`` to every log value. The FITC
  inducing inputs start at a random subset of the distinct data inputs, the same subset for every
  restart. Both random streams come from ``np.random.SeedSequence(seed).spawn(2)``
  (``[inducing subset, restart perturbations]``).
* **Safety box.** Besides the noise floor, the log values are boxed far outside the curb range
  (``ell`` within ``1e4`` of ``std_x``, ``s_f`` within ``[1e-6, 1e4] * std(r_a)``) only so that the
  first line-search step of L-BFGS-B cannot overflow ``exp``.
* **Non-finite objective.** A non-finite value or gradient at a trial point is returned to the
  optimiser as a large finite value with a zero gradient, so its line search backtracks. A restart
  fails when its start or end point is non-finite or the optimiser raises; when every restart fails
  :func:`train_gp` raises ``RuntimeError``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
import scipy.optimize

from algorithms.core.gp import FITC_JITTER, GPModel, gp_exact, gp_fitc, se_kernel
from algorithms.core.linalg import logdet_from_cholesky, tri_solve

# PILCO hypCurb exponent: flat inside the allowed range, a steep wall outside.
_CURB_POWER = 30
# Value handed to L-BFGS-B at a non-finite trial point, so that its line search backtracks.
_BAD_VALUE = 1e300
# Half-width (in log units) of the safety box around the data scales; see the module docstring.
_LOG_BOX_WIDE = math.log(1e4)
_LOG_BOX_SMALL_SF = math.log(1e6)
_LOG_2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True)
class GPTrainConfig:
    """How :func:`train_gp` trains a GP.

    Attributes:
        kind: ``"exact"`` (full GP, SPEC §1.1) or ``"fitc"`` (sparse, SPEC §2).
        num_inducing: ``M`` inducing inputs (FITC only; paper: 50).
        optimise_inducing: FITC only: learn the inducing inputs with the hyperparameters.
        restarts: optimiser restarts (the first from data-based values), ``>= 1``.
        max_iterations: L-BFGS-B iterations per restart.
        noise_floor_std: absolute floor on each noise standard deviation (target units), ``> 0``.
        noise_floor_rel: floor on each noise std relative to the residual-target std, ``>= 0``.
        snr_max: curb on the signal-to-noise ratio ``s_f / s_n``, ``> 1``.
        ell_max_ratio: curb on ``ell / std_x`` (and its inverse), ``> 1``.
        learn_mean: ``"none"`` (use the caller's ``phi, b``, zero if not given) or ``"linear"``
            (least-squares ``phi, b``, then fixed).
        perturbation_std: std of the log-space perturbation of restarts ``1, 2, ...``, ``>= 0``.
    """

    kind: Literal["exact", "fitc"] = "exact"
    num_inducing: int = 50
    optimise_inducing: bool = True
    restarts: int = 3
    max_iterations: int = 300
    noise_floor_std: float = 1e-6
    noise_floor_rel: float = 1e-3
    snr_max: float = 500.0
    ell_max_ratio: float = 100.0
    learn_mean: Literal["none", "linear"] = "none"
    perturbation_std: float = 0.5

    def __post_init__(self) -> None:
        if self.kind not in ("exact", "fitc"):
            raise ValueError(f"kind must be 'exact' or 'fitc', got {self.kind!r}")
        if self.learn_mean not in ("none", "linear"):
            raise ValueError(f"learn_mean must be 'none' or 'linear', got {self.learn_mean!r}")
        if not isinstance(self.optimise_inducing, bool):
            raise ValueError(f"optimise_inducing must be a bool, got {self.optimise_inducing!r}")
        for name in ("num_inducing", "restarts", "max_iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        for name, minimum, strict in (
            ("noise_floor_std", 0.0, True),
            ("noise_floor_rel", 0.0, False),
            ("snr_max", 1.0, True),
            ("ell_max_ratio", 1.0, True),
            ("perturbation_std", 0.0, False),
        ):
            value = getattr(self, name)
            ok = (
                not isinstance(value, bool)
                and isinstance(value, int | float | np.integer | np.floating)
                and math.isfinite(value)
                and (value > minimum if strict else value >= minimum)
            )
            if not ok:
                relation = ">" if strict else ">="
                raise ValueError(
                    f"{name} must be a finite number {relation} {minimum}, got {value!r}"
                )


@dataclass(frozen=True)
class TrainReport:
    """What :func:`train_gp` did. Per-restart tuples have one entry per restart.

    Attributes:
        kind: ``"exact"`` or ``"fitc"``.
        nlml: best negative log marginal likelihood, summed over outputs (no penalty).
        nlml_per_output: ``(E,)`` its per-output terms.
        objective: ``nlml`` plus the curb penalty at the best point (what was minimised).
        best_restart: index of the restart that gave the result.
        restart_objectives: final objective of each restart (``nan`` for a failed one).
        restart_iterations: L-BFGS-B iterations of each restart.
        restart_evaluations: objective evaluations of each restart.
        restart_converged: whether L-BFGS-B reported convergence (not the iteration limit).
        restart_failed: whether the restart failed (non-finite start or end point, or an error).
        restart_messages: the optimiser's message (or the failure reason) per restart.
        nonfinite_evaluations: trial points with a non-finite value or gradient, per restart.
        noise_floor: ``(E,)`` lower bound used for each noise std.
        wall_time_s: wall-clock time of the whole training, compilation included.
    """

    kind: str
    nlml: float
    nlml_per_output: tuple[float, ...]
    objective: float
    best_restart: int
    restart_objectives: tuple[float, ...]
    restart_iterations: tuple[int, ...]
    restart_evaluations: tuple[int, ...]
    restart_converged: tuple[bool, ...]
    restart_failed: tuple[bool, ...]
    restart_messages: tuple[str, ...]
    nonfinite_evaluations: tuple[int, ...]
    noise_floor: tuple[float, ...]
    wall_time_s: float


def _curb_penalty(log_ell, log_sf, log_sn, log_std_x, log_ell_ratio, log_snr_max):
    """PILCO ``hypCurb``: length-scale and signal-to-noise penalties, a scalar."""
    ell_term = ((log_ell - log_std_x) / log_ell_ratio) ** _CURB_POWER
    snr_term = ((log_sf - log_sn) / log_snr_max) ** _CURB_POWER
    return jnp.sum(ell_term) + jnp.sum(snr_term)


def _exact_nlml_terms(log_ell, log_sf, log_sn, X, R):
    """Full-GP nlml per output ``(E,)`` of residual targets ``R (N, E)`` (as :func:`exact_nlml`).

    Plain Cholesky without a jitter ladder: ``s_n^2 I`` (noise floor, curbed SNR) keeps
    ``K + s_n^2 I`` well conditioned, and a failed factorisation gives NaN, which the optimiser
    wrapper treats as a bad trial point.
    """
    N = X.shape[0]

    def one_output(log_ell_a, log_sf_a, log_sn_a, r_a):
        K = se_kernel(X, X, jnp.exp(log_ell_a), jnp.exp(2.0 * log_sf_a))
        L = jnp.linalg.cholesky(K + jnp.exp(2.0 * log_sn_a) * jnp.eye(N))
        alpha = tri_solve(L, r_a)
        return 0.5 * jnp.sum(alpha**2) + 0.5 * logdet_from_cholesky(L) + 0.5 * N * _LOG_2PI

    return jax.vmap(one_output)(log_ell, log_sf, log_sn, R.T)


def _fitc_nlml_terms(log_ell, log_sf, log_sn, Xu, X, R):
    """FITC nlml per output ``(E,)`` (SPEC §2 stable form, as :func:`fitc_nlml`)."""
    N, M = X.shape[0], Xu.shape[0]

    def one_output(log_ell_a, log_sf_a, log_sn_a, r_a):
        ell, sf2, sn2 = jnp.exp(log_ell_a), jnp.exp(2.0 * log_sf_a), jnp.exp(2.0 * log_sn_a)
        Kuu = se_kernel(Xu, Xu, ell, sf2) + FITC_JITTER * sf2 * jnp.eye(M)
        Lu = jnp.linalg.cholesky(Kuu)
        V = tri_solve(Lu, se_kernel(Xu, X, ell, sf2))  # (M, N)
        lam = jnp.maximum(sf2 - jnp.sum(V * V, axis=0) + sn2, sn2 + 1e-12 * sf2)  # (N,)
        inv_sqrt_lam = 1.0 / jnp.sqrt(lam)
        V_tilde = V * inv_sqrt_lam
        LA = jnp.linalg.cholesky(jnp.eye(M) + V_tilde @ V_tilde.T)
        scaled_r = r_a * inv_sqrt_lam
        w = tri_solve(LA, V_tilde @ scaled_r)
        return (
            0.5 * jnp.sum(jnp.log(lam))
            + 0.5 * logdet_from_cholesky(LA)
            + 0.5 * (jnp.sum(scaled_r**2) - jnp.sum(w**2))
            + 0.5 * N * _LOG_2PI
        )

    return jax.vmap(one_output)(log_ell, log_sf, log_sn, R.T)


def _exact_objective(log_ell, log_sf, log_sn, X, R, log_std_x, log_ell_ratio, log_snr_max):
    """Summed full-GP nlml of residual targets ``R (N, E)`` plus the curb; aux: ``(E,)`` nlml."""
    nlml = _exact_nlml_terms(log_ell, log_sf, log_sn, X, R)
    penalty = _curb_penalty(log_ell, log_sf, log_sn, log_std_x, log_ell_ratio, log_snr_max)
    return jnp.sum(nlml) + penalty, nlml


def _fitc_objective(log_ell, log_sf, log_sn, Xu, X, R, log_std_x, log_ell_ratio, log_snr_max):
    """Summed FITC nlml (SPEC §2) of ``R (N, E)`` with inducing ``Xu (M, d)`` plus the curb."""
    nlml = _fitc_nlml_terms(log_ell, log_sf, log_sn, Xu, X, R)
    penalty = _curb_penalty(log_ell, log_sf, log_sn, log_std_x, log_ell_ratio, log_snr_max)
    return jnp.sum(nlml) + penalty, nlml


# Compiled once per data shape (jit caches on shapes), shared by all restarts and calls.
_VALUE_AND_GRAD = {
    ("exact", False): jax.jit(
        jax.value_and_grad(_exact_objective, argnums=(0, 1, 2), has_aux=True)
    ),
    ("fitc", True): jax.jit(
        jax.value_and_grad(_fitc_objective, argnums=(0, 1, 2, 3), has_aux=True)
    ),
    ("fitc", False): jax.jit(
        jax.value_and_grad(_fitc_objective, argnums=(0, 1, 2), has_aux=True)
    ),
}

# The posterior at the learnt values, jitted (compiling is faster than running gp_exact / gp_fitc
# op by op once per shape); the finiteness check they make eagerly is repeated in train_gp.
_BUILD_MODEL = {"exact": jax.jit(gp_exact), "fitc": jax.jit(gp_fitc)}


def _as_data(name: str, value) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be a real array: {error}") from None
    if array.ndim != 2:
        raise ValueError(f"{name} must be a 2-D array, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains NaN or inf")
    return array


def _validated_inputs(X, Y, config: GPTrainConfig, phi, b):
    """Checked float64 copies of the data and the mean: ``X (N, d)``, ``Y (N, E)``, phi, b."""
    if not isinstance(config, GPTrainConfig):
        raise ValueError(f"config must be a GPTrainConfig, got {type(config).__name__}")
    X = _as_data("X", X)
    Y = _as_data("Y", Y)
    N, d = X.shape
    E = Y.shape[1]
    if Y.shape[0] != N:
        raise ValueError(f"X and Y must have the same number of rows; got {X.shape}, {Y.shape}")
    if d < 1 or E < 1:
        raise ValueError(f"X and Y need at least one column; got {X.shape}, {Y.shape}")
    if d + 1 > N:
        raise ValueError(f"need at least d + 1 = {d + 1} data points for d = {d} inputs, got {N}")
    if config.learn_mean == "linear" and (phi is not None or b is not None):
        raise ValueError("phi and b are learnt with learn_mean='linear'; do not pass them")
    phi = np.zeros((E, d)) if phi is None else np.asarray(phi, dtype=np.float64)
    b = np.zeros((E,)) if b is None else np.asarray(b, dtype=np.float64)
    if phi.shape != (E, d) or b.shape != (E,):
        raise ValueError(f"phi must be ({E}, {d}) and b ({E},); got {phi.shape}, {b.shape}")
    if not (np.all(np.isfinite(phi)) and np.all(np.isfinite(b))):
        raise ValueError("phi and b must be finite")
    if config.kind == "fitc" and config.num_inducing > N:
        raise ValueError(f"num_inducing = {config.num_inducing} exceeds the N = {N} data points")
    return X, Y, phi, b


def _least_squares_mean(X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``phi (E, d)``, ``b (E,)`` of the least-squares fit ``Y ~ X phi^T + b``."""
    design = np.hstack([X, np.ones((X.shape[0], 1))])
    coef, *_ = np.linalg.lstsq(design, Y, rcond=None)
    return coef[:-1].T.copy(), coef[-1].copy()


def _positive_std(values: np.ndarray) -> np.ndarray:
    """Standard deviations with zeros (constant columns) replaced by 1."""
    return np.where(values > 0.0, values, 1.0)


def _initial_inducing(X: np.ndarray, M: int, rng: np.random.Generator) -> np.ndarray:
    """``(M, d)`` random subset of the distinct rows of ``X``."""
    _, first_index = np.unique(X, axis=0, return_index=True)
    if first_index.size < M:
        raise ValueError(
            f"num_inducing = {M} exceeds the {first_index.size} distinct input points"
        )
    chosen = rng.choice(np.sort(first_index), size=M, replace=False)
    return X[np.sort(chosen)].copy()


@dataclass(frozen=True)
class _Layout:
    """Packing of the parameters into one float64 vector for scipy."""

    E: int
    d: int
    M: int  # inducing inputs in the vector (0 when they are not optimised)

    @property
    def size(self) -> int:
        return self.E * self.d + 2 * self.E + self.M * self.d

    def pack(self, log_ell, log_sf, log_sn, Xu=None) -> np.ndarray:
        parts = [np.ravel(log_ell), log_sf, log_sn]
        if self.M:
            parts.append(np.ravel(Xu))
        return np.concatenate(parts).astype(np.float64)

    def unpack(self, theta: np.ndarray) -> list[np.ndarray]:
        E, d = self.E, self.d
        ell_end = E * d
        parts = [
            theta[:ell_end].reshape(E, d),
            theta[ell_end : ell_end + E],
            theta[ell_end + E : ell_end + 2 * E],
        ]
        if self.M:
            parts.append(theta[ell_end + 2 * E :].reshape(self.M, d))
        return parts


class _ScipyObjective:
    """``theta -> (value, grad)`` in float64 numpy around a compiled value-and-grad."""

    def __init__(self, value_and_grad, layout: _Layout, fixed_args: tuple) -> None:
        self._value_and_grad = value_and_grad
        self._layout = layout
        self._fixed_args = fixed_args
        self.nonfinite = 0

    def evaluate(self, theta: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """Objective, gradient ``(size,)`` and per-output nlml ``(E,)`` at ``theta``."""
        params = [jnp.asarray(part) for part in self._layout.unpack(theta)]
        (value, nlml), grads = self._value_and_grad(*params, *self._fixed_args)
        grad = np.concatenate([np.ravel(np.asarray(g)) for g in grads])
        return float(value), grad, np.asarray(nlml, dtype=np.float64)

    def __call__(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        value, grad, _ = self.evaluate(theta)
        if not (math.isfinite(value) and np.all(np.isfinite(grad))):
            self.nonfinite += 1
            return _BAD_VALUE, np.zeros_like(theta)
        return value, grad


def _is_finite_point(value: float, grad: np.ndarray) -> bool:
    return math.isfinite(value) and bool(np.all(np.isfinite(grad))) and value < _BAD_VALUE


def train_gp(
    X,
    Y,
    config: GPTrainConfig = GPTrainConfig(),
    *,
    phi=None,
    b=None,
    seed: int = 0,
) -> tuple[GPModel, TrainReport]:
    """Train ``E`` independent SE-ARD GPs by maximising the marginal likelihood (SPEC §1.1, §2).

    Args:
        X: ``(N, d)`` inputs. Y: ``(N, E)`` targets. config: see :class:`GPTrainConfig`.
        phi: ``(E, d)`` fixed linear-mean slopes or None (zero); only with ``learn_mean="none"``.
        b: ``(E,)`` fixed linear-mean offsets or None (zero); only with ``learn_mean="none"``.
        seed: seeds the inducing-input subset and the restart perturbations (separate streams).

    Returns:
        The model from :func:`gp_exact` / :func:`gp_fitc` at the best restart's values (its
        ``noise_var`` is the learnt ``s_n^2``) and a :class:`TrainReport`.

    Raises:
        ValueError: non-finite data, mismatched shapes, ``N < d + 1``, ``num_inducing > N``,
            bad ``phi``/``b`` or config.
        RuntimeError: every restart failed.
    """
    start_time = time.perf_counter()
    X, Y, phi, b = _validated_inputs(X, Y, config, phi, b)
    N, d = X.shape
    E = Y.shape[1]
    if config.learn_mean == "linear":
        phi, b = _least_squares_mean(X, Y)
    R = Y - X @ phi.T - b  # residual targets (N, E), SPEC §1.4 item 1

    inducing_seed, restart_seed = np.random.SeedSequence(seed).spawn(2)
    restart_rng = np.random.default_rng(restart_seed)
    std_x = _positive_std(X.std(axis=0))
    std_r = _positive_std(R.std(axis=0))
    floor = np.maximum(config.noise_floor_std, config.noise_floor_rel * R.std(axis=0))

    fitc = config.kind == "fitc"
    optimise_inducing = fitc and config.optimise_inducing
    Xu0 = (
        _initial_inducing(X, config.num_inducing, np.random.default_rng(inducing_seed))
        if fitc
        else None
    )
    layout = _Layout(E, d, config.num_inducing if optimise_inducing else 0)
    log_std_x = np.log(std_x)
    consts = (
        jnp.asarray(X),
        jnp.asarray(R),
        jnp.asarray(log_std_x),
        jnp.asarray(math.log(config.ell_max_ratio)),
        jnp.asarray(math.log(config.snr_max)),
    )
    fixed_args = consts if not fitc or optimise_inducing else (jnp.asarray(Xu0), *consts)
    objective = _ScipyObjective(
        _VALUE_AND_GRAD[(config.kind, optimise_inducing)], layout, fixed_args
    )

    log_ell0 = np.broadcast_to(log_std_x, (E, d))
    log_sf0 = np.log(std_r)
    log_sn0 = log_sf0 - math.log(10.0)
    theta0 = layout.pack(log_ell0, log_sf0, log_sn0, Xu0)
    lower = layout.pack(
        log_ell0 - _LOG_BOX_WIDE,
        log_sf0 - _LOG_BOX_SMALL_SF,
        np.log(floor),
        np.full((layout.M, d), -np.inf),
    )
    upper = layout.pack(
        log_ell0 + _LOG_BOX_WIDE,
        log_sf0 + _LOG_BOX_WIDE,
        np.maximum(log_sf0 + _LOG_BOX_WIDE, np.log(floor) + 1.0),
        np.full((layout.M, d), np.inf),
    )
    hyper_size = E * d + 2 * E
    bounds = scipy.optimize.Bounds(lower, upper)

    results = []
    for restart in range(config.restarts):
        start = theta0.copy()
        if restart > 0:
            start[:hyper_size] += config.perturbation_std * restart_rng.standard_normal(hyper_size)
        start = np.clip(start, lower, upper)
        objective.nonfinite = 0
        results.append(_run_restart(objective, start, bounds, config.max_iterations))

    ok = [i for i, result in enumerate(results) if not result["failed"]]
    if not ok:
        reasons = "; ".join(f"restart {i}: {r['message']}" for i, r in enumerate(results))
        raise RuntimeError(
            f"GP training ({config.kind}, N={N}, d={d}, E={E}) failed in every restart: {reasons}"
        )
    best = min(ok, key=lambda i: results[i]["objective"])
    params = layout.unpack(results[best]["theta"])
    ell, sf2, sn2 = np.exp(params[0]), np.exp(2.0 * params[1]), np.exp(2.0 * params[2])
    if fitc:
        Xu = params[3] if optimise_inducing else Xu0
        model = _BUILD_MODEL["fitc"](X, Y, Xu, ell, sf2, sn2, phi, b)
    else:
        model = _BUILD_MODEL["exact"](X, Y, ell, sf2, sn2, phi, b)
    if not (np.all(np.isfinite(model.beta)) and np.all(np.isfinite(model.variance_matrix))):
        raise RuntimeError(
            f"GP training ({config.kind}): the model at the best hyperparameters is not finite"
        )

    nlml_per_output = results[best]["nlml"]
    report = TrainReport(
        kind=config.kind,
        nlml=float(np.sum(nlml_per_output)),
        nlml_per_output=tuple(float(v) for v in nlml_per_output),
        objective=results[best]["objective"],
        best_restart=best,
        restart_objectives=tuple(r["objective"] for r in results),
        restart_iterations=tuple(r["iterations"] for r in results),
        restart_evaluations=tuple(r["evaluations"] for r in results),
        restart_converged=tuple(r["converged"] for r in results),
        restart_failed=tuple(r["failed"] for r in results),
        restart_messages=tuple(r["message"] for r in results),
        nonfinite_evaluations=tuple(r["nonfinite"] for r in results),
        noise_floor=tuple(float(v) for v in floor),
        wall_time_s=time.perf_counter() - start_time,
    )
    return model, report


def _run_restart(
    objective: _ScipyObjective, start: np.ndarray, bounds, max_iterations: int
) -> dict:
    """One L-BFGS-B run from ``start``; a dict with the end point and what happened."""
    failed = {
        "theta": start,
        "objective": math.nan,
        "nlml": None,
        "iterations": 0,
        "evaluations": 1,
        "converged": False,
        "failed": True,
        "nonfinite": 0,
    }
    value, grad, _ = objective.evaluate(start)
    if not _is_finite_point(value, grad):
        return {**failed, "message": "non-finite objective or gradient at the start point"}
    try:
        result = scipy.optimize.minimize(
            objective,
            start,
            jac=True,
            method="L-BFGS-B",
            bounds=bounds,
            options={"maxiter": max_iterations},
        )
    except (ValueError, FloatingPointError, np.linalg.LinAlgError) as error:
        return {**failed, "nonfinite": objective.nonfinite, "message": f"optimiser error: {error}"}
    value, grad, nlml = objective.evaluate(result.x)
    summary = {
        "iterations": int(result.nit),
        "evaluations": int(result.nfev),
        "nonfinite": objective.nonfinite,
    }
    if not (_is_finite_point(value, grad) and np.all(np.isfinite(nlml))):
        return {**failed, **summary, "message": "non-finite objective at the end point"}
    return {
        **summary,
        "theta": np.asarray(result.x, dtype=np.float64),
        "objective": value,
        "nlml": nlml,
        "converged": bool(result.success),
        "failed": False,
        "message": str(result.message),
    }
