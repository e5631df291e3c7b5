"""Small numerically careful linear-algebra helpers shared by the core: Cholesky factors with
jitter escalation, unrolled small solves, fused small products; never explicit inverses."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jax import lax

# Relative jitters tried, in order, when a Cholesky factorisation fails (escalating by 100x).
_JITTER_LADDER = (1e-10, 1e-8, 1e-6, 1e-4)

# Triangular systems up to this size are solved by unrolled substitution (see tri_solve).
SMALL_MATRIX_SIZE = 8


def symmetrize(matrix: jax.Array) -> jax.Array:
    """``(A + A^T) / 2`` over the last two axes."""
    return 0.5 * (matrix + jnp.swapaxes(matrix, -1, -2))


def small_matmul(a: jax.Array, b: jax.Array) -> jax.Array:
    """``a @ b`` for tiny operands, as a broadcast product and a sum that XLA fuses.

    Args: a ``(..., n, k)`` or ``(k,)``, b ``(..., k, m)`` or ``(k,)``; leading axes broadcast.
    Returns: as ``jnp.matmul(a, b)``.

    XLA's CPU backend runs each ``dot`` as a separate library call, a fixed cost however small
    the matrices, and the gradient adds two more; the product-and-sum form fuses with the
    elementwise work around it (several times faster, ``docs/performance.md``). Use it where
    every dimension is a state, action or policy-input size; products over the ``N`` inputs of
    a GP or the centres of a policy stay ``dot``s.
    """
    if b.ndim == 1:
        return jnp.sum(a * b, axis=-1)
    if a.ndim == 1:
        return jnp.sum(a[:, None] * b, axis=-2)
    return jnp.sum(a[..., :, :, None] * b[..., None, :, :], axis=-2)


def zero_action_block(V: jax.Array, num_actions: int) -> jax.Array:
    """``blkdiag(V, 0_F)``: a state covariance ``(D, D)`` joined with a known action (the
    execution filter's GP input, appendix D; the belief covariance in prediction)."""
    D = V.shape[0]
    return jnp.zeros((D + num_actions, D + num_actions)).at[:D, :D].set(V)


@jax.custom_vjp
def safe_cholesky(matrix: jax.Array) -> jax.Array:
    """Lower Cholesky factor of an SPD ``(n, n)`` matrix, with traced jitter escalation.

    Tries no jitter first (exact results when the matrix is fine), then relative jitters
    ``1e-10 .. 1e-4`` times the mean diagonal. Each retry is a ``lax.cond`` so the function stays
    jit-able. If every attempt fails the result holds NaNs, which eager callers turn into a clear
    error (see :func:`check_finite`).

    The gradient is the Cholesky gradient at the factor returned, the jitter taken as a
    constant. Differentiating through the ladder instead pushes a zero cotangent through the
    failed attempts' NaN factors, and the gradient comes out NaN whenever jitter was needed.
    """
    return _jittered_cholesky(matrix)


def _jittered_cholesky(matrix: jax.Array) -> jax.Array:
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


def _safe_cholesky_fwd(matrix):
    factor = _jittered_cholesky(matrix)
    return factor, factor


def _cholesky_bwd(factor, factor_bar):
    """The VJP rule of :func:`safe_cholesky` and :func:`_small_cholesky` (residual: the factor)."""
    return (cholesky_gradient(factor, factor_bar),)


safe_cholesky.defvjp(_safe_cholesky_fwd, _cholesky_bwd)


def cho_solve(factor: jax.Array, rhs: jax.Array) -> jax.Array:
    """Solve ``(L L^T) X = rhs`` for a lower Cholesky factor ``L``; ``rhs (n,)`` or ``(n, m)``.

    The two triangular solves of :func:`tri_solve` (as in ``jax.scipy.linalg.cho_solve``), so
    small systems take the unrolled path and larger ones LAPACK.
    """
    return cho_solve_batched(factor, rhs)


def cho_solve_batched(factor: jax.Array, rhs: jax.Array) -> jax.Array:
    """:func:`cho_solve` over leading batch axes of ``factor (..., n, n)``, ``rhs (..., n, m)``."""
    return tri_solve(factor, tri_solve(factor, rhs), transpose=True)


def tri_solve(factor: jax.Array, rhs: jax.Array, transpose: bool = False) -> jax.Array:
    """Solve ``L X = rhs`` (or ``L^T X = rhs``) for lower-triangular ``L (..., n, n)``.

    ``rhs`` is ``(..., n, m)`` (leading axes broadcast against ``L``'s) or a vector ``(n,)``.
    Up to :data:`SMALL_MATRIX_SIZE` the system is solved by unrolled substitution
    (:func:`_small_tri_solve`), larger ones by LAPACK.
    """
    n = factor.shape[-1]
    if n > SMALL_MATRIX_SIZE:
        return jax.scipy.linalg.solve_triangular(factor, rhs, lower=True, trans=int(transpose))
    if rhs.ndim == 1:
        return tri_solve(factor, rhs[:, None], transpose)[..., 0]
    batch = jnp.broadcast_shapes(factor.shape[:-2], rhs.shape[:-2])
    factor = jnp.broadcast_to(factor, (*batch, n, n))
    rhs = jnp.broadcast_to(rhs, (*batch, *rhs.shape[-2:]))
    return _small_tri_solve(factor, rhs, transpose)


def _substitute(factor: jax.Array, rhs: jax.Array, transpose: bool) -> jax.Array:
    """Forward (``L X = B``) or back (``L^T X = B``) substitution, unrolled over the ``n`` rows.

    Only multiplications and additions once the diagonal's reciprocals are taken, so XLA fuses
    the whole solve into a few loops; LAPACK's triangular solve is a separate library call per
    solve (and two more in the gradient) with a fixed cost of microseconds.
    """
    n = factor.shape[-1]
    inverse_diagonal = 1.0 / jnp.diagonal(factor, axis1=-2, axis2=-1)
    rows = [None] * n
    for i in reversed(range(n)) if transpose else range(n):
        acc = rhs[..., i, :]
        for k in range(i + 1, n) if transpose else range(i):
            coefficient = factor[..., k, i] if transpose else factor[..., i, k]
            acc = acc - coefficient[..., None] * rows[k]
        rows[i] = acc * inverse_diagonal[..., i, None]
    return jnp.stack(rows, axis=-2)


def _outer_sum(a: jax.Array, b: jax.Array) -> jax.Array:
    """``a b^T`` over the last two axes, ``(..., n, m) x (..., k, m) -> (..., n, k)``."""
    if a.shape[-1] <= SMALL_MATRIX_SIZE:
        return small_matmul(a, jnp.swapaxes(b, -1, -2))
    return jnp.einsum("...nm,...km->...nk", a, b)


@partial(jax.custom_vjp, nondiff_argnums=(2,))
def _small_tri_solve(factor: jax.Array, rhs: jax.Array, transpose: bool) -> jax.Array:
    """:func:`_substitute` with the adjoint solve as its gradient (same batch shapes).

    For ``X = L^{-1} B``: ``B_bar = L^{-T} X_bar`` and ``L_bar = -tril(B_bar X^T)``; for
    ``X = L^{-T} B``: ``B_bar = L^{-1} X_bar`` and ``L_bar = -tril(X B_bar^T)``.
    """
    return _substitute(factor, rhs, transpose)


def _small_tri_solve_fwd(factor, rhs, transpose):
    solution = _substitute(factor, rhs, transpose)
    return solution, (factor, solution)


def _small_tri_solve_bwd(transpose, residuals, solution_bar):
    factor, solution = residuals
    rhs_bar = _substitute(factor, solution_bar, not transpose)
    factor_bar = _outer_sum(solution, rhs_bar) if transpose else _outer_sum(rhs_bar, solution)
    return -jnp.tril(factor_bar), rhs_bar


_small_tri_solve.defvjp(_small_tri_solve_fwd, _small_tri_solve_bwd)


def cholesky(matrix: jax.Array) -> jax.Array:
    """Lower Cholesky factor of SPD ``(..., n, n)`` (NaNs when not positive definite).

    Reads the symmetric part ``(A + A^T) / 2``, as ``jnp.linalg.cholesky`` does. Up to
    :data:`SMALL_MATRIX_SIZE` its gradient is computed with the unrolled solves of
    :func:`tri_solve` (:func:`_small_cholesky`), larger ones use JAX's rule.
    """
    if matrix.shape[-1] > SMALL_MATRIX_SIZE:
        return jnp.linalg.cholesky(matrix)
    return _small_cholesky(matrix)


@jax.custom_vjp
def _small_cholesky(matrix: jax.Array) -> jax.Array:
    """LAPACK's factor, with :func:`cholesky_gradient` (fused small solves) as its gradient."""
    return jnp.linalg.cholesky(matrix)


def _small_cholesky_fwd(matrix):
    factor = jnp.linalg.cholesky(matrix)
    return factor, factor


def cholesky_gradient(factor: jax.Array, factor_bar: jax.Array) -> jax.Array:
    """``A_bar`` of ``L = chol(A)``: ``sym(L^{-T} Phi(L^T L_bar) L^{-1})`` (Murray 2016).

    ``Phi`` keeps the lower triangle and halves the diagonal; this is the transpose of the
    Cholesky JVP ``dL = L Phi(L^{-1} dA L^{-T})``. Args: factor, factor_bar ``(..., n, n)``.
    """
    n = factor.shape[-1]
    matmul = small_matmul if n <= SMALL_MATRIX_SIZE else jnp.matmul
    product = matmul(jnp.swapaxes(factor, -1, -2), jnp.tril(factor_bar))
    phi = jnp.tril(product) * (1.0 - 0.5 * jnp.eye(n, dtype=factor.dtype))
    left = tri_solve(factor, phi, transpose=True)  # L^{-T} Phi
    matrix_bar = jnp.swapaxes(tri_solve(factor, jnp.swapaxes(left, -1, -2), transpose=True),
                              -1, -2)  # L^{-T} Phi L^{-1}
    return symmetrize(matrix_bar)


_small_cholesky.defvjp(_small_cholesky_fwd, _cholesky_bwd)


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
