"""Exact moment matching of SE-kernel models at Gaussian inputs: PILCO's formulas with a linear
prior mean, the known-action case of the execution filter (appendix D) and the hierarchical
input of filtered prediction (appendix E; ``docs/belief-prediction.md`` §4).

Every function returns PILCO's ``(mean, cov, C)`` triple (plus ``Vbar`` for the hierarchical
case) with ``C = Sigma_in^{-1} Cov[in, out]`` obtained in closed form, never by inverting the
input covariance, so singular input covariances (zero action blocks, ``Sigma = 0``) are fine.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from algorithms.core.gp import GPModel
from algorithms.core.linalg import (
    cho_solve_batched,
    cholesky,
    logdet_from_cholesky,
    small_matmul,
    symmetrize,
    tri_solve,
)
from algorithms.core.trig import kernel_input_moments, kernel_input_moments_hierarchical


def _pair_indices(num_outputs: int) -> tuple[np.ndarray, np.ndarray]:
    """Output pairs ``a <= b`` (static), the only ones whose Q matrices are computed.

    The ``E`` diagonal pairs ``(a, a)`` come first, so the traces ``tr(G_a Q^{aa})`` take a
    leading slice of the batch (a gather, and a scatter in the gradient, were slower).
    """
    rows, cols = np.triu_indices(num_outputs, k=1)
    diagonal = np.arange(num_outputs)
    return np.concatenate([diagonal, rows]), np.concatenate([diagonal, cols])


def _log_q_diagonal(
    nu: jax.Array, lengthscales: jax.Array, S: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """``log q_i(A; mu, S) = log E_x exp(-1/2 (x_i - x)^T A^{-1} (x_i - x))`` for
    ``A = diag(ell^2)``, ``x ~ N(mu, S)``, and ``(A + S)^{-1} nu_i``.

    Args: nu ``(N, d)`` centred inputs, lengthscales ``(d,)``, S ``(d, d)`` PSD.
    Returns: ``log q (N,)`` and ``(A+S)^{-1} nu^T`` as ``(d, N)``, both from one Cholesky of
    ``A + S`` (``log q`` in log space).

    ``A + S`` is SPD whenever ``S`` is PSD, so a plain Cholesky suffices in the moment code (the
    jitter ladder of ``safe_cholesky`` would cost five factorisations under ``vmap``).
    """
    L = cholesky(jnp.diag(lengthscales**2) + S)
    whitened = tri_solve(L, nu.T)  # L^{-1} nu^T
    log_ratio = jnp.sum(jnp.log(lengthscales)) - 0.5 * logdet_from_cholesky(L)
    log_q = log_ratio - 0.5 * jnp.sum(whitened * whitened, axis=0)
    return log_q, tri_solve(L, whitened, transpose=True)  # L^{-T} L^{-1} nu^T


class LogQTerms(NamedTuple):
    """``log Q_ij = row_i + col_j + left_i . right_j + const`` for a batch of ``K`` output pairs."""

    row: jax.Array
    col: jax.Array
    left: jax.Array
    right: jax.Array
    const: jax.Array


def _log_Q_terms(nu, nu_a, nu_b, T, log_det_H):
    """The factors of ``log Q`` from ``nu_a = P_a nu``, ``nu_b = P_b nu``.

    exponent_ij = -1/2 nu_i^T (P_a - P_a T P_a) nu_i - 1/2 (same for b, j) + (P_a nu_i)^T T P_b nu_j
    with ``T = R^{-1} S``, i.e. ``log Q = row_i + col_j + (left right^T)_ij + const``: one batched
    matmul, no ``N x N x d`` tensor.

    Returns: :class:`LogQTerms` with row, col ``(K, N)``, left, right ``(K, N, d)``, const ``(K,)``.
    """
    nu_a_T = jnp.einsum("knd,kde->kne", nu_a, T)
    nu_b_T = jnp.einsum("knd,kde->kne", nu_b, T)
    row = -0.5 * (jnp.sum(nu * nu_a, axis=-1) - jnp.sum(nu_a_T * nu_a, axis=-1))
    col = -0.5 * (jnp.sum(nu * nu_b, axis=-1) - jnp.sum(nu_b_T * nu_b, axis=-1))
    return LogQTerms(row, col, nu_a_T, nu_b, -0.5 * log_det_H)


def _log_Q_pairs(
    nu: jax.Array, precision_a: jax.Array, precision_b: jax.Array, S: jax.Array
) -> LogQTerms:
    """``log Q_ij(A_a, A_b; mu, S)`` for a batch of output pairs, in the symmetric, inverse-free
    form: ``Psi = A_a^{-1} + A_b^{-1} = L L^T``, ``H = I + L^T S L``, ``T = R^{-1} S =
    L^{-T} (I - H^{-1}) L^{-1}`` and ``|R| = |H|`` (``docs/belief-prediction.md`` §4).

    Args:
        nu: ``(N, d)`` centred inputs.
        precision_a, precision_b: ``(K, d, d)`` inverse widths ``A_a^{-1}``, ``A_b^{-1}``.
        S: ``(d, d)`` input covariance (may be singular).
    Returns: the factors of the ``(K, N, N)`` exponents.
    """
    eye = jnp.eye(S.shape[0])
    L = cholesky(precision_a + precision_b)  # Psi = L L^T, batched
    L_T = jnp.swapaxes(L, -1, -2)
    H = eye + small_matmul(small_matmul(L_T, S), L)  # I + L^T S L, eigenvalues >= 1
    LH = cholesky(H)
    L_inv = tri_solve(L, jnp.broadcast_to(eye, L.shape))
    H_inv = cho_solve_batched(LH, jnp.broadcast_to(eye, LH.shape))
    T = small_matmul(small_matmul(jnp.swapaxes(L_inv, -1, -2), eye - H_inv), L_inv)  # R^{-1} S
    nu_a = jnp.einsum("nd,kde->kne", nu, precision_a)
    nu_b = jnp.einsum("nd,kde->kne", nu, precision_b)
    return _log_Q_terms(nu, nu_a, nu_b, T, logdet_from_cholesky(LH))


def _log_Q_pairs_diagonal(
    nu: jax.Array, inv_sq_a: jax.Array, inv_sq_b: jax.Array, S: jax.Array
) -> LogQTerms:
    """:func:`_log_Q_pairs` for diagonal widths: ``Psi`` is diagonal, so ``L = diag(sqrt psi)``.

    Args: inv_sq_a, inv_sq_b ``(K, d)`` the diagonals ``1 / ell^2`` of the two precisions.
    """
    eye = jnp.eye(S.shape[0])
    root = jnp.sqrt(inv_sq_a + inv_sq_b)  # (K, d)
    H = eye + root[:, :, None] * S * root[:, None, :]
    LH = cholesky(H)
    H_inv = cho_solve_batched(LH, jnp.broadcast_to(eye, LH.shape))
    T = (eye - H_inv) / (root[:, :, None] * root[:, None, :])
    nu_a = nu * inv_sq_a[:, None, :]
    nu_b = nu * inv_sq_b[:, None, :]
    return _log_Q_terms(nu, nu_a, nu_b, T, logdet_from_cholesky(LH))


def _exp_log_Q(terms: LogQTerms) -> jax.Array:
    """``Q = exp(log Q)`` ``(K, N, N)``, the log prefactors added before ``exp``."""
    cross = jnp.einsum("knd,kmd->knm", terms.left, terms.right)
    return jnp.exp(terms.row[:, :, None] + terms.col[:, None, :] + cross
                   + terms.const[:, None, None])


@partial(jax.custom_vjp, nondiff_argnums=(0,))
def _q_reductions(num_traces, terms, weights_a, weights_b, variance_matrix):
    """``w_a^T Q^{ab} w_b`` ``(K,)`` and ``tr(G_a Q^{aa})`` ``(E,)``, never storing ``Q``.

    The backward pass recomputes ``Q`` from its factors (``O(K N d)`` numbers) instead of keeping
    ``K N^2`` of them per rollout step, so a scan's gradient fills and copies no large residual
    buffers: faster for both the rollouts and the Direct objective (``docs/performance.md``).
    The first (static) ``num_traces`` of the ``K`` pairs are the diagonal ones ``(a, a)`` whose
    traces are wanted (:func:`_pair_indices`); 0, with a ``(0, N, N)`` variance matrix, when no
    traces are wanted. Reverse mode only.
    """
    # Elementwise products and sums (not einsum) let XLA fuse exp into the reductions.
    Q = _exp_log_Q(terms)
    quad = jnp.sum(Q * weights_a[:, :, None] * weights_b[:, None, :], axis=(1, 2))
    traces = jnp.sum(variance_matrix * Q[:num_traces], axis=(1, 2))
    return quad, traces


def _q_reductions_fwd(num_traces, terms, weights_a, weights_b, variance_matrix):
    outputs = _q_reductions(num_traces, terms, weights_a, weights_b, variance_matrix)
    return outputs, (terms, weights_a, weights_b, variance_matrix)


def _with_ones_column(x: jax.Array) -> jax.Array:
    """``[x, 1]`` along the last axis: a matrix product with it also returns the row sums."""
    return jnp.concatenate([x, jnp.ones((*x.shape[:-1], 1), x.dtype)], axis=-1)


def _q_reductions_bwd(num_traces, residuals, cotangents):
    terms, weights_a, weights_b, variance_matrix = residuals
    d_quad, d_traces = cotangents
    Q = _exp_log_Q(terms)
    # d/d(log Q) of sum_k d_quad_k w_a^T Q w_b + sum_a d_tr_a <G_a, Q^aa>. The trace part only
    # concerns the leading diagonal pairs: joining the two groups is one fusible concatenate
    # (padding with zeros materialised a zero array of Q's size).
    quad_part = d_quad[:, None, None] * weights_a[:, :, None] * weights_b[:, None, :]
    if num_traces:
        d_log_Q = jnp.concatenate([
            Q[:num_traces] * (quad_part[:num_traces] + d_traces[:, None, None] * variance_matrix),
            Q[num_traces:] * quad_part[num_traces:],
        ], axis=0)
    else:
        d_log_Q = Q * quad_part
    # The row and column sums of d log Q come out of the two products with a column of ones
    # appended (separate reductions were two more passes over the K N^2 numbers).
    left_and_row = jnp.einsum("knm,kmd->knd", d_log_Q, _with_ones_column(terms.right))
    right_and_col = jnp.einsum("knm,knd->kmd", d_log_Q, _with_ones_column(terms.left))
    row = left_and_row[..., -1]
    d_terms = LogQTerms(
        row=row,
        col=right_and_col[..., -1],
        left=left_and_row[..., :-1],
        right=right_and_col[..., :-1],
        const=jnp.sum(row, axis=-1),
    )
    d_weights_a = d_quad[:, None] * jnp.einsum("knm,km->kn", Q, weights_b)
    d_weights_b = d_quad[:, None] * jnp.einsum("knm,kn->km", Q, weights_a)
    d_variance = d_traces[:, None, None] * Q[:num_traces]
    return d_terms, d_weights_a, d_weights_b, d_variance


_q_reductions.defvjp(_q_reductions_fwd, _q_reductions_bwd)


def _pair_quadratics(
    nu: jax.Array,
    weights: jax.Array,
    precisions: jax.Array,
    S: jax.Array,
    log_prefactor: jax.Array,
    variance_matrix: jax.Array | None,
    log_factors: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array | None]:
    """``w_a^T Q^{ab} w_b`` for all pairs as an ``(E, E)`` matrix and ``tr(G_a Q^{aa})`` ``(E,)``.

    ``precisions`` are ``(E, d, d)`` inverse widths, or ``(E, d)`` diagonals of diagonal ones.
    ``log_prefactor (E,)`` multiplies ``Q^{ab}`` by ``exp(log_prefactor_a + log_prefactor_b)``
    (the ``c_a c_b`` of the hierarchical case; zeros in the standard case).
    ``log_factors (E, N)``, if given, multiply ``Q^{ab}_ij`` by
    ``exp(log_factors_ai + log_factors_bj)``.
    """
    E = weights.shape[0]
    ia, ib = _pair_indices(E)
    if precisions.ndim == 2:  # diagonal widths (E, d)
        terms = _log_Q_pairs_diagonal(nu, precisions[ia], precisions[ib], S)
    else:
        terms = _log_Q_pairs(nu, precisions[ia], precisions[ib], S)
    terms = terms._replace(const=terms.const + log_prefactor[ia] + log_prefactor[ib])
    if log_factors is not None:
        terms = terms._replace(row=terms.row + log_factors[ia], col=terms.col + log_factors[ib])
    if variance_matrix is None:  # no traces
        num_traces = 0
        num_inputs = nu.shape[0]
        variance_matrix = jnp.zeros((0, num_inputs, num_inputs))
    else:
        num_traces = E  # the diagonal pairs lead (_pair_indices)
    quad, traces = _q_reductions(num_traces, terms, weights[ia], weights[ib], variance_matrix)
    if not num_traces:
        traces = None
    matrix = jnp.zeros((E, E)).at[ia, ib].set(quad).at[ib, ia].set(quad)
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
    log_factors: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array | None]:
    """Moments of ``g_a(x) = sum_i w_ai exp(-0.5 |(x_i - x)/ell_a|^2)`` at ``x ~ N(mu, S)``.

    This is the GP part of PILCO's moment matching with unit amplitude (callers scale ``w`` by
    ``s_a^2``) and the policy's RBF network.

    Args: inputs ``(N, d)``, weights ``(E, N)``, lengthscales ``(E, d)``, mu ``(d,)``,
        S ``(d, d)``; variance_matrix ``(E, N, N)`` (already scaled by ``s_a^4``) or None;
        log_factors ``(E, N)`` or None: each basis function ``i`` of output ``a`` multiplied by
        ``exp(log_factors_ai)`` (``q_ai`` by it, ``Q^{ab}_ij`` by its product with
        ``exp(log_factors_bj)``; :func:`gp_moments_known_action`).
    Returns: mean ``(E,)``, covariance of the mean ``(E, E)``, ``Chat (d, E)`` with
        ``Cov[x, g] = S Chat``, and ``tr(G_a Q^{aa})`` ``(E,)`` (None without variance matrix).
    """
    nu = inputs - mu
    log_q, solved = jax.vmap(lambda ell: _log_q_diagonal(nu, ell, S))(lengthscales)
    if log_factors is not None:
        log_q = log_q + log_factors
    weighted_q = weights * jnp.exp(log_q)  # (E, N)
    mean = jnp.sum(weighted_q, axis=1)
    C_hat = jnp.einsum("edn,en->de", solved, weighted_q)
    quad, traces = _pair_quadratics(
        nu, weights, lengthscales**-2, S, jnp.zeros(weights.shape[0]), variance_matrix,
        log_factors,
    )
    cov = symmetrize(quad - jnp.outer(mean, mean))
    return mean, cov, C_hat, traces


def _linear_mean_terms(C_hat: jax.Array, Phi: jax.Array, S: jax.Array) -> jax.Array:
    """``C_hat^T S Phi + Phi^T S C_hat + Phi^T S Phi`` ``(E, E)``: what the linear mean adds to
    the output covariance, the bilinear expansion of ``Cov[g_a + phi_a^T x, g_b + phi_b^T x]``."""
    S_Phi = small_matmul(S, Phi)
    cross = small_matmul(C_hat.T, S_Phi)
    return cross + cross.T + small_matmul(Phi.T, S_Phi)


def gp_moments(model: GPModel, mu: jax.Array, S: jax.Array):
    """Exact moments of the latent GP output at ``x ~ N(mu, S)`` (PILCO's moment matching with
    a linear prior mean).

    With ``model.angle_inputs`` the kernel inputs ``f(x)`` are moment matched first
    (:func:`~algorithms.core.trig.kernel_input_moments`, exact) and the GP at that Gaussian
    (exact for a Gaussian ``f``, so the chain is approximate), as PILCO's ``gpa``.

    Args: model (``E`` outputs on ``d`` inputs), mu ``(d,)``, S ``(d, d)`` PSD (may be singular).
    Returns: ``M (E,)``, ``S (E, E)`` (latent, no GP noise), ``C (d, E)``.
    """
    sf2 = model.signal_var
    Phi = model.phi.T
    mu_f, S_f, chain = _kernel_gaussian(model, mu, S)
    mean_gp, cov_gp, C_hat_unit, traces = se_network_moments(
        model.inputs,
        sf2[:, None] * model.beta,
        model.lengthscales,
        mu_f,
        S_f,
        (sf2**2)[:, None, None] * model.variance_matrix,
    )
    C_hat_unit = _chained(chain, C_hat_unit)
    M = small_matmul(model.phi, mu) + model.b + mean_gp
    cov = cov_gp + jnp.diag(sf2 - traces) + _linear_mean_terms(C_hat_unit, Phi, S)
    return M, symmetrize(cov), C_hat_unit + Phi


def _kernel_gaussian(model: GPModel, mu: jax.Array, S: jax.Array, state_dim: int | None = None):
    """The Gaussian of the kernel inputs and the chain factor ``J`` (None without angles)."""
    if not model.angle_inputs:
        return mu, S, None
    D = model.num_outputs if state_dim is None else state_dim
    return kernel_input_moments(mu, S, D, model.angle_inputs)


def _chained(chain, C_f: jax.Array) -> jax.Array:
    """``J C_f``: a kernel-input ``C`` in the model's input coordinates."""
    return C_f if chain is None else small_matmul(chain, C_f)


def gp_moments_known_action(model: GPModel, m: jax.Array, V: jax.Array, u: jax.Array):
    """Moments of the latent GP output at ``N([m; u], blkdiag(V, 0))`` (appendix D).

    The same ``M`` and ``S`` as ``gp_moments(model, [m; u], blkdiag(V, 0))`` with the width
    algebra in the ``D`` state dimensions only (the action folded into factors of q and Q): the
    execution filter's and the Direct method's prediction, where the action is known. Cheaper
    than the ``D + F`` form (``docs/performance.md``) and equal to it up to rounding, which the
    Direct filter amplifies through ``G = (Kbar + sigma_bar^2 I)^{-1}``. With angle inputs
    the state's kernel inputs ``[x without angles, sin, cos]`` are moment matched first.

    Args: model (``E`` outputs on ``D + F`` inputs), m ``(D,)``, V ``(D, D)`` PSD, u ``(F,)``.
    Returns: ``M (E,)``, ``S (E, E)`` (latent, no GP noise), ``C (D, E)`` (the state rows of
        :func:`gp_moments`'s ``C``).
    """
    sf2 = model.signal_var
    D = m.shape[0]
    Phi = model.phi.T
    # With angle inputs the state's kernel inputs [x without angles, sin, cos] come first.
    m_f, V_f, chain = _kernel_gaussian(model, m, V, state_dim=D)
    D_f = m_f.shape[0]
    # With no variance in the action dimensions the Gaussian integrals q and Q factorise:
    # q_ai = g_ai q_ai(D) and Q^ab_ij = g_ai g_bj Q^ab_ij(D), log g_ai = -1/2 |(x_i,u - u) /
    # ell_a,u|^2, where (D) marks the integrals over the state dimensions alone (for diagonal
    # widths R = blkdiag(R_D, I) and T = R^{-1} S is zero outside its D x D block).
    log_action = -0.5 * jnp.sum(
        ((model.inputs[None, :, D_f:] - u) / model.lengthscales[:, None, D_f:]) ** 2, axis=-1
    )  # (E, N)
    mean_gp, cov_gp, C_hat_unit, traces = se_network_moments(
        model.inputs[:, :D_f],
        sf2[:, None] * model.beta,
        model.lengthscales[:, :D_f],
        m_f,
        V_f,
        (sf2**2)[:, None, None] * model.variance_matrix,
        log_action,
    )
    C_hat_unit = _chained(chain, C_hat_unit)
    M = small_matmul(model.phi, jnp.concatenate([m, u])) + model.b + mean_gp
    cov = cov_gp + jnp.diag(sf2 - traces) + _linear_mean_terms(C_hat_unit, Phi[:D], V)
    return M, symmetrize(cov), C_hat_unit + Phi[:D]


def gp_moments_hierarchical(model: GPModel, mu: jax.Array, S: jax.Array, V: jax.Array):
    """GP prediction at a hierarchically uncertain input (appendix E;
    ``docs/belief-prediction.md`` §4).

    The input is ``B | M ~ N(M, V)`` with ``M ~ N(mu, S)``; ``V`` may have a zero action block.
    With ``model.angle_inputs`` the kernel inputs' means over beliefs and their expected belief
    covariance come first (:func:`~algorithms.core.trig.kernel_input_moments_hierarchical`).

    Args: model, mu ``(d,)``, S ``(d, d)`` covariance of the belief mean, V ``(d, d)`` belief
        covariance.
    Returns: ``mu^m (E,)`` mean of the next belief mean, ``Sigma^m (E, E)`` its covariance,
        ``Vbar (E, E)`` the expected next belief covariance (no process noise), ``C (d, E)``.
    """
    sf2 = model.signal_var
    Phi = model.phi.T
    weights = sf2[:, None] * model.beta
    chain = None
    mu_f, S_f, V_f = mu, S, V
    if model.angle_inputs:  # the kernel inputs' distribution over beliefs (gTrigh)
        mu_f, S_f, V_f, chain = kernel_input_moments_hierarchical(
            mu, S, V, model.num_outputs, model.angle_inputs)
    # Standard widths at the total covariance S + V: mean, C and Q~ (identity 1 of
    # docs/belief-prediction.md §7).
    mean_gp, cov_total_gp, C_hat, traces = se_network_moments(
        model.inputs,
        weights,
        model.lengthscales,
        mu_f,
        S_f + V_f,
        (sf2**2)[:, None, None] * model.variance_matrix,
    )
    C_hat = _chained(chain, C_hat)
    quad_tilde = cov_total_gp + jnp.outer(mean_gp, mean_gp)
    # Q^ : widths Lambda_a + V (full matrices) and prefactors c_a, at input covariance S.
    widths = _diag_widths(model.lengthscales) + V_f
    factors = cholesky(widths)
    precisions = symmetrize(cho_solve_batched(factors, jnp.broadcast_to(jnp.eye(V_f.shape[0]),
                                                                        factors.shape)))
    log_c = 0.5 * (2.0 * jnp.sum(jnp.log(model.lengthscales), axis=1)
                   - logdet_from_cholesky(factors))
    quad_hat, _ = _pair_quadratics(model.inputs - mu_f, weights, precisions, S_f, log_c, None)
    Sigma_m = quad_hat - jnp.outer(mean_gp, mean_gp) + _linear_mean_terms(C_hat, Phi, S)
    Vbar = quad_tilde - quad_hat + jnp.diag(sf2 - traces) + _linear_mean_terms(C_hat, Phi, V)
    M = small_matmul(model.phi, mu) + model.b + mean_gp
    return M, symmetrize(Sigma_m), symmetrize(Vbar), C_hat + Phi
