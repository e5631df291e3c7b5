"""The core's small-matrix linear algebra against LAPACK/JAX, and its gradients.

``tri_solve``, ``cho_solve`` and ``cholesky`` solve matrices up to ``SMALL_MATRIX_SIZE`` by
unrolled substitution with hand-written gradients, larger ones by LAPACK; both paths are
checked here against ``jax.scipy.linalg.solve_triangular`` and ``jnp.linalg.cholesky``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from algorithms.core import linalg
from algorithms.core.linalg import (
    SMALL_MATRIX_SIZE,
    cho_solve,
    cho_solve_batched,
    cholesky,
    safe_cholesky,
    small_matmul,
    tri_solve,
)

SIZES = [1, 2, 4, 5, SMALL_MATRIX_SIZE, SMALL_MATRIX_SIZE + 3]


def random_spd(rng, batch, n, conditioning=1.0):
    W = rng.standard_normal((*batch, n, n))
    return W @ np.swapaxes(W, -1, -2) + conditioning * np.eye(n)


def reference_solve(L, B, transpose):
    return jax.scipy.linalg.solve_triangular(L, B, lower=True, trans=int(transpose))


def relative_error(a, b):
    return float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(b)))


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("transpose", [False, True])
def test_tri_solve_matches_lapack(n, transpose):
    rng = np.random.default_rng(n)
    L = np.linalg.cholesky(random_spd(rng, (3,), n))
    B = rng.standard_normal((3, n, 7))
    assert relative_error(tri_solve(L, B, transpose), reference_solve(L, B, transpose)) < 1e-12


def test_tri_solve_broadcasts_and_takes_vectors():
    rng = np.random.default_rng(0)
    L = np.linalg.cholesky(random_spd(rng, (), 5))
    B = rng.standard_normal((4, 5, 3))  # one factor, a batch of right-hand sides
    expected = np.stack([np.linalg.solve(L, b) for b in B])
    assert relative_error(tri_solve(L, B), expected) < 1e-12
    v = rng.standard_normal(5)
    assert tri_solve(L, v).shape == (5,)
    assert relative_error(tri_solve(L, v, transpose=True), np.linalg.solve(L.T, v)) < 1e-12
    A = L @ L.T
    assert relative_error(cho_solve(L, v), np.linalg.solve(A, v)) < 1e-12
    Ls = np.linalg.cholesky(random_spd(rng, (6,), 5))
    Bs = rng.standard_normal((6, 5, 2))
    expected = np.linalg.solve(Ls @ np.swapaxes(Ls, -1, -2), Bs)
    assert relative_error(cho_solve_batched(Ls, Bs), expected) < 1e-11


@pytest.mark.parametrize("n", [1, 3, 5, SMALL_MATRIX_SIZE + 3])
@pytest.mark.parametrize("transpose", [False, True])
def test_tri_solve_gradients(n, transpose):
    rng = np.random.default_rng(10 + n)
    L = np.linalg.cholesky(random_spd(rng, (2,), n, conditioning=n))
    B = rng.standard_normal((2, n, 3))
    weights = rng.standard_normal((2, n, 3))

    def loss(solve):
        # Only the lower triangle of L is an input; the upper one is structurally zero.
        return lambda L, B: jnp.sum(weights * jnp.sin(solve(jnp.tril(L), B, transpose)))

    check_grads(loss(tri_solve), (L, B), order=1, modes=["rev"], atol=1e-6, rtol=1e-6,
                eps=1e-6)
    ours = jax.grad(loss(tri_solve), argnums=(0, 1))(L, B)
    lapack = jax.grad(loss(reference_solve), argnums=(0, 1))(L, B)
    for a, b in zip(ours, lapack, strict=True):
        assert relative_error(a, b) < 1e-11


@pytest.mark.parametrize("n", SIZES)
def test_cholesky_and_its_gradient_match_jax(n):
    rng = np.random.default_rng(20 + n)
    A = random_spd(rng, (3,), n)
    assert relative_error(cholesky(A), jnp.linalg.cholesky(A)) < 1e-13
    weights = np.tril(rng.standard_normal((3, n, n)))

    def loss(factorise):
        return lambda A: jnp.sum(weights * jnp.cos(factorise(A)))

    ours = jax.grad(loss(cholesky))(A)
    reference = jax.grad(loss(jnp.linalg.cholesky))(A)
    assert relative_error(ours, reference) < 1e-11
    assert float(jnp.max(jnp.abs(ours - jnp.swapaxes(ours, -1, -2)))) == 0.0  # symmetric


@pytest.mark.parametrize("n", [3, SMALL_MATRIX_SIZE + 3])
def test_safe_cholesky_gradient_matches_jax_when_no_jitter_is_needed(n):
    rng = np.random.default_rng(30 + n)
    A = random_spd(rng, (), n)
    weights = np.tril(rng.standard_normal((n, n)))
    ours = jax.grad(lambda A: jnp.sum(weights * jnp.cos(safe_cholesky(A))))(A)
    reference = jax.grad(lambda A: jnp.sum(weights * jnp.cos(jnp.linalg.cholesky(A))))(A)
    assert relative_error(ours, reference) < 1e-11


def test_cholesky_gradient_against_finite_differences():
    rng = np.random.default_rng(3)
    A = random_spd(rng, (), 5)
    weights = np.tril(rng.standard_normal((5, 5)))

    def loss(B):  # symmetric perturbations only: the factor is of (B + B^T) / 2
        return jnp.sum(weights * jnp.sin(cholesky(0.5 * (B + B.T))))

    check_grads(loss, (A,), order=1, modes=["rev"], atol=1e-6, rtol=1e-6, eps=1e-6)


def test_cholesky_of_an_indefinite_matrix_is_nan_and_safe_cholesky_recovers():
    indefinite = np.diag([1.0, -1.0, 2.0])
    assert bool(jnp.all(jnp.isnan(jnp.diagonal(cholesky(indefinite))[1:])))
    rng = np.random.default_rng(4)
    W = rng.standard_normal((5, 2))
    singular = W @ W.T  # rank 2: no plain factor, the jitter ladder finds one
    factor = safe_cholesky(jnp.asarray(singular))
    assert bool(jnp.all(jnp.isfinite(factor)))
    assert relative_error(factor @ factor.T, singular) < 1e-3
    grad = jax.grad(lambda S: jnp.sum(safe_cholesky(S)))(jnp.asarray(singular))
    assert bool(jnp.all(jnp.isfinite(grad)))
    assert bool(jnp.all(jnp.isnan(jnp.diagonal(safe_cholesky(-jnp.eye(3))))))


@pytest.mark.parametrize("shapes", [((5, 3), (3, 4)), ((2, 5, 3), (3, 4)), ((5, 3), (2, 3, 4)),
                                    ((5, 3), (3,)), ((3,), (3, 4)), ((2, 4, 4), (2, 4, 4))])
def test_small_matmul_is_matmul(shapes):
    rng = np.random.default_rng(5)
    a, b = (rng.standard_normal(shape) for shape in shapes)
    assert relative_error(small_matmul(a, b), a @ b) < 1e-14


def test_large_systems_take_the_lapack_path(monkeypatch):
    called = []
    monkeypatch.setattr(linalg, "_small_tri_solve",
                        lambda *args: called.append(args) or linalg._substitute(*args))
    rng = np.random.default_rng(6)
    big = np.linalg.cholesky(random_spd(rng, (), SMALL_MATRIX_SIZE + 1))
    tri_solve(big, rng.standard_normal((SMALL_MATRIX_SIZE + 1, 2)))
    assert not called
    small = np.linalg.cholesky(random_spd(rng, (), SMALL_MATRIX_SIZE))
    tri_solve(small, rng.standard_normal((SMALL_MATRIX_SIZE, 2)))
    assert len(called) == 1
