"""Exact moment matching of SE-kernel models at Gaussian inputs (SPEC §1.2–1.4, §6.4, §9).

Every function returns PILCO's ``(mean, cov, C)`` triple (plus ``Vbar`` for the hierarchical
case) with ``C = Sigma_in^{-1} Cov[in, out]`` obtained in closed form, never by inverting the
input covariance, so singular input covariances (zero action blocks, ``Sigma = 0``) are fine.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from algorithms.core.gp import GPModel
from algorithms.core.linalg import (
    cho_solve,
    logdet_from_cholesky,
    safe_cholesky,
    symmetrize,
    tri_solve,
)


def _pair_indices(num_outputs: int) -> tuple[np.ndarray, np.ndarray]:
    """Output pairs ``a <= b`` (static), the only ones whose Q matrices are computed."""
    return np.triu_indices(num_outputs)


def _log_q(nu: jax.Array, width: jax.Array, S: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``log q_i(A; mu, S)`` of SPEC §1.2 and ``(A + S)^{-1} nu_i`` (SPEC §9.3).

    Args: nu ``(N, d)`` centred inputs, width ``A (d, d)`` SPD, S ``(d, d)`` PSD.
    Returns: ``log q (N,)`` and ``(A+S)^{-1} nu^T`` as ``(d, N)``.
    """
    L = safe_cholesky(width + S)
    whitened = tri_solve(L, nu.T)  # (d, N)
    log_ratio = 0.5 * (logdet_from_cholesky(safe_cholesky(width)) - logdet_from_cholesky(L))
    log_q = log_ratio - 0.5 * jnp.sum(whitened * whitened, axis=0)
    return log_q, cho_solve(L, nu.T)


def _log_Q_pairs(
    nu: jax.Array, precision_a: jax.Array, precision_b: jax.Array, S: jax.Array
) -> jax.Array:
    """``log Q_ij(A_a, A_b; mu, S)`` for a batch of output pairs, symmetric form of SPEC §9.4.

    Args:
        nu: ``(N, d)`` centred inputs.
        precision_a, precision_b: ``(K, d, d)`` inverse widths ``A_a^{-1}``, ``A_b^{-1}``.
        S: ``(d, d)`` input covariance (may be singular).
    Returns: ``(K, N, N)``.
    """
    d = S.shape[0]
    eye = jnp.eye(d)
    L = jax.vmap(safe_cholesky)(precision_a + precision_b)  # Psi = L L^T
    H = eye + jnp.einsum("kji,jl,klm->kim", L, S, L)  # I + L^T S L
    LH = jax.vmap(safe_cholesky)(H)
    L_inv = jax.vmap(lambda factor: tri_solve(factor, eye))(L)
    H_inv = jax.vmap(lambda factor: cho_solve(factor, eye))(LH)
    T = jnp.einsum("kji,kjl,klm->kim", L_inv, eye - H_inv, L_inv)  # R^{-1} S
    row_quad = precision_a - precision_a @ T @ precision_a
    col_quad = precision_b - precision_b @ T @ precision_b
    nu_a = jnp.einsum("nd,kde->kne", nu, precision_a)  # rows P_a nu_i
    nu_b = jnp.einsum("nd,kde->kne", nu, precision_b)
    row = -0.5 * jnp.einsum("nd,kde,ne->kn", nu, row_quad, nu)
    col = -0.5 * jnp.einsum("nd,kde,ne->kn", nu, col_quad, nu)
    cross = jnp.einsum("knd,kde,kme->knm", nu_a, T, nu_b)
    log_det_H = logdet_from_cholesky(LH)
    return row[:, :, None] + col[:, None, :] + cross - 0.5 * log_det_H[:, None, None]


def _pair_quadratics(
    nu: jax.Array,
    weights: jax.Array,
    precisions: jax.Array,
    S: jax.Array,
    log_prefactor: jax.Array,
    variance_matrix: jax.Array | None,
) -> tuple[jax.Array, jax.Array | None]:
    """``w_a^T Q^{ab} w_b`` for all pairs as an ``(E, E)`` matrix and ``tr(G_a Q^{aa})`` ``(E,)``.

    ``log_prefactor (E,)`` multiplies ``Q^{ab}`` by ``exp(log_prefactor_a + log_prefactor_b)``
    (the ``c_a c_b`` of SPEC §6.4; zeros in the standard case).
    """
    E = weights.shape[0]
    ia, ib = _pair_indices(E)
    log_Q = _log_Q_pairs(nu, precisions[ia], precisions[ib], S)
    Q = jnp.exp(log_Q + (log_prefactor[ia] + log_prefactor[ib])[:, None, None])
    quad = jnp.einsum("kn,knm,km->k", weights[ia], Q, weights[ib])
    matrix = jnp.zeros((E, E)).at[ia, ib].set(quad).at[ib, ia].set(quad)
    if variance_matrix is None:
        return matrix, None
    diagonal_pairs = np.flatnonzero(ia == ib)
    traces = jnp.sum(variance_matrix * Q[diagonal_pairs], axis=(1, 2))
    return matrix, traces


def _diag_widths(lengthscales: jax.Array) -> jax.Array:
    """``Lambda_a = diag(ell_a^2)`` as ``(E, d, d)``."""
    return jax.vmap(jnp.diag)(lengthscales**2)


def se_network_moments(
    inputs: jax.Array,
    weights: jax.Array,
    lengthscales: jax.Array,
    mu: jax.Array,
    S: jax.Array,
    variance_matrix: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array | None]:
    """Moments of ``g_a(x) = sum_i w_ai exp(-0.5 |(x_i - x)/ell_a|^2)`` at ``x ~ N(mu, S)``.

    This is the GP part of SPEC §1.3 with unit amplitude (callers scale ``w`` by ``s_a^2``) and
    the RBF network of §3.1.

    Args: inputs ``(N, d)``, weights ``(E, N)``, lengthscales ``(E, d)``, mu ``(d,)``,
        S ``(d, d)``; variance_matrix ``(E, N, N)`` (already scaled by ``s_a^4``) or None.
    Returns: mean ``(E,)``, covariance of the mean ``(E, E)``, ``Chat (d, E)`` with
        ``Cov[x, g] = S Chat``, and ``tr(G_a Q^{aa})`` ``(E,)`` (None without variance matrix).
    """
    nu = inputs - mu
    widths = _diag_widths(lengthscales)
    log_q, solved = jax.vmap(lambda width: _log_q(nu, width, S))(widths)  # (E,N), (E,d,N)
    weighted_q = weights * jnp.exp(log_q)  # (E, N)
    mean = jnp.sum(weighted_q, axis=1)
    C_hat = jnp.einsum("edn,en->de", solved, weighted_q)
    precisions = jax.vmap(jnp.diag)(lengthscales**-2)
    quad, traces = _pair_quadratics(
        nu, weights, precisions, S, jnp.zeros(weights.shape[0]), variance_matrix
    )
    cov = symmetrize(quad - jnp.outer(mean, mean))
    return mean, cov, C_hat, traces


def _linear_mean_terms(C_hat: jax.Array, Phi: jax.Array, S: jax.Array) -> jax.Array:
    """``C_hat^T S Phi + Phi^T S C_hat + Phi^T S Phi`` (SPEC §1.4 item 4), ``(E, E)``."""
    cross = C_hat.T @ S @ Phi
    return cross + cross.T + Phi.T @ S @ Phi


def gp_moments(model: GPModel, mu: jax.Array, S: jax.Array):
    """Exact moments of the latent GP output at ``x ~ N(mu, S)`` (SPEC §1.3–1.4).

    Args: model (``E`` outputs on ``d`` inputs), mu ``(d,)``, S ``(d, d)`` PSD (may be singular).
    Returns: ``M (E,)``, ``S (E, E)`` (latent, no GP noise), ``C (d, E)``.
    """
    sf2 = model.signal_var
    Phi = model.phi.T
    mean_gp, cov_gp, C_hat_unit, traces = se_network_moments(
        model.inputs,
        sf2[:, None] * model.beta,
        model.lengthscales,
        mu,
        S,
        (sf2**2)[:, None, None] * model.variance_matrix,
    )
    M = model.phi @ mu + model.b + mean_gp
    cov = cov_gp + jnp.diag(sf2 - traces) + _linear_mean_terms(C_hat_unit, Phi, S)
    return M, symmetrize(cov), C_hat_unit + Phi


def gp_moments_hierarchical(model: GPModel, mu: jax.Array, S: jax.Array, V: jax.Array):
    """GP prediction at a hierarchically uncertain input (SPEC §6.4).

    The input is ``B | M ~ N(M, V)`` with ``M ~ N(mu, S)``; ``V`` may have a zero action block.

    Args: model, mu ``(d,)``, S ``(d, d)`` covariance of the belief mean, V ``(d, d)`` belief
        covariance.
    Returns: ``mu^m (E,)`` mean of the next belief mean, ``Sigma^m (E, E)`` its covariance,
        ``Vbar (E, E)`` the expected next belief covariance (no process noise), ``C (d, E)``.
    """
    sf2 = model.signal_var
    Phi = model.phi.T
    weights = sf2[:, None] * model.beta
    # Standard widths at the total covariance S + V: mean, C and Q~ (identity 1 of §6.4).
    mean_gp, cov_total_gp, C_hat, traces = se_network_moments(
        model.inputs,
        weights,
        model.lengthscales,
        mu,
        S + V,
        (sf2**2)[:, None, None] * model.variance_matrix,
    )
    quad_tilde = cov_total_gp + jnp.outer(mean_gp, mean_gp)
    # Q^ : widths Lambda_a + V (full matrices) and prefactors c_a, at input covariance S.
    widths = _diag_widths(model.lengthscales) + V
    factors = jax.vmap(safe_cholesky)(widths)
    precisions = jax.vmap(lambda factor: cho_solve(factor, jnp.eye(factor.shape[0])))(factors)
    precisions = symmetrize(precisions)
    log_c = 0.5 * (2.0 * jnp.sum(jnp.log(model.lengthscales), axis=1)
                   - logdet_from_cholesky(factors))
    quad_hat, _ = _pair_quadratics(model.inputs - mu, weights, precisions, S, log_c, None)
    Sigma_m = quad_hat - jnp.outer(mean_gp, mean_gp) + _linear_mean_terms(C_hat, Phi, S)
    Vbar = quad_tilde - quad_hat + jnp.diag(sf2 - traces) + _linear_mean_terms(C_hat, Phi, V)
    M = model.phi @ mu + model.b + mean_gp
    return M, symmetrize(Sigma_m), symmetrize(Vbar), C_hat + Phi
