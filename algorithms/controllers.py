"""What runs during execution: a policy and the state it keeps between control steps.

A :class:`ControllerKind` is a pair of pure JAX functions, ``init(params) -> state`` and
``step(params, state, z_t) -> (state, u_t)``, so one compiled, vmapped call steps many
executions at once. The two kinds the methods use:

* :data:`OBSERVATION_FEEDBACK` (PILCO): ``u_t = pi(z_t)``, the policy on the raw observation;
* :data:`FILTERED` (the other three): a Bayes filter with the learnt dynamics (paper eqs. 2-4),
  timeline (B) of ``docs/timeline.md``: the prior ``N(mu_0, V_0)`` is updated with ``z_0``
  before ``u_0``; per step update with ``z_t``, act on the posterior mean
  ``u_t = pi(m_{t|t})``, predict ``b_{t+1|t}`` through the GP at ``N([m; u], blkdiag(V, 0))``;
* :data:`FILTERED_BELIEF` (``filtered-pilco-belief``): the same filter, the policy on the whole
  posterior, ``u_t = pi([m_{t|t}; log sqrt(diag V_{t|t})])`` (a
  :class:`~algorithms.core.BeliefPolicy`).

:class:`Controller` binds a kind to its parameters for users: ``state = c.init()``, then per
control step ``state, u = c.step(state, z)`` with ``z`` of shape ``(D,)`` (numpy or JAX).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cache, partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from algorithms.core.belief import filter_predict, filter_update
from algorithms.core.policy import BeliefPolicy, RBFPolicy, belief_policy_action, policy_action
from algorithms.dynamics import Dynamics


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class ControllerParams:
    """Everything a controller computes with.

    Attributes:
        policy: the :class:`~algorithms.core.RBFPolicy` (a
            :class:`~algorithms.core.BeliefPolicy` for :data:`FILTERED_BELIEF`).
        dynamics: the learnt :class:`~algorithms.dynamics.Dynamics` (the filter's model).
        prior_mean: ``(D,)`` the filter's prior ``mu_0`` at ``t|t-1 = 0|-1``.
        prior_cov: ``(D, D)`` its covariance ``V_0``.
    """

    policy: RBFPolicy | BeliefPolicy
    dynamics: Dynamics
    prior_mean: jax.Array
    prior_cov: jax.Array


class FilterState(NamedTuple):
    """The filter's belief: the prior for the next step and the posterior of the last one."""

    prior_mean: jax.Array  # m_{t+1|t} (D,)
    prior_cov: jax.Array  # V_{t+1|t} (D, D)
    posterior_mean: jax.Array  # m_{t|t} (D,)
    posterior_cov: jax.Array  # V_{t|t} (D, D)


@dataclass(frozen=True)
class ControllerKind:
    """A controller as pure functions (hashable: compiled functions are cached per kind).

    Attributes:
        name: ``"observation"`` or ``"filter"`` for the built-in kinds (stored in checkpoints).
        init: ``params -> state``.
        step: ``(params, state, z) -> (state, u)`` for one execution; ``z (D,)``, ``u (F,)``.
        belief: ``state -> (m_{t|t}, V_{t|t})`` or None for a kind without a filter.
        missing: ``(params, state, z) -> (state, u)`` for a control step whose camera frame
            was lost (``z`` is then the camera's held last reading), or None: the kind steps
            on the held reading as on any other.
    """

    name: str
    init: Callable[[ControllerParams], Any]
    step: Callable[[ControllerParams, Any, jax.Array], tuple[Any, jax.Array]]
    belief: Callable[[Any], tuple[jax.Array, jax.Array]] | None = None
    missing: Callable[[ControllerParams, Any, jax.Array], tuple[Any, jax.Array]] | None = None


def _observation_init(params: ControllerParams) -> jax.Array:
    return jnp.zeros(())  # no memory


def _observation_step(params: ControllerParams, state, z):
    return state, policy_action(params.policy, z)


def _filter_init(params: ControllerParams) -> FilterState:
    return FilterState(params.prior_mean, params.prior_cov, params.prior_mean, params.prior_cov)


def _act_on_mean(policy, m, V):
    """PILCO's and Filtered PILCO's action: the policy on the posterior mean ``m``."""
    del V
    return policy_action(policy, m)


def _act_on_belief(policy, m, V):
    """The action of a policy on the whole posterior ``N(m, V)``: a checkpoint of
    :data:`FILTERED_BELIEF` holds the inner RBF policy on ``[m; log sd]``, seen here as the
    :class:`~algorithms.core.BeliefPolicy` it is."""
    belief_policy = policy if isinstance(policy, BeliefPolicy) else BeliefPolicy(policy)
    return belief_policy_action(belief_policy, m, V)


def _filter_step(act, params: ControllerParams, state: FilterState, z):
    """A delivered frame: the filter's update by ``z``, ``act(policy, m, V)`` on the posterior
    ``N(m, V)`` at ``t|t``, then the prediction to ``t+1|t``."""
    dynamics = params.dynamics
    m, V = filter_update(state.prior_mean, state.prior_cov, z, dynamics.obs_noise_cov)
    u = act(params.policy, m, V)
    m_next, V_next = filter_predict(dynamics.model, m, V, u, dynamics.process_noise_cov)
    return FilterState(m_next, V_next, m, V), u


def _filter_missing(act, params: ControllerParams, state: FilterState, z):
    """A lost frame: no update (the posterior is the prior ``b_{t|t-1}``), then act and
    predict as on any step; ``z`` is not used."""
    del z
    dynamics = params.dynamics
    m, V = state.prior_mean, state.prior_cov
    u = act(params.policy, m, V)
    m_next, V_next = filter_predict(dynamics.model, m, V, u, dynamics.process_noise_cov)
    return FilterState(m_next, V_next, m, V), u


def _filter_belief(state: FilterState):
    return state.posterior_mean, state.posterior_cov


OBSERVATION_FEEDBACK = ControllerKind("observation", _observation_init, _observation_step)
FILTERED = ControllerKind("filter", _filter_init, partial(_filter_step, _act_on_mean),
                          _filter_belief, partial(_filter_missing, _act_on_mean))
# FILTERED's filter with the policy on the whole posterior.
FILTERED_BELIEF = ControllerKind("filter-belief", _filter_init,
                                 partial(_filter_step, _act_on_belief), _filter_belief,
                                 partial(_filter_missing, _act_on_belief))
CONTROLLER_KINDS = {kind.name: kind for kind in (OBSERVATION_FEEDBACK, FILTERED,
                                                 FILTERED_BELIEF)}


@cache
def _compiled(kind: ControllerKind):
    """The kind's jitted init, step and their batched versions (params shared)."""
    batched_step = jax.vmap(kind.step, in_axes=(None, 0, 0))
    batched_init = jax.jit(lambda params, n: jax.vmap(lambda _: kind.init(params))(jnp.arange(n)),
                           static_argnums=1)
    belief = None if kind.belief is None else jax.jit(jax.vmap(kind.belief))
    return jax.jit(kind.init), jax.jit(kind.step), batched_init, jax.jit(batched_step), belief


@cache
def _compiled_missing(kind: ControllerKind):
    """The kind's step for a lost frame, and the batched step that chooses per execution
    between it and the ordinary step (``valid (n,)``)."""

    def either(params, state, z, valid):
        return jax.lax.cond(valid, kind.step, kind.missing, params, state, z)

    return jax.jit(kind.missing), jax.jit(jax.vmap(either, in_axes=(None, 0, 0, 0)))


class Controller:
    """A controller ready to run on any simulator (see the module docstring).

    ``init()``/``step(state, z)`` run one execution; ``init_batch(n)``/``step_batch(states,
    Z)``/``belief_batch(states)`` run ``n`` at once (one compiled call per control step).
    """

    def __init__(self, kind: ControllerKind, params: ControllerParams) -> None:
        self.kind = kind
        self.params = params
        self._state_dim = int(np.shape(params.prior_mean)[0])

    def init(self) -> Any:
        """The state before the first observation ``z_0``."""
        return _compiled(self.kind)[0](self.params)

    def step(self, state: Any, z: Any, valid: bool = True) -> tuple[Any, np.ndarray]:
        """``state, u = step(state, z)``: ``z (D,)`` the noisy observation, ``u (F,)`` numpy;
        ``valid=False``: the camera lost this frame (``z`` its held last reading), so a
        filter predicts without an update."""
        z = self._checked(z, (self._state_dim,))
        if not valid and self.kind.missing is not None:
            state, u = _compiled_missing(self.kind)[0](self.params, state, z)
        else:
            state, u = _compiled(self.kind)[1](self.params, state, z)
        return state, np.asarray(u)

    def belief(self, state: Any) -> tuple[np.ndarray, np.ndarray] | None:
        """The filter's ``m_{t|t}, V_{t|t}`` after the last step (None without a filter)."""
        if self.kind.belief is None:
            return None
        mean, cov = self.kind.belief(state)
        return np.asarray(mean), np.asarray(cov)

    def init_batch(self, n: int) -> Any:
        return _compiled(self.kind)[2](self.params, int(n))

    def step_batch(self, states: Any, observations: Any, valid: Any = None
                   ) -> tuple[Any, np.ndarray]:
        """One step of ``n`` executions; ``valid (n,)`` bool marks the frames that arrived
        (None: all of them)."""
        Z = self._checked(observations, (None, self._state_dim))
        if valid is None or self.kind.missing is None or bool(np.all(valid)):
            states, U = _compiled(self.kind)[3](self.params, states, Z)
        else:
            valid = jnp.asarray(np.asarray(valid, dtype=bool))
            states, U = _compiled_missing(self.kind)[1](self.params, states, Z, valid)
        return states, np.asarray(U)

    def belief_batch(self, states: Any) -> tuple[np.ndarray, np.ndarray] | None:
        belief = _compiled(self.kind)[4]
        if belief is None:
            return None
        mean, cov = belief(states)
        return np.asarray(mean), np.asarray(cov)

    @staticmethod
    def _checked(z: Any, shape: tuple[int | None, ...]) -> jax.Array:
        array = jnp.asarray(z, dtype=jnp.float64)
        if array.ndim != len(shape) or any(
                want is not None and got != want for got, want in zip(array.shape, shape,
                                                                      strict=True)):
            raise ValueError(f"observation must have shape {shape} (None: any), got "
                             f"{array.shape}")
        if not bool(jnp.all(jnp.isfinite(array))):
            raise ValueError("observation contains NaN or inf")
        return array
