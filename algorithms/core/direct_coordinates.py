"""The coordinates in which L-BFGS-B optimises the Direct objective, and its compiled
value-and-gradient there (``docs/direct-method.md``, "Optimiser coordinates").

Two invertible linear changes of variables, which leave the objective and its minimisers
unchanged but condition the problem far better:

* the pseudo-residuals ``r_a = (Kbar_a + sigma_bar_a^2 I) beta_a = ybar_a - Xbar phi_a - b_a``
  (:func:`~algorithms.core.direct_params.pseudo_residuals`) in place of ``beta``, recovered by a
  Cholesky solve: with ``beta`` free, every change of a length-scale or of ``s`` also moves the
  function through the large, cancelling entries of ``(Kbar + sigma_bar^2 I)^{-1} r``;
* units (:func:`coordinate_scales`): ``r_a`` and ``b_a`` in units of the initial noise std
  ``sigma_a``, ``phi_aj`` in ``sigma_a / rms(x_j)``, because L-BFGS-B starts from a multiple of
  the identity as its Hessian and the curvature otherwise spans orders of magnitude.
"""

from __future__ import annotations

from dataclasses import fields

import jax
import jax.numpy as jnp
import numpy as np

from algorithms.core.direct_config import DirectConfig
from algorithms.core.direct_init import DirectWarmStart, autoregressive_data, delivered_inducing
from algorithms.core.direct_params import (
    DirectData,
    DirectLossSettings,
    DirectParams,
    direct_loss,
    pseudo_residuals,
    with_pseudo_residuals,
)

_LINEAR_MEAN_FIELDS = ("phi", "b")


def coordinate_scales(params: DirectParams, Z, U, config: DirectConfig, valid=None) -> dict:
    """Units of the optimiser's coordinates (module docstring), numpy arrays keyed like them.

    ``sigma_a = sqrt(sigma_eps_a^2 + sigma_w_a^2)`` of ``params`` (at the initialisation: the
    AR GP's noise) is the unit of ``pseudo_residuals_a`` and ``b_a``, ``sigma_a / rms(x_j)`` that
    of ``phi_aj`` (``x = [z_t, u_t]``, root mean square over the data: with the delivered-frame
    flags ``valid (R, T)``, over the transitions between delivered frames); 1 for the
    logarithms. In these units the curvature of the objective is of the same order in every
    coordinate.
    """
    noise = np.sqrt(np.exp(2.0 * np.asarray(params.log_obs_noise_std))
                    + np.exp(2.0 * np.asarray(params.log_process_noise_std)))
    X, _ = autoregressive_data(np.asarray(Z), np.asarray(U), valid)
    rms = np.sqrt(np.mean(X**2, axis=0))
    rms = np.where(rms > 0, rms, 1.0)
    scales = {
        f.name: np.ones_like(np.asarray(getattr(params, f.name), dtype=np.float64))
        for f in fields(DirectParams) if f.name != "beta"
    }
    scales["pseudo_residuals"] = np.repeat(noise[:, None], params.beta.shape[1], axis=1)
    scales["b"] = noise
    scales["phi"] = noise[:, None] / rms[None, :]
    if not config.learn_linear_mean:
        del scales["b"], scales["phi"]
    if config.obs_noise_std is not None:
        del scales["log_obs_noise_std"]
    return scales


def _training_coordinates(
    params: DirectParams, pseudo_inputs: jax.Array, config: DirectConfig,
    scales: dict | None = None,
) -> tuple[dict, dict]:
    """The optimiser's coordinates ``free`` and the ``fixed`` values of ``params``.

    ``beta`` is replaced by the pseudo-residuals ``r_a`` (module docstring); ``phi, b`` are free
    with ``config.learn_linear_mean``, the observation noise unless ``config.obs_noise_std``
    holds it; the pseudo-inputs are fixed.
    Free values are divided by their ``scales`` (:func:`coordinate_scales`; None: units of 1),
    which ``fixed["coordinate_scales"]`` keeps.
    """
    free_names = [
        f.name
        for f in fields(DirectParams)
        if f.name != "beta" and (config.learn_linear_mean or f.name not in _LINEAR_MEAN_FIELDS)
        and not (f.name == "log_obs_noise_std" and config.obs_noise_std is not None)
    ]
    free = {name: getattr(params, name) for name in free_names}
    free["pseudo_residuals"] = pseudo_residuals(params, pseudo_inputs)
    fixed = {
        f.name: getattr(params, f.name)
        for f in fields(DirectParams)
        if f.name not in free_names and f.name != "beta"
    }
    fixed["pseudo_inputs"] = jnp.asarray(pseudo_inputs)
    if scales is None:
        scales = {name: np.ones(np.shape(value)) for name, value in free.items()}
    if set(scales) != set(free):
        raise ValueError(f"scales for {sorted(scales)}, coordinates {sorted(free)}")
    fixed["coordinate_scales"] = {name: jnp.asarray(scales[name]) for name in free}
    if "phi" in free and config.held_mean_columns:
        columns = np.asarray(config.held_mean_columns)
        if columns.max() >= params.phi.shape[1]:
            raise ValueError(f"held_mean_columns {config.held_mean_columns} outside the "
                             f"{params.phi.shape[1]} inputs of the linear mean")
        held = np.zeros(np.shape(params.phi))
        held[:, columns] = 1.0
        fixed["held_phi"] = {"mask": jnp.asarray(held), "values": jnp.asarray(params.phi)}
    if config.shared_lengthscales:
        free["log_lengthscales"], fixed["shared_lengthscales"] = _shared_lengthscales(
            free["log_lengthscales"], config.shared_lengthscales)
    free = {name: value / fixed["coordinate_scales"][name] for name, value in free.items()}
    return free, fixed


def _shared_lengthscales(log_lengthscales, pairs) -> tuple[jax.Array, jax.Array]:
    """The start of length-scales that share pairs of columns (``DirectConfig.
    shared_lengthscales``): each pair at the mean of its two logarithms; and the ``(k, k)``
    matrix ``A`` with ``log_ell @ A`` the length-scales used, in which the second column of each
    pair copies the first (so the second's coordinate has no effect and a zero gradient). A
    matrix of zeros and ones rather than indices, since every ``fixed`` value travels as a
    float array (the worker pipes)."""
    log_ell = jnp.asarray(log_lengthscales)
    k = log_ell.shape[1]
    first, second = (np.array(column) for column in zip(*pairs, strict=True))
    if max(first.max(), second.max()) >= k:
        raise ValueError(f"shared_lengthscales {pairs} outside the {k} kernel inputs")
    mean = 0.5 * (log_ell[:, first] + log_ell[:, second])
    log_ell = log_ell.at[:, first].set(mean).at[:, second].set(mean)
    copy = np.eye(k)
    copy[second, second] = 0.0
    copy[first, second] = 1.0
    return log_ell, jnp.asarray(copy)


def _split_coordinates(free: dict, fixed: dict) -> tuple[DirectParams, jax.Array]:
    """:class:`DirectParams` and pseudo-inputs from the optimiser's coordinates ``free`` (with
    ``pseudo_residuals`` in place of ``beta``, in units of ``fixed["coordinate_scales"]``) and
    the ``fixed`` values."""
    values = dict(fixed)
    scales = values.pop("coordinate_scales")
    held = values.pop("held_phi", None)
    shared = values.pop("shared_lengthscales", None)
    values.update({name: value * scales[name] for name, value in free.items()})
    if shared is not None:  # DirectConfig.shared_lengthscales: one value per pair
        values["log_lengthscales"] = values["log_lengthscales"] @ shared
    if held is not None:  # DirectConfig.held_mean_columns: those entries keep their start
        values["phi"] = held["mask"] * held["values"] + (1.0 - held["mask"]) * values["phi"]
    inputs = values.pop("pseudo_inputs")
    residuals = values.pop("pseudo_residuals")
    params = DirectParams(beta=jnp.zeros_like(residuals), **values)
    return with_pseudo_residuals(params, residuals, inputs), inputs


def _coordinate_loss(free: dict, fixed: dict, data: DirectData,
                     settings: DirectLossSettings) -> jax.Array:
    """:func:`~algorithms.core.direct_params.direct_loss` at the optimiser's coordinates
    ``free`` (``fixed`` the rest; :func:`_split_coordinates`)."""
    params, inputs = _split_coordinates(free, fixed)
    return direct_loss(params, inputs, data, settings)


# One module-level jitted function: calls with the same shapes and the same free/fixed split
# (restarts, repeated trainings on same-sized data, the worker processes) reuse one compilation.
# Its data are to be DirectData.as_arrays() (one traced form), its settings passed by keyword.
_loss_and_gradient = jax.jit(jax.value_and_grad(_coordinate_loss), static_argnames=("settings",))


def compile_count() -> int:
    """Compiled versions of the Direct objective in this process (one per data shape)."""
    return int(_loss_and_gradient._cache_size())


def _template_coordinates(data: DirectData, config: DirectConfig,
                          warm_start: DirectWarmStart | None = None) -> tuple[dict, dict]:
    """Placeholder optimiser coordinates ``(free, fixed)`` (numpy dicts) of the shapes
    :func:`train_direct` will optimise on ``data``, for compiling before the initialisation has
    run: as many pseudo-inputs as the warm start's model, or else as the AR GP will have (few
    transitions, or few delivered frames ``data.valid``, can leave fewer than
    ``config.ar_config.num_inducing``: ``direct_init.delivered_inducing``)."""
    Z, U = data.Z, data.U
    D, d = Z.shape[2], Z.shape[2] + U.shape[2]
    d_kernel = d + len(config.angle_inputs)
    if warm_start is not None:
        num_pseudo = warm_start.model.inputs.shape[0]
    else:
        num_pseudo = config.ar_config.num_inducing
        if config.ar_config.kind == "fitc":
            count = autoregressive_data(Z, U, data.valid)[0].shape[0]
            num_pseudo = delivered_inducing(count, num_pseudo)
    params = DirectParams(
        beta=jnp.zeros((D, num_pseudo)), log_lengthscales=jnp.zeros((D, d_kernel)),
        log_signal_std=jnp.zeros(D), log_pseudo_noise_std=jnp.zeros(D), phi=jnp.zeros((D, d)),
        b=jnp.zeros(D), log_obs_noise_std=jnp.zeros(D), log_process_noise_std=jnp.zeros(D),
    )
    free, fixed = _training_coordinates(params, jnp.zeros((num_pseudo, d_kernel)), config)
    return _as_numpy(free), _as_numpy(fixed)


def _as_numpy(arrays: dict) -> dict:
    """A (nested) dict of coordinates as float64 numpy arrays, for the worker pipes."""
    return jax.tree_util.tree_map(lambda value: np.asarray(value, dtype=np.float64), arrays)


def direct_loss_and_gradient(
    params: DirectParams,
    pseudo_inputs,
    data: DirectData,
    config: DirectConfig | None = None,
) -> tuple[jax.Array, dict]:
    """The Direct objective and its gradient in the coordinates :func:`train_direct` optimises.

    The same compiled function as the training (shared across calls with equal shapes).
    Args: as :func:`~algorithms.core.direct_params.direct_loss`, the settings those of
    ``config`` (default :class:`DirectConfig`); ``data.weights`` None counts every trajectory
    once, as the training does. Returns: the loss and the gradient as a dict of arrays keyed
    by coordinate (``pseudo_residuals`` in place of ``beta``), in the coordinates' own units
    (:func:`train_direct` also divides them by :func:`coordinate_scales`).
    """
    config = DirectConfig() if config is None else config
    free, fixed = _training_coordinates(params, pseudo_inputs, config)
    return _loss_and_gradient(free, fixed, data.as_arrays(), settings=config.loss_settings)
