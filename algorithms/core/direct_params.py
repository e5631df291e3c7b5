"""The Direct method's parameterisation and loss (McHutchon 2014 §3.5; ``docs/direct-method.md``).

A GP conditioned on a small pseudo-data set is a parametric function:
``theta = {beta (E, Nbar), log ell (E, d), log s (E), log sigma_bar (E), phi (E, d), b (E),
log sigma_eps (D), log sigma_w (D)}`` with the pseudo-inputs ``Xbar (Nbar, d)`` fixed by default
(as the authors' ``trainDirect.m``). The variance matrix is
``G_a = (Kbar_a + sigma_bar_a^2 I)^{-1}`` through a Cholesky factor, so the learnt model is an
ordinary :class:`GPModel` that every prediction mode uses. The loss is
:func:`algorithms.core.direct.direct_nll_batch` (one moment-matched forward filter per
trajectory) plus a soft signal-to-noise barrier.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import jax
import jax.numpy as jnp

from algorithms.core.direct import direct_nll_batch
from algorithms.core.gp import GPModel, gp_kernel_mean, gp_predict, se_kernel
from algorithms.core.linalg import cho_solve, safe_cholesky, symmetrize


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class DirectParams:
    """The Direct method's parameters ``theta``; logs are of standard deviations.

    Attributes:
        beta: ``(E, Nbar)`` posterior-mean weights on the pseudo-inputs.
        log_lengthscales: ``(E, d)`` ``log ell``.
        log_signal_std: ``(E,)`` ``log s``.
        log_pseudo_noise_std: ``(E,)`` ``log sigma_bar`` (noise of the pseudo-targets).
        phi: ``(E, d)`` linear-mean slopes. b: ``(E,)`` linear-mean offsets.
        log_obs_noise_std: ``(D,)`` ``log sigma_eps`` (diagonal observation noise).
        log_process_noise_std: ``(D,)`` ``log sigma_w`` (diagonal process noise).
    """

    beta: jax.Array
    log_lengthscales: jax.Array
    log_signal_std: jax.Array
    log_pseudo_noise_std: jax.Array
    phi: jax.Array
    b: jax.Array
    log_obs_noise_std: jax.Array
    log_process_noise_std: jax.Array


def _pseudo_data_covariances(params: DirectParams, pseudo_inputs: jax.Array) -> jax.Array:
    """``Kbar_a + sigma_bar_a^2 I`` ``(E, Nbar, Nbar)`` of ``params`` on ``pseudo_inputs``."""
    eye = jnp.eye(pseudo_inputs.shape[0])

    def one_output(log_ell, log_s, log_pseudo):
        K = se_kernel(pseudo_inputs, pseudo_inputs, jnp.exp(log_ell), jnp.exp(2.0 * log_s))
        return K + jnp.exp(2.0 * log_pseudo) * eye

    return jax.vmap(one_output)(
        params.log_lengthscales, params.log_signal_std, params.log_pseudo_noise_std
    )


def direct_model(params: DirectParams, pseudo_inputs: jax.Array,
                 angle_inputs: tuple[int, ...] = ()) -> GPModel:
    """The pseudo-data GP of ``params`` on ``pseudo_inputs (Nbar, d)`` (kernel inputs, so
    ``d + k`` columns with ``k`` ``angle_inputs``; see :class:`GPModel`).

    ``G_a = (Kbar_a + sigma_bar_a^2 I)^{-1}`` by Cholesky. ``noise_var`` is the GP's own noise,
    the pseudo-noise ``sigma_bar^2`` of its pseudo-targets; the process and observation noise
    are separate (:func:`noise_covariances`).
    Raises: ValueError if the shapes do not fit together (checked while tracing too).
    """
    kernel_dim = params.phi.shape[1] + len(angle_inputs)
    if pseudo_inputs.shape[1] != kernel_dim or params.log_lengthscales.shape[1] != kernel_dim:
        raise ValueError(
            f"pseudo-inputs {pseudo_inputs.shape} and log-lengthscales "
            f"{params.log_lengthscales.shape} need {kernel_dim} columns: the {params.phi.shape[1]} "
            f"model inputs and one more per angle input {tuple(angle_inputs)}")
    eye = jnp.eye(pseudo_inputs.shape[0])
    G = jax.vmap(lambda K: symmetrize(cho_solve(safe_cholesky(K), eye)))(
        _pseudo_data_covariances(params, pseudo_inputs)
    )
    return GPModel(
        inputs=pseudo_inputs,
        beta=params.beta,
        variance_matrix=G,
        lengthscales=jnp.exp(params.log_lengthscales),
        signal_var=jnp.exp(2.0 * params.log_signal_std),
        noise_var=jnp.exp(2.0 * params.log_pseudo_noise_std),
        phi=params.phi,
        b=params.b,
        angle_inputs=tuple(angle_inputs),
    )


def pseudo_residuals(params: DirectParams, pseudo_inputs: jax.Array) -> jax.Array:
    """``r_a = (Kbar_a + sigma_bar_a^2 I) beta_a = ybar_a - Xbar phi_a - b_a`` ``(E, Nbar)``: the
    pseudo-targets less the linear mean, the coordinates :func:`train_direct` optimises."""
    return jnp.einsum("enm,em->en", _pseudo_data_covariances(params, pseudo_inputs), params.beta)


def with_pseudo_residuals(
    params: DirectParams, residuals: jax.Array, pseudo_inputs: jax.Array
) -> DirectParams:
    """``params`` with ``beta_a = (Kbar_a + sigma_bar_a^2 I)^{-1} r_a`` (inverse of
    :func:`pseudo_residuals`; ``params.beta`` is ignored)."""
    covariances = _pseudo_data_covariances(params, pseudo_inputs)
    beta = jax.vmap(lambda K, r: cho_solve(safe_cholesky(K), r))(covariances, residuals)
    return replace(params, beta=beta)


def noise_covariances(params: DirectParams) -> tuple[jax.Array, jax.Array]:
    """Diagonal ``Seps (D, D)`` and ``Sw (D, D)`` of ``params``."""
    return (
        jnp.diag(jnp.exp(2.0 * params.log_obs_noise_std)),
        jnp.diag(jnp.exp(2.0 * params.log_process_noise_std)),
    )


def snr_barrier(params: DirectParams, snr_limit: float = 2000.0, snr_power: float = 30.0):
    """``sum_a sum_sig (s_a / sig / snr_limit)^snr_power`` over ``sig`` in
    ``{sigma_bar_a, sigma_eps_a, sigma_w_a}``, evaluated in log space: it caps each
    signal-to-noise ratio softly at ``snr_limit`` (``docs/direct-method.md``)."""
    log_s = params.log_signal_std
    log_noises = jnp.stack(
        [params.log_pseudo_noise_std, params.log_obs_noise_std, params.log_process_noise_std]
    )
    return jnp.sum(jnp.exp(snr_power * (log_s[None, :] - log_noises - jnp.log(snr_limit))))


def direct_loss(
    params: DirectParams,
    pseudo_inputs: jax.Array,
    Z: jax.Array,
    U: jax.Array,
    m0: jax.Array,
    S0: jax.Array,
    snr_limit: float = 2000.0,
    snr_power: float = 30.0,
    barrier_weight: float = 1.0,
    trajectory_weights: jax.Array | None = None,
    angle_inputs: tuple[int, ...] = (),
    valid: jax.Array | None = None,
) -> jax.Array:
    """The Direct objective: summed forward-filter NLL plus the SNR barrier.

    Args: pseudo_inputs ``(Nbar, d)``, Z ``(R, T, D)``, U ``(R, T-1, F)``, m0 ``(D,)``,
        S0 ``(D, D)`` prior on ``x_1``; ``barrier_weight`` scales the barrier and
        ``trajectory_weights (R,)`` the trajectories' NLLs (workers: the barrier on one shard
        only, 0 for padding trajectories); ``angle_inputs`` as :func:`direct_model`;
        ``valid (R, T)`` bool: the delivered frames of a camera that loses frames (None: all),
        whose lost ones add no term and no update (:func:`~algorithms.core.direct.direct_nll`),
        so the readings held there do not enter. Returns a scalar.
    """
    Seps, Sw = noise_covariances(params)
    nll = direct_nll_batch(direct_model(params, pseudo_inputs, angle_inputs), Z, U, m0, S0, Sw,
                           Seps, trajectory_weights, valid=valid)
    return nll + barrier_weight * snr_barrier(params, snr_limit, snr_power)


@jax.jit
def params_from_model(
    model: GPModel, obs_noise_var, process_noise_var, pseudo_noise_ratio: float = 300.0
) -> DirectParams:
    """Initial :class:`DirectParams` from a GP on ``(x_t, u_t) -> x_{t+1}`` (the authors'
    initialisation, ``docs/direct-method.md``).

    The pseudo-targets are the model's predictive means at its own inputs, ``beta`` is
    re-solved with the pseudo-noise ``sigma_bar_a = s_a / pseudo_noise_ratio``.
    Args: obs_noise_var, process_noise_var ``(D,)``. Jitted as one program: op by op, its
    many small compilations slowed a cold initialisation.
    """
    X = jnp.asarray(model.inputs)
    y_bar = None if model.angle_inputs else gp_predict(model, X)[0]  # (Nbar, E)
    log_signal_std = 0.5 * jnp.log(model.signal_var)
    params = DirectParams(
        beta=jnp.zeros_like(model.beta),
        log_lengthscales=jnp.log(model.lengthscales),
        log_signal_std=log_signal_std,
        log_pseudo_noise_std=log_signal_std - jnp.log(pseudo_noise_ratio),
        phi=jnp.asarray(model.phi),
        b=jnp.asarray(model.b),
        log_obs_noise_std=0.5 * jnp.log(jnp.asarray(obs_noise_var, dtype=jnp.float64)),
        log_process_noise_std=0.5 * jnp.log(jnp.asarray(process_noise_var, dtype=jnp.float64)),
    )
    if model.angle_inputs:  # X are kernel inputs: the residual is the kernel part
        return with_pseudo_residuals(params, gp_kernel_mean(model, X).T, X)
    return with_pseudo_residuals(params, (y_bar - X @ model.phi.T - model.b).T, X)
