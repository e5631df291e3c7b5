"""Small numerically careful linear-algebra helpers shared by the core (SPEC §9)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

# Relative jitters tried, in order, when a Cholesky factorisation fails (SPEC §9.2: escalate x10).
_JITTER_LADDER = (1e-10, 1e-8, 1e-6, 1e-4)


def symmetrize(matrix: jax.Array) -> jax.Array:
    """``(A + A^T) / 2`` over the last two axes."""
    return 0.5 * (matrix + jnp.swapaxes(matrix, -1, -2))


def zero_action_block(V: jax.Array, num_actions: int) -> jax.Array:
    """``blkdiag(V, 0_F)``: a state covariance ``(D, D)`` joined with a known action (SPEC §5)."""
    D = V.shape[0]
    return jnp.zeros((D + num_actions, D + num_actions)).at[:D, :D].set(V)


def safe_cholesky(matrix: jax.Array) -> jax.Array:
    """Lower Cholesky factor of an SPD ``(n, n)`` matrix, with traced jitter escalation.

    Tries no jitter first (exact results when the matrix is fine), then relative jitters
    ``1e-10 .. 1e-4`` times the mean diagonal. Each retry is a ``lax.cond`` so the function stays
    jit-able and differentiable. If every attempt fails the result holds NaNs, which eager callers
    turn into a clear error (see :func:`check_finite`).
    """
    scale = jnp.mean(jnp.diagonal(matrix, axis1=-2, axis2=-1))
    eye = jnp.eye(matrix.shape[-1], dtype=matrix.dtype)
    factor = jnp.linalg.cholesky(matrix)
    for jitter in _JITTER_LADDER:
        factor = lax.cond(
            jnp.all(jnp.isfinite(factor)),
            lambda f, jitter=jitter: f,
            lambda f, jitter=jitter: jnp.linalg.cholesky(matrix + jitter * scale * eye),
            factor,
        )
    return factor


def cho_solve(factor: jax.Array, rhs: jax.Array) -> jax.Array:
    """Solve ``(L L^T) X = rhs`` for a lower Cholesky factor ``L``."""
    return jax.scipy.linalg.cho_solve((factor, True), rhs)


def cho_solve_batched(factor: jax.Array, rhs: jax.Array) -> jax.Array:
    """:func:`cho_solve` over leading batch axes of ``factor (..., n, n)``, ``rhs (..., n, m)``."""
    half = jax.scipy.linalg.solve_triangular(factor, rhs, lower=True)
    return jax.scipy.linalg.solve_triangular(factor, half, lower=True, trans=1)


def tri_solve(factor: jax.Array, rhs: jax.Array, transpose: bool = False) -> jax.Array:
    """Solve ``L X = rhs`` (or ``L^T X = rhs``) for lower-triangular ``L``."""
    return jax.scipy.linalg.solve_triangular(factor, rhs, lower=True, trans=int(transpose))


def logdet_from_cholesky(factor: jax.Array) -> jax.Array:
    """``log|A|`` from the Cholesky factor of ``A``."""
    return 2.0 * jnp.sum(jnp.log(jnp.diagonal(factor, axis1=-2, axis2=-1)), axis=-1)


def spd_solve(matrix: jax.Array, rhs: jax.Array) -> jax.Array:
    """Solve ``A X = rhs`` for SPD ``A`` through a (jittered if needed) Cholesky factor."""
    return cho_solve(safe_cholesky(matrix), rhs)


def is_traced(*values: object) -> bool:
    """True when any value is a JAX tracer (inside jit/grad/vmap): no eager checks possible."""
    return any(isinstance(value, jax.core.Tracer) for value in values)


def check_finite(name: str, *values: jax.Array) -> None:
    """Raise a clear ``ValueError`` when an eagerly computed result is not finite."""
    if is_traced(*values):
        return
    for value in values:
        if not bool(jnp.all(jnp.isfinite(value))):
            raise ValueError(
                f"{name}: non-finite result (a covariance is not positive definite even with "
                "jitter up to 1e-4 of its diagonal); check the data and hyperparameters for "
                "NaNs, duplicated inputs with zero noise, or extreme length-scales"
            )
