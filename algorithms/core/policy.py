"""RBF policies with trigonometric input augmentation and sine squashing (PILCO's policy)."""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from algorithms.core.linalg import small_matmul, symmetrize
from algorithms.core.moments import se_network_moments
from algorithms.core.trig import (  # noqa: F401  (re-exported: the policy's augmentation)
    augment,
    augmented_moments,
    damped_expm1,
    static_indices,
    trig_moments,
)


def squash_moments(m: jax.Array, S: jax.Array, umax: jax.Array):
    """Moments of ``u = umax (9 sin r + sin 3r) / 8`` for ``r ~ N(m, S)`` (exact for Gaussian
    ``r``).

    Args: m ``(F,)``, S ``(F, F)``, umax ``(F,)``.
    Returns: ``M (F,)``, ``S (F, F)``, ``C (F, F)`` (diagonal) with ``Cov[r, u] = S C``.
    """
    F = m.shape[0]
    m2 = jnp.concatenate([m, 3.0 * m])
    S2 = jnp.block([[S, 3.0 * S], [3.0 * S, 9.0 * S]])
    e = jnp.concatenate([9.0 / 8.0 * umax, 1.0 / 8.0 * umax])
    var2 = jnp.diagonal(S2)
    mean_parts = e * jnp.exp(-0.5 * var2) * jnp.sin(m2)
    half_sum = 0.5 * (var2[:, None] + var2[None, :])
    cov_parts = jnp.outer(e, e) * (
        damped_expm1(S2, half_sum) * jnp.cos(m2[:, None] - m2[None, :])
        - damped_expm1(-S2, half_sum) * jnp.cos(m2[:, None] + m2[None, :])
    )
    M = mean_parts[:F] + mean_parts[F:]
    cov = cov_parts[:F, :F] + cov_parts[:F, F:] + cov_parts[F:, :F] + cov_parts[F:, F:]
    var = jnp.diagonal(S)
    C = jnp.diag(
        umax / 8.0 * (9.0 * jnp.exp(-0.5 * var) * jnp.cos(m) + 3.0 * jnp.exp(-4.5 * var) *
                      jnp.cos(3.0 * m))
    )
    return M, symmetrize(cov), C


def squash(r: jax.Array, umax: jax.Array) -> jax.Array:
    """Sine squashing ``umax (9 sin r + sin 3r) / 8`` in ``[-umax, umax]``."""
    return umax * (9.0 * jnp.sin(r) + jnp.sin(3.0 * r)) / 8.0


@dataclass(frozen=True)
class RBFPolicy:
    """RBF policy ``pi(x) = umax squash(sum_p w_fp exp(-0.5 |(y - c_p) / ell_f|^2))``.

    The policy inputs are ``y = aug(x)[input_idx]``.

    Attributes:
        centers: ``(P, p)`` RBF centres in policy-input space.
        weights: ``(F, P)`` output weights.
        lengthscales: ``(F, p)`` RBF length-scales (not squared).
        umax: ``(F,)`` action bounds: a property of the plant, not a parameter, so it is held
            as a static tuple of floats (no gradient flows into it, and changing it recompiles).
        angle_idx: static state indices that are angles (augmented by sin, cos).
        input_idx: static indices into ``aug(x) = [x, sin x_a1, cos x_a1, ...]``.
    """

    centers: jax.Array
    weights: jax.Array
    lengthscales: jax.Array
    umax: jax.Array
    angle_idx: tuple[int, ...] = (1,)
    input_idx: tuple[int, ...] = (0, 2, 3, 4, 5)

    def __post_init__(self) -> None:
        object.__setattr__(self, "angle_idx", static_indices(self.angle_idx))
        object.__setattr__(self, "input_idx", static_indices(self.input_idx))
        object.__setattr__(self, "umax", tuple(float(u) for u in np.atleast_1d(self.umax)))


jax.tree_util.register_dataclass(
    RBFPolicy,
    data_fields=["centers", "weights", "lengthscales"],
    meta_fields=["umax", "angle_idx", "input_idx"],
)


@dataclass(frozen=True)
class LinearPolicy:
    """Unsquashed affine policy ``u = W x + c`` (exact moments; for tests and baselines).

    Attributes: W ``(F, D)``, offset ``(F,)``.
    """

    W: jax.Array
    offset: jax.Array


jax.tree_util.register_dataclass(LinearPolicy, data_fields=["W", "offset"], meta_fields=[])


@dataclass(frozen=True)
class BeliefPolicy:
    """A policy on the whole belief ``N(m, V)``, not only its mean: ``u = pi([m; s])`` with
    ``s = log sqrt(diag V)`` the belief's log standard deviations (the paper's conclusion:
    a policy that sees the belief's variance). ``policy`` is any policy on the ``2 D``
    inputs ``[m; s]`` (an :class:`RBFPolicy` whose ``input_idx`` reach into them, or a
    :class:`LinearPolicy`).

    In the prediction of a distribution over beliefs, every belief has the same covariance
    (the paper's assumption, ``docs/belief-prediction.md`` §1), so ``s`` is deterministic and
    the policy's input is ``N([mu^m; s], blkdiag(Sigma^m, 0))``: the moments are as exact as
    the policy's own at a Gaussian input. In execution each belief's ``V`` is its own, and
    what the prediction misses is how ``V`` differs between executions.
    """

    policy: RBFPolicy | LinearPolicy


jax.tree_util.register_dataclass(BeliefPolicy, data_fields=["policy"], meta_fields=[])


def belief_input(m: jax.Array, V: jax.Array) -> jax.Array:
    """``[m; log sqrt(diag V)]`` ``(2 D,)``, the input of a :class:`BeliefPolicy`."""
    return jnp.concatenate([m, 0.5 * jnp.log(jnp.diagonal(V))])


def belief_policy_action(policy: BeliefPolicy, m: jax.Array, V: jax.Array) -> jax.Array:
    """The action ``(F,)`` of a :class:`BeliefPolicy` at the belief ``N(m, V)``."""
    return policy_action(policy.policy, belief_input(m, V))


def belief_policy_moments(policy: BeliefPolicy, mu: jax.Array, Sig: jax.Array, V: jax.Array):
    """Moments of the action of a :class:`BeliefPolicy` over belief means ``N(mu, Sig)`` that
    share the covariance ``V``: the policy's moments at ``N([mu; s], blkdiag(Sig, 0))``.

    Returns: ``M (F,)``, ``S (F, F)``, ``C (D, F)`` with ``Cov[m, u] = Sig C`` (the rows of
    the inner policy's ``C`` for ``m``; those for ``s`` meet a zero covariance).
    """
    D = mu.shape[0]
    S_in = jnp.zeros((2 * D, 2 * D)).at[:D, :D].set(Sig)
    M_u, S_u, C = policy_moments(policy.policy, belief_input(mu, V), S_in)
    return M_u, S_u, C[:D]


def policy_action(policy: RBFPolicy | LinearPolicy, x: jax.Array) -> jax.Array:
    """Deterministic action ``u (F,)`` for ``x (D,)``, or ``(n, F)`` for ``x (n, D)``."""
    x = jnp.asarray(x, dtype=jnp.float64)
    if isinstance(policy, LinearPolicy):
        return x @ policy.W.T + policy.offset
    y = augment(x, policy.angle_idx)[..., np.array(policy.input_idx)]
    scaled = (y[..., None, None, :] - policy.centers) / policy.lengthscales[:, None, :]
    # scaled: (..., F, P, p)
    activation = jnp.exp(-0.5 * jnp.sum(scaled * scaled, axis=-1))
    r = jnp.sum(policy.weights * activation, axis=-1)
    return squash(r, jnp.asarray(policy.umax))


def policy_moments(policy: RBFPolicy | LinearPolicy, m: jax.Array, S: jax.Array):
    """Chained moments of the action at ``x ~ N(m, S)``: trig augmentation, RBF network, sine
    squash, each stage moment matched (exact for a Gaussian input, the chain approximate).

    Returns: ``M (F,)``, ``S (F, F)``, ``C (D, F)`` with ``Cov[x, u] = S C``.
    """
    if isinstance(policy, LinearPolicy):
        return policy.W @ m + policy.offset, symmetrize(policy.W @ S @ policy.W.T), policy.W.T
    mu_y, S_y, C_xy = augmented_moments(m, S, policy.angle_idx, policy.input_idx)
    mean_r, cov_r, C_yr, _ = se_network_moments(
        policy.centers, policy.weights, policy.lengthscales, mu_y, S_y
    )
    M_u, S_u, C_ru = squash_moments(mean_r, cov_r, jnp.asarray(policy.umax))
    return M_u, S_u, small_matmul(small_matmul(C_xy, C_yr), C_ru)
