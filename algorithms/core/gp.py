"""SE-ARD Gaussian-process dynamics models with a linear prior mean: full GP and FITC.

A model is a :class:`GPModel` pytree holding everything the moment-matching formulas need:
the "training" inputs (data for the full GP, inducing inputs for FITC, pseudo-inputs for the
Direct method), posterior-mean weights ``beta`` and the "variance matrix" ``G``. All prediction
code works on this one form, so full, FITC and Direct models are interchangeable.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import jax
import jax.numpy as jnp

from algorithms.core.linalg import (
    check_finite,
    cho_solve,
    is_traced,
    logdet_from_cholesky,
    safe_cholesky,
    symmetrize,
    tri_solve,
)
from algorithms.core.trig import kernel_inputs

# Relative jitter on K_uu of a FITC model, 1e-8 * signal_var: part of gp_fitc's public
# definition (the reference test vectors were made with it).
FITC_JITTER = 1e-8


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class GPModel:
    """``E`` independent SE-ARD GPs on ``d`` inputs with linear prior means.

    Attributes:
        inputs: ``(N, d)`` training / inducing / pseudo inputs.
        beta: ``(E, N)`` posterior-mean weights.
        variance_matrix: ``(E, N, N)`` ``G_a``: ``(K+s_n^2 I)^{-1}`` (full),
            ``K_uu^{-1} - Sigma_F`` (FITC), ``(Kbar + sigma_bar^2 I)^{-1}`` (Direct), zero for a
            deterministic RBF network.
        lengthscales: ``(E, d)`` ARD length-scales (not squared).
        signal_var: ``(E,)`` signal variances ``s_a^2``.
        noise_var: ``(E,)`` the GP's own noise variances ``sigma_a^2`` on its targets (for a
            Direct model the pseudo-noise ``sigma_bar_a^2`` of its pseudo-targets). Kept for
            reference: the moment formulas are latent, and process noise is passed separately.
        phi: ``(E, d)`` linear-mean slopes.
        b: ``(E,)`` linear-mean offsets.
        angle_inputs: static state indices whose sine and cosine the kernel sees in place of
            the angle (empty: the kernel sees ``[x; u]``). A dynamics model (``E = D``
            outputs, inputs ``v = [x; u]``) with angles runs its kernel on
            ``f(v) = [x without the angles, sin, cos, u]``
            (:func:`algorithms.core.trig.kernel_inputs`), as the authors' ``gpa`` does:
            ``inputs``, ``lengthscales`` are then over ``f`` (``d_f = d + k`` columns for
            ``k`` angles), while the linear mean ``phi`` stays on ``v``. The dynamics are then
            periodic in the angle, so that data of one turn of the pole inform the next.
    """

    inputs: jax.Array
    beta: jax.Array
    variance_matrix: jax.Array
    lengthscales: jax.Array
    signal_var: jax.Array
    noise_var: jax.Array
    phi: jax.Array
    b: jax.Array
    angle_inputs: tuple[int, ...] = field(default=(), metadata={"static": True})

    @property
    def num_outputs(self) -> int:
        return self.beta.shape[0]

    @property
    def input_dim(self) -> int:
        """Columns of a point the model is evaluated at: ``v = [x; u]``."""
        return self.phi.shape[1]

    @property
    def kernel_dim(self) -> int:
        """Columns of the kernel's inputs (``input_dim`` plus one per angle input)."""
        return self.inputs.shape[1]


def se_kernel(X1: jax.Array, X2: jax.Array, lengthscales: jax.Array, signal_var) -> jax.Array:
    """SE kernel ``s^2 exp(-0.5 |(x - x') / ell|^2)``.

    Args: X1 ``(n, d)``, X2 ``(m, d)``, lengthscales ``(d,)``. Returns ``(n, m)``.
    """
    A = X1 / lengthscales
    B = X2 / lengthscales
    sq = (
        jnp.sum(A * A, axis=1)[:, None]
        + jnp.sum(B * B, axis=1)[None, :]
        - 2.0 * A @ B.T
    )
    return signal_var * jnp.exp(-0.5 * jnp.maximum(sq, 0.0))


def _validate(X, Y, lengthscales, signal_var, noise_var, phi, b):
    X = jnp.asarray(X, dtype=jnp.float64)
    Y = jnp.asarray(Y, dtype=jnp.float64)
    if X.ndim != 2 or Y.ndim != 2 or X.shape[0] != Y.shape[0]:
        raise ValueError(f"X must be (N, d) and Y (N, E) with the same N; got {X.shape}, {Y.shape}")
    d = X.shape[1]
    E = Y.shape[1]
    lengthscales = jnp.asarray(lengthscales, dtype=jnp.float64)
    signal_var = jnp.asarray(signal_var, dtype=jnp.float64)
    noise_var = jnp.asarray(noise_var, dtype=jnp.float64)
    phi = jnp.zeros((E, d)) if phi is None else jnp.asarray(phi, dtype=jnp.float64)
    b = jnp.zeros((E,)) if b is None else jnp.asarray(b, dtype=jnp.float64)
    expected = {
        "lengthscales": (lengthscales, (E, d)),
        "signal_var": (signal_var, (E,)),
        "noise_var": (noise_var, (E,)),
        "phi": (phi, (E, d)),
        "b": (b, (E,)),
    }
    for name, (value, shape) in expected.items():
        if value.shape != shape:
            raise ValueError(f"{name} must have shape {shape} for d={d}, E={E}; got {value.shape}")
    if not is_traced(X, Y, lengthscales, signal_var, noise_var, phi, b):
        for name, value in (("X", X), ("Y", Y), ("lengthscales", lengthscales),
                            ("signal_var", signal_var), ("noise_var", noise_var),
                            ("phi", phi), ("b", b)):
            if not bool(jnp.all(jnp.isfinite(value))):
                raise ValueError(f"{name} contains NaN or inf")
        if bool(jnp.any(lengthscales <= 0)) or bool(jnp.any(signal_var <= 0)):
            raise ValueError("lengthscales and signal_var must be positive")
        if bool(jnp.any(noise_var < 0)):
            raise ValueError("noise_var must be non-negative")
    return X, Y, lengthscales, signal_var, noise_var, phi, b


def residuals(X: jax.Array, Y: jax.Array, phi: jax.Array, b: jax.Array) -> jax.Array:
    """Targets minus the linear prior mean, ``(E, N)``: what ``beta`` is solved for."""
    return (Y - X @ phi.T - b).T


def gp_exact(X, Y, lengthscales, signal_var, noise_var, phi=None, b=None) -> GPModel:
    """Full GP posterior: ``beta_a = (K_a + sigma_a^2 I)^{-1} r_a``, ``G_a = (K_a + sigma_a^2
    I)^{-1}``.

    Args:
        X: ``(N, d)`` inputs. Y: ``(N, E)`` targets. lengthscales: ``(E, d)``.
        signal_var, noise_var: ``(E,)``. phi: ``(E, d)`` or None (zero mean). b: ``(E,)`` or None.
    """
    X, Y, lengthscales, signal_var, noise_var, phi, b = _validate(
        X, Y, lengthscales, signal_var, noise_var, phi, b
    )
    r = residuals(X, Y, phi, b)
    eye = jnp.eye(X.shape[0])

    def one_output(ell, sf2, sn2, r_a):
        K = se_kernel(X, X, ell, sf2) + sn2 * eye
        L = safe_cholesky(K)
        return cho_solve(L, r_a), symmetrize(cho_solve(L, eye))

    beta, G = jax.vmap(one_output)(lengthscales, signal_var, noise_var, r)
    check_finite("gp_exact", beta, G)
    return GPModel(X, beta, G, lengthscales, signal_var, noise_var, phi, b)


class FitcTerms(NamedTuple):
    """The stable FITC quantities of one output (the M-form of the FITC posterior)."""

    Lu: jax.Array  # (M, M) chol(K_uu + jitter)
    V: jax.Array  # (M, N) Lu^{-1} K_uf, so diag(Q_ff) = colsum(V^2)
    lam: jax.Array  # (N,) Lambda_F = diag(K_ff - Q_ff) + sn2
    V_tilde: jax.Array  # (M, N) V Lambda_F^{-1/2} (zero columns for masked points)
    LA: jax.Array  # (M, M) chol(I + V~ V~^T)
    scaled_r: jax.Array  # (N,) Lambda_F^{-1/2} r (zero for masked points)
    w: jax.Array  # (M,) LA^{-1} V~ Lambda_F^{-1/2} r


def fitc_terms(X, Xu, ell, sf2, sn2, r_a, mask=None,
               factor: Callable[[jax.Array], jax.Array] = safe_cholesky) -> FitcTerms:
    """FITC's factors for one output: ``X (N, d)``, ``Xu (M, d)``, residual targets ``r_a (N,)``.

    ``mask (N,)`` (1 for data, 0 for padding) removes points exactly: a masked point's
    column of ``V~`` and its scaled residual are zero, so it carries no information.
    ``factor`` is the Cholesky used (training passes a plain one, which gives NaN on failure).
    """
    M = Xu.shape[0]
    Kuu = se_kernel(Xu, Xu, ell, sf2) + FITC_JITTER * sf2 * jnp.eye(M)
    Lu = factor(Kuu)
    V = tri_solve(Lu, se_kernel(Xu, X, ell, sf2))
    lam = jnp.maximum(sf2 - jnp.sum(V * V, axis=0) + sn2, sn2 + 1e-12 * sf2)
    inv_sqrt_lam = 1.0 / jnp.sqrt(lam)
    if mask is not None:
        inv_sqrt_lam = inv_sqrt_lam * mask
    V_tilde = V * inv_sqrt_lam
    LA = factor(jnp.eye(M) + V_tilde @ V_tilde.T)
    scaled_r = r_a * inv_sqrt_lam
    w = tri_solve(LA, V_tilde @ scaled_r)
    return FitcTerms(Lu, V, lam, V_tilde, LA, scaled_r, w)


def fitc_nlml_of_terms(terms: FitcTerms, mask=None) -> jax.Array:
    """FITC negative log marginal likelihood of one output from its :class:`FitcTerms`."""
    log_lam = jnp.log(terms.lam)
    count = terms.lam.shape[0]
    if mask is not None:
        log_lam, count = log_lam * mask, jnp.sum(mask)
    return (
        0.5 * jnp.sum(log_lam)
        + 0.5 * logdet_from_cholesky(terms.LA)
        + 0.5 * (jnp.sum(terms.scaled_r**2) - jnp.sum(terms.w**2))
        + 0.5 * count * jnp.log(2.0 * jnp.pi)
    )


def exact_nlml_one(X, ell, sf2, sn2, r_a, mask=None,
                   factor: Callable[[jax.Array], jax.Array] = safe_cholesky) -> jax.Array:
    """Full-GP negative log marginal likelihood of one output (``mask`` as in
    :func:`fitc_terms`: masked points become independent of the rest and are left out)."""
    N = X.shape[0]
    K = se_kernel(X, X, ell, sf2)
    count = N
    if mask is not None:
        K, r_a, count = K * jnp.outer(mask, mask), r_a * mask, jnp.sum(mask)
    L = factor(K + sn2 * jnp.eye(N))
    alpha = tri_solve(L, r_a)
    log_det = logdet_from_cholesky(L)
    if mask is not None:
        log_det = log_det - (N - count) * jnp.log(sn2)
    return 0.5 * jnp.sum(alpha**2) + 0.5 * log_det + 0.5 * count * jnp.log(2.0 * jnp.pi)


def _fitc_factors(X, Xu, ell, sf2, sn2, r_a, mask=None):
    """Posterior weights ``beta_u (M,)``, variance matrix ``G (M, M)`` and nlml of one output."""
    M = Xu.shape[0]
    terms = fitc_terms(X, Xu, ell, sf2, sn2, r_a, mask)
    solved = cho_solve(terms.LA, terms.V_tilde @ terms.scaled_r)
    beta_u = jax.scipy.linalg.solve_triangular(terms.Lu.T, solved, lower=False)
    Lu_inv = tri_solve(terms.Lu, jnp.eye(M))
    G = Lu_inv.T @ (jnp.eye(M) - cho_solve(terms.LA, jnp.eye(M))) @ Lu_inv
    return beta_u, symmetrize(G), fitc_nlml_of_terms(terms, mask)


def gp_fitc(X, Y, Xu, lengthscales, signal_var, noise_var, phi=None, b=None,
            mask=None) -> GPModel:
    """FITC sparse GP posterior in its M-form (the model's inputs are ``Xu``).

    Args: as :func:`gp_exact` plus ``Xu (M, d)`` inducing inputs; jitter ``1e-8 s^2`` on K_uu;
    ``mask (N,)`` optional, 0 for padding points (left out exactly, see :func:`fitc_terms`).
    """
    X, Y, lengthscales, signal_var, noise_var, phi, b = _validate(
        X, Y, lengthscales, signal_var, noise_var, phi, b
    )
    Xu = jnp.asarray(Xu, dtype=jnp.float64)
    if Xu.ndim != 2 or Xu.shape[1] != X.shape[1]:
        raise ValueError(f"Xu must be (M, {X.shape[1]}); got {Xu.shape}")
    r = residuals(X, Y, phi, b)
    if mask is not None:
        mask = jnp.asarray(mask, dtype=jnp.float64)
        if mask.shape != (X.shape[0],):
            raise ValueError(f"mask must be ({X.shape[0]},); got {mask.shape}")
    beta, G, _ = jax.vmap(
        lambda ell, sf2, sn2, r_a: _fitc_factors(X, Xu, ell, sf2, sn2, r_a, mask)
    )(lengthscales, signal_var, noise_var, r)
    check_finite("gp_fitc", beta, G)
    return GPModel(Xu, beta, G, lengthscales, signal_var, noise_var, phi, b)


def _residuals_with_default_mean(X, Y, lengthscales, phi, b) -> jax.Array:
    """:func:`residuals` with ``phi = 0``, ``b = 0`` where not given (zero prior mean)."""
    E, d = lengthscales.shape
    phi = jnp.zeros((E, d)) if phi is None else phi
    b = jnp.zeros((E,)) if b is None else b
    return residuals(jnp.asarray(X), jnp.asarray(Y), phi, b)


def fitc_nlml(X, Y, Xu, lengthscales, signal_var, noise_var, phi=None, b=None) -> jax.Array:
    """FITC negative log marginal likelihood per output, ``(E,)`` (Snelson & Ghahramani 2006)."""
    X = jnp.asarray(X)
    r = _residuals_with_default_mean(X, Y, lengthscales, phi, b)
    return jax.vmap(lambda ell, sf2, sn2, r_a: _fitc_factors(X, Xu, ell, sf2, sn2, r_a)[2])(
        lengthscales, signal_var, noise_var, r
    )


def exact_nlml(X, Y, lengthscales, signal_var, noise_var, phi=None, b=None) -> jax.Array:
    """Full-GP negative log marginal likelihood per output, ``(E,)``."""
    X = jnp.asarray(X)
    r = _residuals_with_default_mean(X, Y, lengthscales, phi, b)
    return jax.vmap(lambda ell, sf2, sn2, r_a: exact_nlml_one(X, ell, sf2, sn2, r_a))(
        lengthscales, signal_var, noise_var, r
    )


def gp_predict(model: GPModel, Xs: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Posterior mean ``(n, E)`` and latent variance ``(n, E)`` at points ``Xs (n, d)``."""
    Xs = jnp.atleast_2d(jnp.asarray(Xs, dtype=jnp.float64))
    if Xs.shape[1] != model.input_dim:
        raise ValueError(f"Xs must have {model.input_dim} columns; got shape {Xs.shape}")

    features = kernel_inputs(Xs, model.num_outputs, model.angle_inputs)

    def one_output(ell, sf2, beta_a, G_a):
        k = se_kernel(features, model.inputs, ell, sf2)  # (n, N)
        return k @ beta_a, sf2 - jnp.sum((k @ G_a) * k, axis=1)

    mean_gp, var = jax.vmap(one_output)(
        model.lengthscales, model.signal_var, model.beta, model.variance_matrix
    )
    mean = mean_gp.T + Xs @ model.phi.T + model.b
    return mean, var.T


def gp_kernel_mean(model: GPModel, features: jax.Array) -> jax.Array:
    """The kernel part ``k(f, X) beta`` ``(n, E)`` of the posterior mean at kernel inputs
    ``features (n, kernel_dim)``: the posterior mean less the linear mean (e.g. the residual
    pseudo-targets of the model's own inputs)."""
    features = jnp.atleast_2d(jnp.asarray(features, dtype=jnp.float64))
    return jax.vmap(lambda ell, sf2, beta_a: se_kernel(features, model.inputs, ell, sf2) @ beta_a
                    )(model.lengthscales, model.signal_var, model.beta).T
