"""Initialisation of the Direct method's training: the authors' one, or a warm start.

The authors' initialisation (``docs/direct-method.md``): an autoregressive FITC GP
``(z_t, u_t) -> z_{t+1}`` trained by :func:`algorithms.core.train.train_gp` on the absolute next
observation with the fixed difference-form linear mean ``phi = [I_D, 0]``, ``b = 0`` (the same
model as PILCO's zero-mean GP on differences). Its inducing inputs become ``Xbar``, its
predictive means there the pseudo-targets (giving ``beta``), its noise variance is split
equally between observation and process noise, and ``log sigma_bar = log s - log 300``. The
noise split is FITC's effective noise, not its ``sigma_a^2`` alone, which on noisy cartpole data
comes out far below the camera noise (:func:`fitc_effective_noise_var`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import jax
import jax.numpy as jnp
import numpy as np

from algorithms.core.direct_config import DirectConfig
from algorithms.core.direct_params import (
    DirectData,
    DirectParams,
    params_from_model,
    with_pseudo_residuals,
)
from algorithms.core.gp import GPModel, fitc_terms, gp_kernel_mean, gp_predict
from algorithms.core.train import GPTrainConfig, TrainReport, train_gp
from algorithms.core.trig import kernel_inputs


@dataclass(frozen=True)
class DirectWarmStart:
    """A warm start of :func:`train_direct` from an earlier fit (e.g. the previous episode's).

    The earlier length-scales, signal, pseudo-noise, linear mean and both learnt noises are
    kept. The pseudo-targets are the earlier model's predictive means at the pseudo-inputs,
    which are the earlier ones, or with ``refresh_pseudo_inputs`` the inducing inputs of an
    autoregressive FITC GP on all the data (so that they cover the regions new data reached).

    Attributes: params (:class:`DirectParams`), model (its :class:`GPModel`),
        refresh_pseudo_inputs (bool, static).
    """

    params: DirectParams
    model: GPModel
    refresh_pseudo_inputs: bool = True


@dataclass(frozen=True)
class DirectStart:
    """Where :func:`train_direct` starts from, and how it pads its data.

    Attributes:
        seed: seed of the AR GP fit (inducing-input selection and restarts).
        warm_start: a :class:`DirectWarmStart` from an earlier fit, in place of the authors'
            initialisation (None: that one, from the AR GP).
        prior_mean: ``(D, d)`` the AR GP's fixed linear mean ``phi`` and so the Direct
            method's starting one (None: :func:`identity_mean`; e.g. with Euler terms
            ``position += dt * velocity``).
        pad_to: pad the data to this many trajectories (weight 0), and the AR fit's data to as
            many transitions, so that trainings on growing data share compiled programs (None:
            the data's own number of trajectories).
    """

    seed: int = 0
    warm_start: DirectWarmStart | None = None
    prior_mean: np.ndarray | None = None
    pad_to: int | None = None


def autoregressive_data(Z: np.ndarray, U: np.ndarray, valid: np.ndarray | None = None
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Pairs ``([z_t, u_t], z_{t+1})`` of all trajectories ``Z (R, T, D)``, ``U (R, T-1, F)``.

    ``valid (R, T)`` bool: the delivered frames of a camera that loses frames; only the pairs
    whose two frames were delivered are kept (a lost frame holds an older reading, which is
    not the state it stands for). Returns: ``X (n, D+F)``, ``Y (n, D)``, ``n = R(T-1)``
    without flags.
    """
    R, T, D = Z.shape
    X = np.concatenate([Z[:, :-1], U], axis=2).reshape(R * (T - 1), -1)
    Y = Z[:, 1:].reshape(R * (T - 1), D)
    if valid is None:
        return X, Y
    kept = (np.asarray(valid)[:, :-1] & np.asarray(valid)[:, 1:]).reshape(R * (T - 1))
    return X[kept], Y[kept]


def delivered_inducing(count: int, num_inducing: int) -> int:
    """The inducing inputs of an autoregressive FITC fit on ``count`` transitions:
    ``num_inducing``, or ``count`` when fewer (the inducing inputs start at data points; as
    pilco-matlab's ``trainGP``, which goes sparse only once ``N`` exceeds them). So the first
    fits of a run with more pseudo-inputs than its first episodes' transitions use every
    transition, and later fresh fits the configured number. With the flags of a camera that
    loses frames a transition needs both frames delivered, so an episode of ``T`` steps at a
    loss probability ``P`` gives about ``T (1 - P)^2``: at the defaults (one random episode
    of 60 steps, 50 inducing inputs) the first fit of a ``dropout:0.2`` run has about 39.
    Fewer than 2 transitions: ``ValueError``."""
    if count < 2:
        raise ValueError(f"only {count} transitions between delivered frames (the camera lost "
                         "the others' frames): learn from more episodes (random_episodes)")
    return min(count, num_inducing)


def fit_autoregressive_gp(X, Y, config: GPTrainConfig, phi, angle_inputs=(), seed: int = 0,
                          pad_to: int | None = None) -> tuple[GPModel, TrainReport]:
    """The autoregressive GP ``X = [z_t, u_t] -> Y = z_{t+1}`` with the fixed linear mean
    ``phi (D, d)`` (:func:`~algorithms.core.train.train_gp`).

    With ``angle_inputs`` the kernel runs on :func:`~algorithms.core.trig.kernel_inputs` of
    ``X`` and is trained on ``Y`` less the linear mean, which stays on ``X``
    (:class:`GPModel`).
    """
    X, Y, phi = (np.asarray(a, dtype=np.float64) for a in (X, Y, phi))
    zero = np.zeros(Y.shape[1])
    if not len(angle_inputs):
        return train_gp(X, Y, config, phi=phi, b=zero, seed=seed, pad_to=pad_to)
    features = np.asarray(kernel_inputs(jnp.asarray(X), Y.shape[1], tuple(angle_inputs)))
    model, report = train_gp(features, Y - X @ phi.T, config, seed=seed, pad_to=pad_to)
    return replace(model, phi=jnp.asarray(phi), b=jnp.asarray(zero),
                   angle_inputs=tuple(int(i) for i in angle_inputs)), report


def identity_mean(D: int, d: int) -> np.ndarray:
    """``(D, d)`` linear mean ``x_{t+1} = x_t``: PILCO's difference targets."""
    return np.hstack([np.eye(D), np.zeros((D, d - D))])


def default_prior(Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Default prior on ``x_1``: ``N(mean_r z_1, I)`` (the authors' code's ``N(0, I)``, centred
    on the data)."""
    return Z[:, 0].mean(axis=0), np.eye(Z.shape[2])


def fitc_effective_noise_var(model: GPModel, X) -> np.ndarray:
    """``(E,)`` mean FITC noise ``mean_i diag(K_ff - Q_ff)_i + sigma_a^2`` at inputs ``X (n, d)``.

    FITC's likelihood treats ``Lambda_F = diag(K_ff - Q_ff) + sigma^2 I`` as the noise. On noisy
    cartpole data the trained ``sigma_a^2`` alone is often far below the observation noise (the
    heteroscedastic ``diag(K_ff - Q_ff)`` absorbs it), so the Direct initialisation splits this
    effective noise variance, not ``sigma_a^2``. ``X`` are the model's inputs ``[x; u]`` (for
    a model with angle inputs, mapped to its kernel inputs here).
    """
    X = kernel_inputs(jnp.asarray(X, dtype=jnp.float64), model.num_outputs, model.angle_inputs)
    return np.asarray(_fitc_effective_noise_var(model, X), dtype=np.float64)


@jax.jit
def _fitc_effective_noise_var(model: GPModel, X: jax.Array) -> jax.Array:
    # One compiled program: op by op, its many small compilations slowed a cold initialisation.
    def one_output(ell, sf2, sn2):
        zero = jnp.zeros(X.shape[0])
        return jnp.mean(fitc_terms(X, model.inputs, ell, sf2, sn2, zero).lam)

    return jax.vmap(one_output)(model.lengthscales, model.signal_var, model.noise_var)


def _initial_params(data: DirectData, config: DirectConfig, start: DirectStart
                    ) -> tuple[DirectParams, jax.Array, GPModel | None]:
    """Initial parameters, pseudo-inputs ``(Nbar, d)`` and the AR GP (None for a warm start that
    keeps its pseudo-inputs): the authors' initialisation, or ``start.warm_start``
    (:class:`DirectWarmStart`).

    The authors' initialisation (module docstring) splits the AR GP's effective noise variance
    :func:`fitc_effective_noise_var` equally: ``sigma_eps_a^2 = sigma_w_a^2 = sigma_AR,a^2 / 2``.
    ``data.valid (R, T)``: the delivered frames; the AR GP sees only the transitions between
    delivered frames (:func:`autoregressive_data`), padded to ``start.pad_to (T - 1)`` points.
    """
    warm = start.warm_start
    ar_model = None
    if warm is None or warm.refresh_pseudo_inputs:
        ar_model = _autoregressive_start(data, config, start)
    if warm is not None:
        inputs = jnp.asarray(ar_model.inputs if ar_model is not None else warm.model.inputs)
        params = _warm_started(warm, inputs, config)
        return _with_known_obs_noise(params, config), inputs, ar_model
    X = autoregressive_data(data.Z, data.U, data.valid)[0]
    half_noise = 0.5 * fitc_effective_noise_var(ar_model, X)  # sigma_AR^2 / 2 each
    params = params_from_model(ar_model, half_noise, half_noise, config.pseudo_noise_ratio)
    return _with_known_obs_noise(params, config), jnp.asarray(ar_model.inputs), ar_model


def _autoregressive_start(data: DirectData, config: DirectConfig, start: DirectStart
                          ) -> GPModel:
    """The initialisation's AR GP ``[z_t, u_t] -> z_{t+1}`` (:func:`fit_autoregressive_gp`) on
    the transitions between delivered frames of ``data``, with the fixed linear mean
    ``start.prior_mean (D, d)`` (default :func:`identity_mean`), seed ``start.seed``, and, for
    FITC, at most ``config.ar_config.num_inducing`` inducing inputs
    (:func:`delivered_inducing`) and the data padded to ``start.pad_to (T - 1)`` points."""
    Z, U = data.Z, data.U
    D, d = Z.shape[2], Z.shape[2] + U.shape[2]
    X, Y = autoregressive_data(Z, U, data.valid)
    ar_config = config.ar_config
    if ar_config.kind == "fitc":
        ar_config = replace(ar_config, num_inducing=delivered_inducing(
            X.shape[0], ar_config.num_inducing))
    phi = identity_mean(D, d) if start.prior_mean is None else np.asarray(start.prior_mean, float)
    if phi.shape != (D, d):
        raise ValueError(f"prior_mean must be ({D}, {d}), got {phi.shape}")
    pad_to = None if start.pad_to is None else start.pad_to * (Z.shape[1] - 1)
    ar_model, _ = fit_autoregressive_gp(
        X, Y, ar_config, phi, config.angle_inputs, seed=start.seed,
        pad_to=pad_to if ar_config.kind == "fitc" else None)
    return ar_model


def _with_known_obs_noise(params: DirectParams, config: DirectConfig) -> DirectParams:
    """``params`` with the observation noise ``config.obs_noise_std`` where it is known."""
    if config.obs_noise_std is None:
        return params
    known = np.asarray(config.obs_noise_std, dtype=np.float64)
    if known.shape != np.shape(params.log_obs_noise_std):
        raise ValueError(f"obs_noise_std has {known.size} entries for "
                         f"{np.size(params.log_obs_noise_std)} observed states")
    return replace(params, log_obs_noise_std=jnp.log(jnp.asarray(known)))


def _warm_started(warm: DirectWarmStart, inputs: jax.Array, config: DirectConfig
                  ) -> DirectParams:
    """``warm.params`` with the pseudo-targets ``warm.model``'s means at ``inputs``."""
    params = warm.params
    if inputs.shape != jnp.shape(warm.model.inputs) or inputs.shape[0] != params.beta.shape[1]:
        raise ValueError("the warm start has another number of pseudo-inputs than this "
                         f"training ({inputs.shape} against {jnp.shape(warm.model.inputs)})")
    if warm.model.angle_inputs != config.angle_inputs:
        raise ValueError(f"the warm start has angle inputs {warm.model.angle_inputs}, this "
                         f"training {config.angle_inputs}")
    if warm.model.angle_inputs:  # inputs are kernel inputs: the residual is the kernel part
        return with_pseudo_residuals(params, gp_kernel_mean(warm.model, inputs).T, inputs)
    targets, _ = gp_predict(warm.model, inputs)  # (Nbar, E)
    residuals = (targets - inputs @ jnp.asarray(params.phi).T - jnp.asarray(params.b)).T
    return with_pseudo_residuals(params, residuals, inputs)
