"""The Direct method's objective (McHutchon 2014 §3.5; ``docs/direct-method.md``).

The dynamics GP is parametric (conditioned on pseudo-data, a :class:`GPModel` whose inputs are
the pseudo-inputs) and the approximate ``-log p(z_{1:T} | u)`` comes from one moment-matched
forward filter per trajectory.
"""

from __future__ import annotations

from dataclasses import replace

import jax
import jax.numpy as jnp
from jax import lax

from algorithms.core.belief import filter_predict
from algorithms.core.gp import GPModel
from algorithms.core.linalg import cho_solve, logdet_from_cholesky, safe_cholesky, symmetrize


def direct_nll(model: GPModel, Z, U, m0, S0, Sw, Seps, valid=None):
    """Forward-filter negative log likelihood of one noisy trajectory: one moment-matched
    prediction and one Kalman update per observation.

    Args:
        model: the (pseudo-data) dynamics GP on ``d = D + F`` inputs, ``E = D`` outputs.
        Z: ``(T, D)`` observations ``z_1..z_T``. U: ``(T-1, F)`` actions ``u_1..u_{T-1}``.
        m0, S0: prior ``N(m0, S0)`` on ``x_1``. Sw, Seps: ``(D, D)`` process / observation noise.
        valid: ``(T,)`` bool, whether each frame was delivered (a camera that loses frames,
            ``docs/direct-method.md``), or None (all were). A lost frame contributes no
            likelihood term and no update: the filter predicts through it, so the result is
            the likelihood of the delivered frames alone.
    Returns: ``nll`` (scalar) and the per-step ``terms (T,)`` (0 at lost frames).
    """
    D = Z.shape[1]
    log_2pi = jnp.log(2.0 * jnp.pi)

    def observe(m, S, z):
        Sz = S + Seps
        L = safe_cholesky(Sz)
        resid = z - m
        # One solve for both right-hand sides: Sz^{-1} [resid, Seps].
        solved = cho_solve(L, jnp.concatenate([resid[:, None], Seps], axis=1))
        weighted_resid, gain_t = solved[:, 0], solved[:, 1:]
        term = 0.5 * (D * log_2pi + logdet_from_cholesky(L) + resid @ weighted_resid)
        m_post = m + S @ weighted_resid
        S_post = Seps - Seps @ gain_t  # == S - S Sz^{-1} S, better conditioned
        return m_post, symmetrize(S_post), term

    def maybe_observe(m, S, z, delivered):
        m_post, S_post, term = observe(m, S, z)
        return (jnp.where(delivered, m_post, m), jnp.where(delivered, S_post, S),
                jnp.where(delivered, term, 0.0))

    if valid is None:
        m, S, first = observe(m0, S0, Z[0])
    else:
        valid = jnp.asarray(valid, dtype=bool)
        m, S, first = maybe_observe(m0, S0, Z[0], valid[0])

    def step(carry, inputs):
        m, S = carry
        u, z, *delivered = inputs
        m_pred, S_pred = filter_predict(model, m, S, u, Sw)
        if delivered:
            m_post, S_post, term = maybe_observe(m_pred, S_pred, z, delivered[0])
        else:
            m_post, S_post, term = observe(m_pred, S_pred, z)
        return (m_post, S_post), term

    inputs = (U, Z[1:]) if valid is None else (U, Z[1:], valid[1:])
    _, rest = lax.scan(step, (m, S), inputs)
    terms = jnp.concatenate([first[None], rest])
    return jnp.sum(terms), terms


def direct_nll_batch(model: GPModel, Z, U, m0, S0, Sw, Seps, weights=None, valid=None):
    """Sum of :func:`direct_nll` over trajectories ``Z (R, T, D)``, ``U (R, T-1, F)`` (vmapped),
    each multiplied by its ``weights (R,)`` if given (0 for padding trajectories); ``valid
    (R, T)``: the delivered frames of each (None: all)."""
    # G and beta are handed to every trajectory as its own copy: their gradients then accumulate
    # per trajectory inside the scan and are summed once at the end, instead of a reduction over
    # the batch at every step (measured faster on the 11 x 60 cartpole problem).
    copies = tuple(jnp.broadcast_to(a, (Z.shape[0], *a.shape))
                   for a in (model.variance_matrix, model.beta))

    def one_trajectory(own, z, u, *delivered):
        own_model = replace(model, variance_matrix=own[0], beta=own[1])
        return direct_nll(own_model, z, u, m0, S0, Sw, Seps, *delivered)[0]

    nll = jax.vmap(one_trajectory)(copies, Z, U, *(() if valid is None else (valid,)))
    return jnp.sum(nll) if weights is None else jnp.sum(weights * nll)
