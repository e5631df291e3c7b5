"""The saturating cost of the pole tip's distance to the goal (paper section 5), as data.

A :class:`SaturatingCost` holds the cost's parameters (pole length ``l``, width ``sigma_c``)
and gives its point value and its Gaussian moments; the rollouts take one, so the core holds no
task's numbers. Convention: ``theta = 0`` upright, tip at ``(x_c - l sin theta, l cos theta)``,
goal ``(0, l)``, ``c = 1 - exp(-d^2 / (2 sigma_c^2))`` (pilco-matlab's ``lossSat``).

``cartpole_cost`` and ``cartpole_cost_moments`` are the stable functional forms, with the
paper's ``l = 0.2``, ``sigma_c = 0.25`` as defaults.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from algorithms.core.linalg import cho_solve, cholesky, logdet_from_cholesky
from algorithms.core.policy import trig_moments

CostWidth = float | tuple[float, ...]  # one sigma_c, or several for a scale mixture


def _mixture_widths(width: CostWidth) -> tuple[float, ...] | None:
    """The widths of a scale mixture (a tuple or list of them), or None for one width."""
    return tuple(width) if isinstance(width, tuple | list) else None


@dataclass(frozen=True)
class SaturatingCost:
    """The saturating cost ``c(x) = 1 - exp(-d^2 / (2 sigma_c^2))`` of states ``x`` in the
    paper's order ``[x_c, theta, ...]``, with ``d^2 = (x_c - l sin theta)^2 + (l - l cos
    theta)^2`` the squared distance of the pole's tip from the upright goal ``(0, l)``.

    A pytree whose leaves are ``pole_length`` and the width(s): the rollouts trace them, so one
    compilation serves every cost of the same shape (one width, or ``n`` widths). It is also
    hashable, for use as a static argument.

    Attributes:
        pole_length: ``l`` (m).
        width: ``sigma_c`` (m); a tuple ``(sigma_1, .., sigma_n)`` makes the cost the scale
            mixture ``1 - (1/n) sum_i exp(-d^2 / (2 sigma_i^2))`` (pilco-matlab's
            ``loss_cp``): the wide widths give a gradient far from the goal, the narrow ones
            reward precision near it. A one-element tuple is a mixture of one (the same cost,
            computed by the mixture's formula).
    """

    pole_length: float
    width: CostWidth

    def __post_init__(self) -> None:
        if isinstance(self.width, list):
            object.__setattr__(self, "width", tuple(self.width))

    def value(self, x: jax.Array) -> jax.Array:
        """Point cost of states ``x (..., D)``, in ``[0, 1]``, shape ``(...)``."""
        x = jnp.asarray(x, dtype=jnp.float64)
        l = self.pole_length
        dx = x[..., 0] - l * jnp.sin(x[..., 1])
        dy = l - l * jnp.cos(x[..., 1])
        widths = _mixture_widths(self.width)
        if widths is None:
            return 1.0 - jnp.exp(-0.5 * (dx * dx + dy * dy) / self.width**2)
        d2 = dx * dx + dy * dy
        return 1.0 - sum(jnp.exp(-0.5 * d2 / w**2) for w in widths) / len(widths)

    def moments(self, m: jax.Array, S: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Mean and variance of the cost at ``x ~ N(m, S)``, ``m (D,)``, ``S (D, D)``.

        PILCO's closed form by trig moment matching: exact for a Gaussian ``y = [x_c, sin th,
        cos th]`` and so approximate for a Gaussian ``x`` (``docs/verification.md``). With
        ``e = exp(-|z|^2 / 2)``, ``z = B^T (y - y*)`` Gaussian, ``E[c] = 1 - E[e]`` and
        ``Var[c] = E[e^2] - E[e]^2``, each a Gaussian integral
        ``E[exp(-s/2 |z|^2)] = det(I + s Sigma_z)^{-1/2} exp(-s/2 mu_z^T (I + s Sigma_z)^{-1}
        mu_z)`` (``s = 1, 2``). For a scale mixture of ``e_i = exp(-d^2 / (2 sigma_i^2))``
        the mean comes from the ``E[e_i]`` and the variance from every ``E[e_i e_j]``, the
        same integral with precision ``1/sigma_i^2 + 1/sigma_j^2``.

        Returns: ``E`` and ``Var`` (scalars).
        """
        widths = _mixture_widths(self.width)
        l = self.pole_length
        if widths is not None:
            mean_d, cov_d = _scaled_offset_moments(m, S, l, 1.0)  # the offset itself, in m
            precisions = [1.0 / w**2 for w in widths]
            n = len(widths)
            first = sum(_gaussian_exp_moment(mean_d, cov_d, p) for p in precisions) / n
            second = sum(_gaussian_exp_moment(mean_d, cov_d, p + q)
                         for p in precisions for q in precisions) / n**2
            return 1.0 - first, second - first**2
        mean_z, cov_z = _scaled_offset_moments(m, S, l, self.width)
        first = _gaussian_exp_moment(mean_z, cov_z, 1.0)
        second = _gaussian_exp_moment(mean_z, cov_z, 2.0)
        return 1.0 - first, second - first**2


jax.tree_util.register_dataclass(SaturatingCost, data_fields=["pole_length", "width"],
                                 meta_fields=[])


def cartpole_cost(x: jax.Array, l: float = 0.2, sigma_c: CostWidth = 0.25) -> jax.Array:
    """Point cost of states ``x (..., 4)`` (paper order), in ``[0, 1]``, shape ``(...)``; a tuple
    ``sigma_c`` gives the scale mixture of those widths (:meth:`SaturatingCost.value`)."""
    return SaturatingCost(l, sigma_c).value(x)


def cartpole_cost_moments(m: jax.Array, S: jax.Array, l: float = 0.2,
                          sigma_c: CostWidth = 0.25) -> tuple[jax.Array, jax.Array]:
    """Mean and variance of the cost at ``x ~ N(m, S)``, ``m (4,)``, ``S (4, 4)``
    (:meth:`SaturatingCost.moments`).

    Returns: ``E`` and ``Var`` (scalars).
    """
    return SaturatingCost(l, sigma_c).moments(m, S)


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
