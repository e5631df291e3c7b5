"""The cartpole saturating cost in the paper's convention (paper section 5).

``theta = 0`` upright, tip at ``(x_c - l sin theta, l cos theta)``, goal ``(0, l)``,
``c = 1 - exp(-d^2 / (2 sigma_c^2))``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from algorithms.core.linalg import cho_solve, cholesky, logdet_from_cholesky
from algorithms.core.policy import trig_moments
from algorithms.problem import COST_WIDTH, POLE_LENGTH, CostWidth, cost_widths, saturating_cost


def cartpole_cost(x: jax.Array, l: float = POLE_LENGTH, sigma_c: CostWidth = COST_WIDTH
                  ) -> jax.Array:
    """Point cost of states ``x (..., 4)`` (paper order), in ``[0, 1]``, shape ``(...)``; a tuple
    ``sigma_c`` gives the scale mixture of those widths."""
    return saturating_cost(jnp.asarray(x, dtype=jnp.float64), l, sigma_c, xp=jnp)


def _scaled_offset_moments(m, S, l, sigma_c):
    """Moments of ``z = [x_c - l sin th, l (cos th - 1)] / sigma_c``, ``|z|^2 = d^2 / sigma_c^2``.

    This is the quadratic form ``d^2 = (y - y*)^T W (y - y*)`` in ``y = [x_c, sin th, cos th]``,
    ``y* = [0, 0, 1]``, with ``W = B B^T`` factored (``W`` has rank 2), which keeps every matrix
    symmetric positive definite.
    """
    M_t, V_t, _ = trig_moments(m, S, (1,))
    e_sin, e_cos = M_t[0], M_t[1]
    mean_y = jnp.array([m[0], e_sin, e_cos])
    cov_xc_trig = S[0, 1] * jnp.array([e_cos, -e_sin])  # Stein: Cov[x_c, sin], Cov[x_c, cos]
    cov_y = jnp.block([[S[0:1, 0:1], cov_xc_trig[None, :]], [cov_xc_trig[:, None], V_t]])
    B = jnp.array([[1.0, 0.0], [-l, 0.0], [0.0, l]]) / sigma_c
    goal = jnp.array([0.0, 0.0, 1.0])
    return B.T @ (mean_y - goal), B.T @ cov_y @ B


def _gaussian_exp_moment(mean: jax.Array, cov: jax.Array, scale: float) -> jax.Array:
    """``E[exp(-scale/2 |z|^2)]`` for ``z ~ N(mean, cov)``."""
    L = cholesky(jnp.eye(mean.shape[0]) + scale * cov)  # eigenvalues >= 1
    return jnp.exp(-0.5 * logdet_from_cholesky(L) - 0.5 * scale * mean @ cho_solve(L, mean))


def cartpole_cost_moments(
    m: jax.Array, S: jax.Array, l: float = POLE_LENGTH, sigma_c: CostWidth = COST_WIDTH
):
    """Mean and variance of the cost at ``x ~ N(m, S)`` via trig moment matching: PILCO's closed
    form, exact for a Gaussian ``[x_c, sin th, cos th]`` and so approximate for a Gaussian ``x``
    (``docs/verification.md``). A tuple ``sigma_c = (sigma_1, .., sigma_n)`` gives the moments
    of the scale mixture ``1 - (1/n) sum_i e_i``, ``e_i = exp(-d^2 / (2 sigma_i^2))``: its mean
    from the ``E[e_i]``, its variance from every ``E[e_i e_j]``, itself the Gaussian integral
    with precision ``1/sigma_i^2 + 1/sigma_j^2``.

    Returns: ``E`` and ``Var`` (scalars).
    """
    widths = cost_widths(sigma_c)
    if widths is not None:
        mean_d, cov_d = _scaled_offset_moments(m, S, l, 1.0)  # the offset itself, in m
        precisions = [1.0 / w**2 for w in widths]
        n = len(widths)
        first = sum(_gaussian_exp_moment(mean_d, cov_d, p) for p in precisions) / n
        second = sum(_gaussian_exp_moment(mean_d, cov_d, p + q)
                     for p in precisions for q in precisions) / n**2
        return 1.0 - first, second - first**2
    mean_z, cov_z = _scaled_offset_moments(m, S, l, sigma_c)
    first = _gaussian_exp_moment(mean_z, cov_z, 1.0)
    second = _gaussian_exp_moment(mean_z, cov_z, 2.0)
    return 1.0 - first, second - first**2
