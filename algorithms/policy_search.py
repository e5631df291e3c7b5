"""Policy search: minimise a method's predicted total cost over the policy's parameters.

One jitted value-and-gradient of ``sum_t E[c_t]`` (the method's prediction of ``T + 1`` rows;
with ``PolicySearchConfig.exploration = b``, ``sum_t E[c_t] + b sd[c_t]``)
with respect to :class:`~algorithms.policy.PolicyParams`, driven by the shared L-BFGS
(:mod:`algorithms.core.optimize`: non-finite steps rejected, never worse than the start).
The compiled function is cached per (method, problem, policy noise), so a learning run
compiles it once.

Restarts (``PolicySearchConfig.restarts``) optimise further fresh random starts after the
warm start and keep the lowest predicted cost. With ``PolicySearchConfig.restart_above`` they
run only while no start has reached that predicted cost per row: a search that ended in the
"do nothing" optimum (a predicted cost near 1 a step: the pole left hanging, as when a new
model predicts every earlier policy to fail) tries afresh, a search that found a swing-up
costs no more time.

A safety box keeps the line search out of meaningless regions (the point prediction of
``dallaire`` is steep enough for a first step to reach length-scales of ``e^-300``):
length-scales within ``[1e-2, 1e3]``, pseudo-targets within ``[-10, 10]`` (the sine squashing
already saturates at ``|r| = pi/2``), centres within ``[-100, 100]`` per input.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from algorithms.core.optimize import LBFGSConfig, minimize
from algorithms.dynamics import Dynamics
from algorithms.methods import Method
from algorithms.methods.predictions import Prediction
from algorithms.policy import (
    PolicyConfig,
    PolicyParams,
    initial_policy_params,
    policy_inputs_of,
    rbf_policy,
)
from algorithms.problem import ControlProblem
from algorithms.validation import fresh_seed_sequence, integer


@dataclass(frozen=True)
class PolicySearchConfig:
    """How the policy is optimised.

    Attributes:
        max_iterations: L-BFGS iterations per start (paper: 300).
        history_size: L-BFGS memory (correction pairs).
        restarts: extra starts from fresh random parameters after the warm start (0: none).
        exploration: weight ``b`` of the predicted cost's standard deviation in the objective
            ``sum_t (E[c_t] + b sd[c_t])`` (pilco-matlab's ``cost.expl``): negative values are
            optimistic about uncertain predictions and so explore; 0 (default) is the paper's
            expected total cost.
        restart_above: when set, the ``restarts`` run one after another only while the best
            predicted cost so far, per predicted row (``total / (T + 1)``, in ``[0, 1]`` for
            the saturating cost), is above this value; ``None`` (default): every restart runs.
    """

    max_iterations: int = 300
    history_size: int = 20
    restarts: int = 0
    exploration: float = 0.0
    restart_above: float | None = None

    def __post_init__(self) -> None:
        above = self.restart_above
        if above is not None:
            if isinstance(above, bool) or not isinstance(above, int | float) \
                    or not np.isfinite(above):
                raise ValueError(f"restart_above must be a finite number or None, got {above!r}")
            object.__setattr__(self, "restart_above", float(above))
        if not np.isfinite(self.exploration):
            raise ValueError(f"exploration must be finite, got {self.exploration!r}")
        object.__setattr__(self, "exploration", float(self.exploration))
        for name, minimum in (("max_iterations", 0), ("history_size", 1), ("restarts", 0)):
            object.__setattr__(self, name, integer(name, getattr(self, name), minimum))


@dataclass(frozen=True)
class PolicySearchResult:
    """What :func:`optimise_policy` did.

    Attributes:
        params: the best :class:`PolicyParams` found (the warm start, unchanged, when the
            predicted cost is not finite at any start).
        predicted_cost: its predicted total cost (NaN then); initial_cost: the warm start's.
        iterations, evaluations, rejected: summed over the starts.
        start_costs: the final predicted cost of each start (the warm start first).
        history: ``(iterations + 1,)`` the best cost per iteration of the chosen start.
        wall_time_s: seconds, compilation included.
    """

    params: PolicyParams
    predicted_cost: float
    initial_cost: float
    iterations: int
    evaluations: int
    rejected: int
    start_costs: tuple[float, ...] = field(default_factory=tuple)
    history: np.ndarray = field(default_factory=lambda: np.zeros(0))
    wall_time_s: float = 0.0


def predict(method: Method, params: PolicyParams, dynamics: Dynamics, problem: ControlProblem,
            pseudo_noise_std: float = 0.01) -> Prediction:
    """The method's prediction for the policy ``params`` (compiled once per method)."""
    return _prediction(method, problem, pseudo_noise_std, params, dynamics)


@partial(jax.jit, static_argnums=(0, 1, 2))
def _prediction(method, problem, pseudo_noise_std, params, dynamics):
    return method.predict(rbf_policy(params, problem, pseudo_noise_std), dynamics, problem)


def search_objective(prediction: Prediction, exploration: float = 0.0) -> jax.Array:
    """What the policy search minimises: ``sum_t E[c_t]``, plus ``exploration * sum_t sd[c_t]``
    when ``exploration`` is not 0."""
    total = jnp.sum(prediction.cost_mean)
    if exploration == 0.0:
        return total
    # The floor keeps the gradient finite where a point prediction has no variance.
    return total + exploration * jnp.sum(jnp.sqrt(jnp.maximum(prediction.cost_var, 0.0) + 1e-12))


def _total_cost(method, problem, pseudo_noise_std, exploration, params, dynamics):
    policy = rbf_policy(params, problem, pseudo_noise_std)
    return search_objective(method.predict(policy, dynamics, problem), exploration)


def _ensemble_cost(method, problem, pseudo_noise_std, exploration, params, stacked):
    """The mean of :func:`_total_cost` over models stacked along a leading axis."""
    costs = jax.vmap(lambda dynamics: _total_cost(method, problem, pseudo_noise_std,
                                                  exploration, params, dynamics))(stacked)
    return jnp.mean(costs)


# One compilation per (method, problem, pseudo-noise, exploration) and parameter shapes.
_value_and_grad = jax.jit(jax.value_and_grad(_total_cost, argnums=4),
                          static_argnums=(0, 1, 2, 3))
_ensemble_value_and_grad = jax.jit(jax.value_and_grad(_ensemble_cost, argnums=4),
                                   static_argnums=(0, 1, 2, 3))


def stacked_models(models: Sequence[Dynamics]) -> Dynamics:
    """``models`` (of equal shapes, as the fits of one episode) stacked along a new leading
    axis, for the ensemble objective."""
    return jax.tree_util.tree_map(lambda *leaves: jnp.stack(leaves), *models)


def value_and_gradient(method: Method, params: PolicyParams,
                       dynamics: Dynamics | Sequence[Dynamics], problem: ControlProblem,
                       pseudo_noise_std: float = 0.01, exploration: float = 0.0):
    """The search objective of ``params`` and its gradient (:func:`search_objective`); for
    several models, the mean of their objectives (:func:`optimise_policy`)."""
    objective, argument = _objective_of(dynamics)
    return objective(method, problem, pseudo_noise_std, float(exploration), params, argument)


def _objective_of(dynamics: Dynamics | Sequence[Dynamics]):
    """The compiled value-and-gradient for one model or an ensemble, and its model argument
    (the one model, or the ensemble stacked)."""
    models = (dynamics,) if isinstance(dynamics, Dynamics) else tuple(dynamics)
    if not models:
        raise ValueError("the policy objective needs at least one dynamics model")
    if len(models) == 1:
        return _value_and_grad, models[0]
    return _ensemble_value_and_grad, stacked_models(models)


def compile_count() -> int:
    """Compiled versions of the policy objective in this process (for run reports)."""
    return int(_value_and_grad._cache_size() + _ensemble_value_and_grad._cache_size())


def optimise_policy(method: Method, params0: PolicyParams,
                    dynamics: Dynamics | Sequence[Dynamics], problem: ControlProblem,
                    config: PolicySearchConfig = PolicySearchConfig(),
                    policy_config: PolicyConfig | None = None,
                    seed: int | np.random.SeedSequence = 0) -> PolicySearchResult:
    """Minimise ``method``'s predicted total cost from ``params0`` (and up to
    ``config.restarts`` fresh starts drawn from ``seed``, :func:`_restart_needed`).

    ``dynamics``: one model, or several of equal shapes (an ensemble,
    ``DynamicsConfig.keep="all"``), whose objectives are averaged: the search then minimises
    ``(1/K) sum_k J_k(params)``, and every cost it reports is that mean."""
    start_time = time.perf_counter()
    policy_config = PolicyConfig() if policy_config is None else policy_config
    static = (method, problem, policy_config.pseudo_noise_std, config.exploration)
    objective, argument = _objective_of(dynamics)

    def value_and_grad(params):
        return objective(*static, params, argument)

    lbfgs = LBFGSConfig(max_iterations=config.max_iterations, history_size=config.history_size)
    lower, upper = _safety_box(params0)

    def search(start):
        try:
            return minimize(value_and_grad, _clipped(start, lower, upper), lbfgs,
                            lower=lower, upper=upper)
        except ValueError:  # a start whose predicted cost is not finite: skipped
            return None

    results = [search(params0)]
    fresh = fresh_seed_sequence(seed).spawn(config.restarts) if config.restarts else []
    for child in fresh:
        if not _restart_needed(results, config, problem.horizon + 1):
            break
        results.append(search(initial_policy_params(problem, policy_config, child,
                                                    policy_inputs_of(params0))))
    if all(result is None for result in results):
        # Nothing to optimise (a model whose predictions diverge for every policy, e.g. fitted
        # to one episode of heavy noise): the warm start is returned unchanged, its cost NaN.
        return PolicySearchResult(
            params=jax.tree_util.tree_map(jnp.asarray, params0), predicted_cost=float("nan"),
            initial_cost=float("nan"), iterations=0, evaluations=len(results), rejected=0,
            start_costs=tuple(float("nan") for _ in results), history=np.full(1, np.nan),
            wall_time_s=time.perf_counter() - start_time)
    finite = [i for i, result in enumerate(results) if result is not None]
    best = min(finite, key=lambda i: (results[i].value, i))
    chosen = results[best]
    return PolicySearchResult(
        params=jax.tree_util.tree_map(jnp.asarray, chosen.params),
        predicted_cost=chosen.value,
        initial_cost=chosen.initial_value if results[0] is None else results[0].initial_value,
        iterations=sum(r.iterations for r in results if r is not None),
        evaluations=sum(r.evaluations for r in results if r is not None),
        rejected=sum(r.rejected for r in results if r is not None),
        start_costs=tuple(float("nan") if r is None else r.value for r in results),
        history=chosen.history,
        wall_time_s=time.perf_counter() - start_time,
    )


def _restart_needed(results: list, config: PolicySearchConfig, rows: int) -> bool:
    """Whether one more fresh start runs: always without ``restart_above``, else while no
    finite result has reached a predicted cost of ``restart_above`` per row."""
    if config.restart_above is None:
        return True
    finite = [result.value for result in results if result is not None]
    return not finite or min(finite) / rows > config.restart_above


_LOG_LENGTHSCALE_RANGE = (np.log(1e-2), np.log(1e3))
_TARGET_LIMIT = 10.0
_CENTER_LIMIT = 100.0


def _safety_box(params: PolicyParams) -> tuple[PolicyParams, PolicyParams]:
    def full(value, like):
        return np.full(np.shape(like), value)

    lower = PolicyParams(full(-_CENTER_LIMIT, params.centers), full(-_TARGET_LIMIT, params.targets),
                         full(_LOG_LENGTHSCALE_RANGE[0], params.log_lengthscales))
    upper = PolicyParams(full(_CENTER_LIMIT, params.centers), full(_TARGET_LIMIT, params.targets),
                         full(_LOG_LENGTHSCALE_RANGE[1], params.log_lengthscales))
    return lower, upper


def _clipped(params: PolicyParams, lower: PolicyParams, upper: PolicyParams) -> PolicyParams:
    return jax.tree_util.tree_map(lambda p, lo, hi: jnp.clip(jnp.asarray(p), lo, hi),
                                  params, lower, upper)


