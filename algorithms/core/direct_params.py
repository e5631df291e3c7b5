"""The Direct method's parameterisation and loss (McHutchon 2014 §3.5; ``docs/direct-method.md``).

A GP conditioned on a small pseudo-data set is a parametric function:
``theta = {beta (E, Nbar), log ell (E, d), log s (E), log sigma_bar (E), phi (E, d), b (E),
log sigma_eps (D), log sigma_w (D)}`` with the pseudo-inputs ``Xbar (Nbar, d)`` fixed (as the
authors' ``trainDirect.m``). The variance matrix is
``G_a = (Kbar_a + sigma_bar_a^2 I)^{-1}`` through a Cholesky factor, so the learnt model is an
ordinary :class:`GPModel` that every prediction mode uses. The loss is
:func:`algorithms.core.direct.direct_nll_batch` (one moment-matched forward filter per
trajectory) plus a soft signal-to-noise barrier, on the data of a :class:`DirectData` with the
settings of a :class:`DirectLossSettings`.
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


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class DirectData:
    """The data of the Direct objective: ``R`` trajectories, the prior on ``x_1`` and the
    weights of the objective's terms (a JAX pytree; every field is a leaf).

    Attributes:
        Z: ``(R, T, D)`` observations ``z_1..z_T``. U: ``(R, T-1, F)`` actions ``u_1..u_{T-1}``.
        m0, S0: ``(D,)``, ``(D, D)`` prior ``N(m0, S0)`` on ``x_1``.
        weights: ``(R,)`` factor of each trajectory's NLL (0 for a padding trajectory), or
            None: the plain sum (not the same rounding as weights of 1).
        barrier_weight: factor of the SNR barrier (a traced scalar: the training's shards
            share one compiled program, only the first carries the barrier, with 1).
        valid: ``(R, T)`` bool, the frames a camera that loses frames delivered, or None (all
            delivered; a separately traced program, the one without flags). A lost frame adds
            no term and no update (:func:`~algorithms.core.direct.direct_nll`).
    """

    Z: jax.Array
    U: jax.Array
    m0: jax.Array
    S0: jax.Array
    weights: jax.Array | None = None
    barrier_weight: float = 1.0
    valid: jax.Array | None = None

    def as_arrays(self) -> DirectData:
        """The data as the compiled objective is traced for (and cached by): float64 arrays,
        ``weights`` ones ``(R,)`` where None, ``valid`` bool or None, ``barrier_weight`` a
        Python float."""
        Z = jnp.asarray(self.Z, dtype=jnp.float64)
        weights = (jnp.ones(Z.shape[0]) if self.weights is None
                   else jnp.asarray(self.weights, dtype=jnp.float64))
        return DirectData(
            Z, *(jnp.asarray(a, dtype=jnp.float64) for a in (self.U, self.m0, self.S0)),
            weights=weights, barrier_weight=float(self.barrier_weight),
            valid=None if self.valid is None else jnp.asarray(self.valid, dtype=bool),
        )


@dataclass(frozen=True)
class DirectLossSettings:
    """The static settings of the Direct objective (hashable: a static argument of the
    compiled objective, each distinct value a compilation of its own).

    Attributes:
        snr_limit, snr_power: the barrier's constants (:func:`snr_barrier`; 2000 and 30, as
            the authors' code).
        angle_inputs: state indices whose sine and cosine the kernel sees in place of the
            angle (:func:`direct_model`).
    """

    snr_limit: float = 2000.0
    snr_power: float = 30.0
    angle_inputs: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "angle_inputs", tuple(int(i) for i in self.angle_inputs))


def direct_loss(
    params: DirectParams,
    pseudo_inputs: jax.Array,
    data: DirectData,
    settings: DirectLossSettings = DirectLossSettings(),
) -> jax.Array:
    """The Direct objective, a scalar: the weighted forward-filter NLL plus the SNR barrier,

    ``L(theta) = sum_r w_r NLL(z^r_{1:T} | u^r, theta, m0, S0) + lambda * barrier(theta)``

    with ``w = data.weights`` (None: all 1), ``lambda = data.barrier_weight`` and the NLL of
    :func:`~algorithms.core.direct.direct_nll_batch` (the delivered frames ``data.valid``
    only). ``pseudo_inputs (Nbar, d)`` are the pseudo-data GP's (:func:`direct_model`, with
    ``settings.angle_inputs``); the barrier is :func:`snr_barrier` with ``settings``' constants.
    """
    Seps, Sw = noise_covariances(params)
    model = direct_model(params, pseudo_inputs, settings.angle_inputs)
    nll = direct_nll_batch(model, data.Z, data.U, data.m0, data.S0, Sw, Seps, data.weights,
                           valid=data.valid)
    return nll + data.barrier_weight * snr_barrier(params, settings.snr_limit,
                                                   settings.snr_power)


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
