"""Multi-step trajectory predictions and their expected costs (paper section 4, eqs. 5-10).

Each rollout is one ``lax.scan`` over ``horizon`` steps with static shapes, so one compiled
function serves a whole learning run. The moment-matching steps are rematerialised in the
gradient (``jax.checkpoint``): the backward pass recomputes each step's intermediates instead
of storing them (faster here, see ``docs/performance.md``).

All take ``(policy, model, mu0, V0, Seps, Sw, horizon, cost)``: the policy first, as the
argument the ``value_and_grad_*`` functions differentiate, and the cost last, as data (a
:class:`~algorithms.core.cost.SaturatingCost`, a pytree: its parameters are traced, so costs
of the same shape share one compilation). Rows are ``t = 0 .. horizon`` (``horizon + 1``
rows): the state distribution before the action at ``t`` and its cost. The objective is the
sum of the expected costs over all rows (``gamma = 1``; the ``t = 0`` row is
policy-independent). See ``docs/timeline.md``.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from algorithms.core.cost import SaturatingCost
from algorithms.core.gp import GPModel
from algorithms.core.policy import RBFPolicy
from algorithms.core.prediction import filtered_step, map_step, unfiltered_step


class UnfilteredRollout(NamedTuple):
    """PILCO prediction: ``X_t ~ N(mean_t, cov_t)``."""

    mean: jax.Array  # (H+1, D)
    cov: jax.Array  # (H+1, D, D)
    cost_mean: jax.Array  # (H+1,)
    cost_var: jax.Array  # (H+1,)


class FilteredRollout(NamedTuple):
    """Filtered PILCO prediction at ``t|t-1``: ``M ~ N(mu_m, Sig_m)``, beliefs ``N(M, Vbar)``.

    The implied latent state is ``N(mu_m, Sig_m + Vbar)``, on which the cost is taken
    (``docs/belief-prediction.md`` §5).
    """

    mu_m: jax.Array  # (H+1, D)
    Sig_m: jax.Array  # (H+1, D, D)
    Vbar: jax.Array  # (H+1, D, D)
    cost_mean: jax.Array  # (H+1,)
    cost_var: jax.Array  # (H+1,)


class MapRollout(NamedTuple):
    """Dallaire MAP prediction: a deterministic state sequence with point costs."""

    mean: jax.Array  # (H+1, D)
    action: jax.Array  # (H+1, F), action at each row (the last one is never applied)
    cost: jax.Array  # (H+1,)


def _stack_first(first, rest):
    return jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b], axis=0), first, rest)


@partial(jax.jit, static_argnames=("horizon",))
def rollout_unfiltered(
    policy: RBFPolicy,
    model: GPModel,
    mu0: jax.Array,
    V0: jax.Array,
    Seps: jax.Array,
    Sw: jax.Array,
    horizon: int,
    cost: SaturatingCost,
) -> UnfilteredRollout:
    """Unfiltered (PILCO, Deisenroth-Peters) prediction from ``X_0 ~ N(mu0, V0)``.

    The policy sees the observation ``Z_t = X_t + eps_t`` (``Seps``); ``Sw`` is process noise.
    """

    @partial(jax.checkpoint, prevent_cse=False)  # safe in a scan body (no CSE across steps)
    def step(carry, _):
        mu, Sig = unfiltered_step(model, policy, carry[0], carry[1], Seps, Sw)
        return (mu, Sig), (mu, Sig)

    _, (means, covs) = lax.scan(step, (mu0, V0), None, length=horizon)
    means, covs = _stack_first((mu0, V0), (means, covs))
    cost_mean, cost_var = jax.vmap(cost.moments)(means, covs)
    return UnfilteredRollout(means, covs, cost_mean, cost_var)


@partial(jax.jit, static_argnames=("horizon", "frame_loss"))
def rollout_filtered(
    policy: RBFPolicy,
    model: GPModel,
    mu0: jax.Array,
    V0: jax.Array,
    Seps: jax.Array,
    Sw: jax.Array,
    horizon: int,
    cost: SaturatingCost,
    frame_loss: float = 0.0,
) -> FilteredRollout:
    """Filtered PILCO prediction: a distribution over beliefs (paper eqs. 5-10).

    Starts from ``(mu^m, Sigma^m, Vbar)_{0|-1} = (mu0, 0, V0)``, the prior updated with ``z_0``
    before ``u_0`` as in execution (``docs/timeline.md``); each step is update, policy on the
    belief mean, hierarchical GP step. The cost is taken on ``N(mu^m, Sigma^m + Vbar)`` at
    ``t|t-1``, the implied distribution of the latent state. ``frame_loss`` (a Python float):
    the probability that a frame after ``z_0`` is lost (``docs/belief-prediction.md`` §2a).
    """

    def step_with(loss):
        @partial(jax.checkpoint, prevent_cse=False)  # safe in a scan body (no CSE across steps)
        def step(carry, _):
            nxt = filtered_step(model, policy, *carry, Seps, Sw, frame_loss=loss)
            return nxt, nxt

        return step

    start = (mu0, jnp.zeros_like(V0), V0)
    if frame_loss == 0.0:
        _, rest = lax.scan(step_with(0.0), start, None, length=horizon)
    else:  # z_0 always arrives (cameras.py), the later frames with probability 1 - frame_loss
        first, _ = step_with(0.0)(start, None)
        _, later = lax.scan(step_with(frame_loss), first, None, length=horizon - 1)
        rest = _stack_first(first, later)
    mu_m, Sig_m, Vbar = _stack_first(start, rest)
    cost_mean, cost_var = jax.vmap(cost.moments)(mu_m, Sig_m + Vbar)
    return FilteredRollout(mu_m, Sig_m, Vbar, cost_mean, cost_var)


@partial(jax.jit, static_argnames=("horizon",))
def rollout_map(
    policy: RBFPolicy,
    model: GPModel,
    mu0: jax.Array,
    V0: jax.Array,
    Seps: jax.Array,
    Sw: jax.Array,
    horizon: int,
    cost: SaturatingCost,
) -> MapRollout:
    """Dallaire's MAP prediction: ``m_{t+1} = E_f f([m_t; pi(m_t)])`` with point costs ``c(m_t)``.

    The most probable observation leaves a filter's mean unchanged, so the belief mean follows
    the GP's posterior mean; ``V0``, ``Seps`` and ``Sw`` do not enter the mean recursion or a
    point cost (they are taken for the same signature as the other rollouts).
    """
    del V0, Seps, Sw

    def step(m, _):
        m_next, u = map_step(model, policy, m)
        return m_next, (m_next, u)

    last, (means, actions) = lax.scan(step, mu0, None, length=horizon)
    means = jnp.concatenate([mu0[None], means], axis=0)
    _, last_action = map_step(model, policy, last)
    actions = jnp.concatenate([actions, last_action[None]], axis=0)
    return MapRollout(means, actions, cost.value(means))


def expected_cost_unfiltered(policy, model, mu0, V0, Seps, Sw, horizon: int,
                             cost: SaturatingCost) -> jax.Array:
    """Total expected cost ``sum_t E[c(X_t)]`` of the unfiltered prediction (a scalar)."""
    return jnp.sum(rollout_unfiltered(policy, model, mu0, V0, Seps, Sw, horizon, cost)
                   .cost_mean)


def expected_cost_filtered(policy, model, mu0, V0, Seps, Sw, horizon: int,
                           cost: SaturatingCost) -> jax.Array:
    """Total expected cost of the filtered prediction (a scalar)."""
    return jnp.sum(rollout_filtered(policy, model, mu0, V0, Seps, Sw, horizon, cost)
                   .cost_mean)


def total_cost_map(policy, model, mu0, V0, Seps, Sw, horizon: int,
                   cost: SaturatingCost) -> jax.Array:
    """Total (deterministic) cost of the MAP prediction (a scalar)."""
    return jnp.sum(rollout_map(policy, model, mu0, V0, Seps, Sw, horizon, cost).cost)


value_and_grad_unfiltered = jax.jit(
    jax.value_and_grad(expected_cost_unfiltered), static_argnames=("horizon",)
)
value_and_grad_filtered = jax.jit(
    jax.value_and_grad(expected_cost_filtered), static_argnames=("horizon",)
)
value_and_grad_map = jax.jit(jax.value_and_grad(total_cost_map), static_argnames=("horizon",))
