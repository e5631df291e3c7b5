"""Bayes filtering of beliefs: the execution filter (paper eqs. 2-4, the dynamics step of
appendix D) and the prediction-phase update of a distribution over beliefs (paper eq. 7;
``docs/belief-prediction.md`` §2), also for a camera that loses frames (§2a)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from algorithms.core.gp import GPModel
from algorithms.core.linalg import small_matmul, spd_solve, symmetrize
from algorithms.core.moments import gp_moments_known_action
from algorithms.core.policy import RBFPolicy, policy_action


def filter_update(m: jax.Array, V: jax.Array, z: jax.Array, Seps: jax.Array):
    """Bayes update of ``N(m, V)`` with the observation ``z = x + eps``, ``eps ~ N(0, Seps)``.

    ``m_post = W_m m + W_z z``, ``V_post = W_m V`` (paper eqs. 2-4), computed as
    ``m + V (V + Seps)^{-1} (z - m)`` and ``V - V (V + Seps)^{-1} V`` with one SPD solve.

    Args: m ``(D,)``, V ``(D, D)``, z ``(D,)``, Seps ``(D, D)``.
    Returns: ``m_post (D,)``, ``V_post (D, D)``.
    """
    gain_t = spd_solve(V + Seps, V)  # W_z^T = (V + Seps)^{-1} V
    m_post = m + gain_t.T @ (z - m)
    V_post = V - V @ gain_t
    return m_post, symmetrize(V_post)


def filter_predict(model: GPModel, m: jax.Array, V: jax.Array, u: jax.Array, Sw: jax.Array):
    """Execution-filter prediction through the GP at ``N([m; u], blkdiag(V, 0))`` (the action
    is known: appendix D).

    Returns: ``m_next (D,)``, ``V_next (D, D)`` including the process noise ``Sw``.
    """
    m_next, V_next, _ = gp_moments_known_action(model, m, V, u)
    return m_next, symmetrize(V_next + Sw)


def execution_filter_step(
    model: GPModel,
    policy: RBFPolicy,
    m_prior: jax.Array,
    V_prior: jax.Array,
    z: jax.Array,
    Seps: jax.Array,
    Sw: jax.Array,
):
    """One step of filtered execution: update with ``z_t``, act on ``m_{t|t}``, predict.

    (Execution, with a real observation; the prediction-phase step over a distribution of
    beliefs is :func:`algorithms.core.prediction.filtered_step`.)
    Returns: ``u_t (F,)``, ``m_{t|t}``, ``V_{t|t}``, ``m_{t+1|t}``, ``V_{t+1|t}``. Vmap it over
    executions (beliefs and observations batched, model and policy shared).
    """
    m_post, V_post = filter_update(m_prior, V_prior, z, Seps)
    u = policy_action(policy, m_post)
    m_next, V_next = filter_predict(model, m_post, V_post, u, Sw)
    return u, m_post, V_post, m_next, V_next


def belief_observation_joint(Sig_m: jax.Array, Vbar: jax.Array, Seps: jax.Array) -> jax.Array:
    """Covariance ``(2D, 2D)`` of ``[M_{t|t-1}; Z_t]`` (paper eq. 6; means are both ``mu^m``)."""
    Sigma_z = Sig_m + Vbar + Seps
    return jnp.block([[Sig_m, Sig_m], [Sig_m, Sigma_z]])


def belief_update(mu_m: jax.Array, Sig_m: jax.Array, Vbar: jax.Array, Seps: jax.Array):
    """Update of a distribution over beliefs with a random future observation (paper eq. 7).

    ``mu^m`` is unchanged, ``Sigma^m += Vbar (Vbar + Seps)^{-1} Vbar``, ``Vbar -= the same``:
    the latent marginal ``Sigma^m + Vbar`` is conserved. This is the four-term form with the
    cross-covariance of ``[M; Z]``; the 2016 draft's block-diagonal form is wrong
    (``docs/belief-prediction.md`` §2).

    Args: mu_m ``(D,)``, Sig_m ``(D, D)``, Vbar ``(D, D)``, Seps ``(D, D)`` (all at ``t|t-1``).
    Returns: ``mu_m``, ``Sig_m``, ``Vbar`` at ``t|t``.
    """
    moved = small_matmul(Vbar, spd_solve(Vbar + Seps, Vbar))
    moved = symmetrize(moved)
    return mu_m, symmetrize(Sig_m + moved), symmetrize(Vbar - moved)


def lossy_belief_update(mu_m: jax.Array, Sig_m: jax.Array, Vbar: jax.Array, Seps: jax.Array,
                        loss_probability: float):
    """:func:`belief_update` for a camera that loses each frame with probability ``p``
    (``docs/belief-prediction.md`` §2a).

    A lost frame leaves a belief as it was (the filter predicts without an update), so the
    beliefs at ``t|t`` are a two-component mixture: updated with probability ``1 - p``, not
    with ``p``. Both components have the mean ``mu^m``; the mixture's moments, matched exactly,
    are ``Sigma^m += (1 - p) Vbar (Vbar + Seps)^{-1} Vbar`` and ``Vbar -=`` the same (the
    expected belief covariance), so the latent marginal is conserved as without losses.
    What is approximate is treating the mixture as one Gaussian with one ``Vbar`` from here on.

    Args: as :func:`belief_update`, and ``loss_probability`` ``p`` in ``[0, 1]`` (a Python
        float: ``p = 0`` is :func:`belief_update`; ``p = 1`` returns the inputs).
    Returns: ``mu_m``, ``Sig_m``, ``Vbar`` at ``t|t``.
    """
    p = float(loss_probability)
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"loss_probability must lie in [0, 1], got {loss_probability!r}")
    if p == 0.0:
        return belief_update(mu_m, Sig_m, Vbar, Seps)
    moved = (1.0 - p) * symmetrize(small_matmul(Vbar, spd_solve(Vbar + Seps, Vbar)))
    return mu_m, symmetrize(Sig_m + moved), symmetrize(Vbar - moved)
