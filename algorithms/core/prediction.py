"""One-step predictions of the three prediction modes: filtered (paper eqs. 5-10, appendix E;
``docs/belief-prediction.md``), Dallaire's MAP and PILCO's unfiltered one."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from algorithms.core.belief import belief_update, lossy_belief_update
from algorithms.core.gp import GPModel, gp_predict
from algorithms.core.linalg import small_matmul, symmetrize, zero_action_block
from algorithms.core.moments import gp_moments, gp_moments_hierarchical
from algorithms.core.policy import (
    BeliefPolicy,
    RBFPolicy,
    belief_policy_moments,
    policy_action,
    policy_moments,
)


def joint_with_action(mu: jax.Array, Sigma: jax.Array, policy_input_cov: jax.Array, policy):
    """Moment-matched joint of ``[x; u]`` where ``Cov[x, u] = Sigma C``.

    ``C`` comes from the policy at ``N(mu, policy_input_cov)``. Returns ``mu~ (d,)``,
    ``Sigma~ (d, d)`` and the policy's ``(M_u, S_u, C)``.
    """
    return joint_from_action_moments(mu, Sigma, *policy_moments(policy, mu, policy_input_cov))


def joint_from_action_moments(mu: jax.Array, Sigma: jax.Array, M_u, S_u, C):
    """:func:`joint_with_action` from the action's moments ``(M_u, S_u, C)``."""
    cross = small_matmul(Sigma, C)
    mu_tilde = jnp.concatenate([mu, M_u])
    Sigma_tilde = jnp.block([[Sigma, cross], [cross.T, S_u]])
    return mu_tilde, symmetrize(Sigma_tilde), (M_u, S_u, C)


def unfiltered_step(model: GPModel, policy: RBFPolicy, mu_x, Sig_x, Seps, Sw):
    """PILCO / Deisenroth-Peters prediction step: the state is predicted unfiltered.

    The policy sees ``Z_t ~ N(mu_x, Sig_x + Seps)`` and ``Cov[X, U] = Sig_x C^{zu}`` (since
    ``Cov[X, Z] = Sig_x``).

    Args: model, policy, mu_x ``(D,)``, Sig_x ``(D, D)``, Seps, Sw ``(D, D)``.
    Returns: ``mu_x (D,)``, ``Sig_x (D, D)`` at ``t+1`` (with ``Sw``).
    """
    mu_tilde, Sigma_tilde, _ = joint_with_action(mu_x, Sig_x, Sig_x + Seps, policy)
    mu_next, Sig_next, _ = gp_moments(model, mu_tilde, Sigma_tilde)
    return mu_next, symmetrize(Sig_next + Sw)


class FilteredStepParts(NamedTuple):
    """Every intermediate of one filtered prediction step (``docs/belief-prediction.md`` §5),
    for tests and plots."""

    mu_u: jax.Array  # mu^m_{t|t} (D,)
    Sig_u: jax.Array  # Sigma^m_{t|t} (D, D)
    V_u: jax.Array  # Vbar_{t|t} (D, D)
    Mu: jax.Array  # action mean (F,)
    Su: jax.Array  # action covariance (F, F)
    Cmu: jax.Array  # Sigma^{-1} Cov[M, U] (D, F)
    mu_tilde: jax.Array  # (d,)
    Sig_tilde: jax.Array  # (d, d)
    V_tilde: jax.Array  # (d, d), zero action block
    C: jax.Array  # GP input-output term (d, E)
    mu_next: jax.Array  # mu^m_{t+1|t}
    Sig_next: jax.Array  # Sigma^m_{t+1|t}
    V_next: jax.Array  # Vbar_{t+1|t} including Sw


def filtered_step_parts(model, policy, mu_m, Sig_m, Vbar, Seps, Sw,
                        frame_loss: float = 0.0) -> FilteredStepParts:
    """:func:`filtered_step` returning all intermediates."""
    if frame_loss == 0.0:
        mu_u, Sig_u, V_u = belief_update(mu_m, Sig_m, Vbar, Seps)
    else:
        mu_u, Sig_u, V_u = lossy_belief_update(mu_m, Sig_m, Vbar, Seps, frame_loss)
    # The policy sees the belief mean only, so its input covariance is Sigma^m_{t|t}, not
    # Sigma^m + Vbar (docs/belief-prediction.md §3); a BeliefPolicy sees the belief's
    # deterministic log standard deviations too.
    if isinstance(policy, BeliefPolicy):
        mu_tilde, Sig_tilde, (Mu, Su, Cmu) = joint_from_action_moments(
            mu_u, Sig_u, *belief_policy_moments(policy, mu_u, Sig_u, V_u))
    else:
        mu_tilde, Sig_tilde, (Mu, Su, Cmu) = joint_with_action(mu_u, Sig_u, Sig_u, policy)
    V_tilde = zero_action_block(V_u, Mu.shape[0])
    mu_next, Sig_next, V_next, C = gp_moments_hierarchical(model, mu_tilde, Sig_tilde, V_tilde)
    return FilteredStepParts(
        mu_u, Sig_u, V_u, Mu, Su, Cmu, mu_tilde, Sig_tilde, V_tilde, C,
        mu_next, Sig_next, symmetrize(V_next + Sw),
    )


def filtered_step(model: GPModel, policy: RBFPolicy, mu_m, Sig_m, Vbar, Seps, Sw,
                  frame_loss: float = 0.0):
    """Filtered PILCO prediction step: the update with a random observation (paper eq. 7), the
    policy on the belief mean, the GP step at a hierarchically uncertain input (appendix E).
    (Its counterpart during execution, with a real observation, is
    :func:`algorithms.core.belief.execution_filter_step`.)

    Args: all at ``t|t-1``: mu_m ``(D,)``, Sig_m, Vbar, Seps, Sw ``(D, D)``; frame_loss: the
        probability that this step's frame is lost (a Python float; the update is then
        :func:`~algorithms.core.belief.lossy_belief_update`).
    Returns: ``mu_m, Sig_m, Vbar`` at ``t+1|t`` (``Vbar`` includes ``Sw``).
    """
    parts = filtered_step_parts(model, policy, mu_m, Sig_m, Vbar, Seps, Sw, frame_loss)
    return parts.mu_next, parts.Sig_next, parts.V_next


def map_step(model: GPModel, policy: RBFPolicy, m: jax.Array):
    """Dallaire-style MAP prediction step: ``m_{t+1} = E_f f([m; pi(m)])``, the GP's posterior
    mean (the most probable observation leaves the filter's mean unchanged).

    Returns: ``m_next (D,)``, ``u (F,)``.
    """
    u = policy_action(policy, m)
    mean, _ = gp_predict(model, jnp.concatenate([m, u])[None, :])
    return mean[0], u
