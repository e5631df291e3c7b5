"""Trigonometric augmentation of angles: ``[x, sin x_a, cos x_a]`` for points, Gaussians
(PILCO's ``gTrig``) and hierarchical Gaussians (``gTrigh``), and the kernel inputs of a dynamics
GP that sees the sine and cosine of an angle in place of the angle (the authors' ``gpa``).

The policy augments its input this way, the cost uses the angle's moments, and a
:class:`~algorithms.core.gp.GPModel` with ``angle_inputs`` runs its kernel on
:func:`kernel_inputs` (``docs/core.md``, "Angles as kernel inputs").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from algorithms.core.linalg import small_matmul, symmetrize


def static_indices(idx) -> tuple[int, ...]:
    """Index arguments are static (they fix shapes): any int sequence becomes a tuple."""
    return tuple(int(i) for i in np.atleast_1d(np.asarray(idx)))


_EXPM1_SWITCH = 30.0


def damped_expm1(c: jax.Array, h: jax.Array) -> jax.Array:
    """``0.5 exp(-h) (exp(c) - 1)``, finite for any ``c`` and ``h >= |c|``.

    The covariances of sines and cosines of Gaussians take this form; computed as written, a
    variance above about 700 gives ``0 * inf = NaN`` (predictions that spread over many turns
    of the pole reach it). Beyond ``|c| = 30`` it is evaluated as ``0.5 (exp(c - h) - exp(-h))``.
    """
    small = jnp.abs(c) <= _EXPM1_SWITCH
    c_small = jnp.clip(c, -_EXPM1_SWITCH, _EXPM1_SWITCH)
    c_large = jnp.where(small, _EXPM1_SWITCH, c)
    return jnp.where(small, 0.5 * jnp.exp(-h) * jnp.expm1(c_small),
                     0.5 * (jnp.exp(c_large - h) - jnp.exp(-h)))


def trig_moments(m: jax.Array, v: jax.Array, idx):
    """Moments of ``[sin x_i, cos x_i]`` for the angle indices ``idx`` (exact for Gaussian ``x``;
    PILCO's ``gTrig``).

    Args: m ``(D,)``, v ``(D, D)``, idx ``(k,)`` static angle indices.
    Returns: ``M (2k,)``, ``V (2k, 2k)``, ``C (D, 2k)`` with ``Cov[x, trig] = v C``; order
        ``[sin x_i1, cos x_i1, sin x_i2, ...]``. ``C`` is sparse (angle rows only), by Stein.
    """
    idx = np.array(static_indices(idx))
    m, v = jnp.asarray(m), jnp.asarray(v)
    D = m.shape[0]
    k = len(idx)
    mu = m[idx]
    var = jnp.diagonal(v)[idx]
    cov = v[np.ix_(idx, idx)]
    damp = jnp.exp(-0.5 * var)
    e_sin = damp * jnp.sin(mu)
    e_cos = damp * jnp.cos(mu)
    half_sum = 0.5 * (var[:, None] + var[None, :])
    p = damped_expm1(cov, half_sum)  # 0.5 e^{-(v_i + v_j)/2} (e^{cov} - 1)
    n = damped_expm1(-cov, half_sum)
    diff = mu[:, None] - mu[None, :]
    total = mu[:, None] + mu[None, :]
    ss = p * jnp.cos(diff) - n * jnp.cos(total)
    cc = p * jnp.cos(diff) + n * jnp.cos(total)
    sc = p * jnp.sin(diff) + n * jnp.sin(total)  # Cov[sin_i, cos_j]
    M = jnp.stack([e_sin, e_cos], axis=1).reshape(2 * k)
    V = jnp.stack(
        [jnp.stack([ss, sc], axis=-1), jnp.stack([sc.T, cc], axis=-1)], axis=1
    ).reshape(2 * k, 2 * k)
    C = jnp.zeros((D, 2 * k))
    C = C.at[idx, 2 * np.arange(k)].set(e_cos).at[idx, 2 * np.arange(k) + 1].set(-e_sin)
    return M, symmetrize(V), C


def augment(x: jax.Array, angle_idx: tuple[int, ...]) -> jax.Array:
    """``aug(x) = [x, sin x_a1, cos x_a1, ...]`` for points ``x (..., D)``."""
    angles = x[..., np.array(angle_idx)]
    trig = jnp.stack([jnp.sin(angles), jnp.cos(angles)], axis=-1)
    return jnp.concatenate([x, trig.reshape(*x.shape[:-1], 2 * len(angle_idx))], axis=-1)


def augmented_moments(m: jax.Array, S: jax.Array, angle_idx, input_idx):
    """Gaussian moments of ``y = aug(x)[input_idx]`` and ``C_xy`` with ``Cov[x, y] = S C_xy``."""
    m, S = jnp.asarray(m), jnp.asarray(S)
    M_t, V_t, C_t = trig_moments(m, S, tuple(angle_idx))
    D = m.shape[0]
    cross = small_matmul(S, C_t)
    mean = jnp.concatenate([m, M_t])
    cov = jnp.block([[S, cross], [cross.T, V_t]])
    C_full = jnp.concatenate([jnp.eye(D), C_t], axis=1)
    sel = np.array(static_indices(input_idx))
    return mean[sel], cov[np.ix_(sel, sel)], C_full[:, sel]


def kernel_input_index(raw_dim: int, state_dim: int, angle_inputs) -> np.ndarray:
    """Where the kernel inputs sit in ``aug(v) = [v, sin v_a1, cos v_a1, ...]``, ``v = [x; u]``.

    The kernel inputs are ``[x without its angles, sin x_a1, cos x_a1, ..., u]``: the state's
    features first (so that a known action stays a separate block), then the action.
    Args: raw_dim ``D + F``, state_dim ``D``, angle_inputs static state indices.
    """
    angles = static_indices(angle_inputs) if len(angle_inputs) else ()
    others = [i for i in range(state_dim) if i not in angles]
    trig = [raw_dim + j for j in range(2 * len(angles))]
    return np.array(others + trig + list(range(state_dim, raw_dim)), dtype=int)


def kernel_inputs(v: jax.Array, state_dim: int, angle_inputs) -> jax.Array:
    """The kernel inputs ``(..., D + F + k)`` of points ``v = [x; u]`` ``(..., D + F)``
    (:func:`kernel_input_index`); ``v`` itself when ``angle_inputs`` is empty."""
    if not len(angle_inputs):
        return v
    index = kernel_input_index(v.shape[-1], state_dim, angle_inputs)
    return augment(v, static_indices(angle_inputs))[..., index]


def kernel_input_moments(mu: jax.Array, S: jax.Array, state_dim: int, angle_inputs):
    """Gaussian moments of the kernel inputs ``f(v)`` at ``v ~ N(mu, S)`` (exact: ``gTrig``).

    Returns: ``mu_f (d_f,)``, ``S_f (d_f, d_f)`` and ``J (d, d_f)`` with
    ``Cov[v, f(v)] = S J``, so that a ``C_f = S_f^{-1} Cov[f, g]`` of a function ``g`` of the
    kernel inputs becomes ``J C_f`` in ``v`` (the chain rule of moment matching).
    """
    index = kernel_input_index(mu.shape[0], state_dim, angle_inputs)
    return augmented_moments(mu, S, static_indices(angle_inputs), index)


def kernel_input_moments_hierarchical(mu: jax.Array, S: jax.Array, V: jax.Array,
                                      state_dim: int, angle_inputs):
    """Kernel-input moments of a distribution over beliefs: ``B | M ~ N(M, V)``,
    ``M ~ N(mu, S)`` (PILCO-Cambridge's ``gTrigh``).

    Given a belief ``N(M, V)`` its features have mean ``g(M) = e * f(M)`` with ``e = 1`` on
    ``x`` and ``u`` and ``e = exp(-V_aa / 2)`` on ``sin, cos`` of angle ``a``. Returns
    ``mu_f`` (the mean of ``g(M)``), ``S_f = Cov[g(M)]``, ``V_f = E[Cov[f(B) | M]]`` (the
    total covariance at ``N(mu, S + V)`` less ``S_f``, by the law of total covariance; all
    three exact) and ``J (d, d_f)``, the augmentation's ``C`` at ``N(mu, S + V)``: the
    expected Jacobian ``E[df/dv]``, which is also ``S^{-1} Cov[M, g(M)]`` on average.
    """
    angles = static_indices(angle_inputs)
    index = kernel_input_index(mu.shape[0], state_dim, angle_inputs)
    mu_total, S_total, J = augmented_moments(mu, S + V, angles, index)
    _, S_means, _ = augmented_moments(mu, S, angles, index)
    damp = jnp.ones(mu.shape[0] + 2 * len(angles))
    for j, angle in enumerate(angles):
        factor = jnp.exp(-0.5 * V[angle, angle])
        damp = damp.at[mu.shape[0] + 2 * j].set(factor).at[mu.shape[0] + 2 * j + 1].set(factor)
    damp = damp[index]
    S_f = symmetrize(jnp.outer(damp, damp) * S_means)
    return mu_total, S_f, symmetrize(S_total - S_f), J
