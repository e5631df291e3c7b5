"""Calibrating a learnt model's process noise by its open-loop predictions of the data.

The Direct method fits the process noise ``Sigma_w`` by the one-step likelihood of the noisy
observations. Under heavy velocity noise that likelihood cannot tell a model's error in the
velocities from camera noise: a fit can be 4-12 sd wrong per step in the true velocities and
still prefer a ``Sigma_w`` near zero (``docs/findings.md``, 2026-12-22 fifth session), and a
policy optimised under such a confident model fails on the plant. The positions are observed
far more precisely, and a velocity error shows in them after a few steps: an open-loop
prediction ``k`` steps ahead from the filtered belief at ``t`` (the actions applied, no
observation on the way),

    x_{t+k} ~ N(m_k, V_k),   (m_0, V_0) = the filter's belief at t,
    (m_{j+1}, V_{j+1}) = moments of f([x_j; u_{t+j}]) + N(0, Sigma_w),

predicts the observation ``z_{t+k}`` as ``N(m_k, V_k + Sigma_eps)``. For a calibrated model
the normalised squared error of each position ``p``,

    e = (z_{t+k, p} - m_{k, p})^2 / (V_{k, pp} + Sigma_eps, pp),

has mean 1 over the starts ``t`` and steps ``k = 1..H``. :func:`calibrated_process_noise`
adds process noise ``s_p^2`` to the velocity of each position-velocity pair (none where the
mean is already at most 1) and chooses ``s_p`` by bisection in ``log s_p`` so that the mean
is 1, pair by pair, twice over (the pairs are coupled through the dynamics). It uses only the
observations, the actions and the model. Written here because no library calibrates a
moment-matched GP's multi-step predictive variance.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from algorithms.core.belief import filter_predict, filter_update
from algorithms.core.gp import GPModel


@dataclass(frozen=True)
class CalibrationConfig:
    """How the process noise is calibrated.

    Attributes:
        horizon: open-loop steps ``H`` predicted from each start.
        stride: steps between consecutive starts of a trajectory.
        rounds: passes over the position-velocity pairs.
        bisections: halvings of the ``log s`` bracket per pair and pass.
        bracket: ``(low, high)`` of ``s`` in each velocity's units per step.
    """

    horizon: int = 10
    stride: int = 5
    rounds: int = 2
    bisections: int = 24
    bracket: tuple[float, float] = (1e-4, 10.0)

    def __post_init__(self) -> None:
        for name in ("horizon", "stride", "rounds", "bisections"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
            object.__setattr__(self, name, int(value))
        low, high = self.bracket
        if not 0 < low < high:
            raise ValueError(f"bracket must be 0 < low < high, got {self.bracket!r}")


@dataclass(frozen=True)
class Episodes:
    """The data a calibration judges a model on.

    Attributes:
        observations: ``(R, T+1, D)`` the camera's readings. actions: ``(R, T, F)``.
        m0, S0: ``(D,)``, ``(D, D)`` the prior on the first state.
        valid: ``(R, T+1)`` bool, the delivered frames (None: all); a lost frame is
            predicted through and its errors are left out.
    """

    observations: np.ndarray
    actions: np.ndarray
    m0: np.ndarray
    S0: np.ndarray
    valid: np.ndarray | None = None


def open_loop_errors(model: GPModel, Seps, Sw, episodes: Episodes,
                     config: CalibrationConfig) -> jax.Array:
    """Normalised squared errors (module docstring) of every observed dimension.

    Args:
        model: the dynamics GP on ``[x; u]``. Seps, Sw: ``(D, D)`` camera and process noise.
        episodes: the observations, actions and prior (:class:`Episodes`).
        config: horizon and stride of the starts.
    Returns: ``(R, starts, H, D)`` errors, NaN where the frame was lost.
    """
    Z = jnp.asarray(episodes.observations, jnp.float64)
    U = jnp.asarray(episodes.actions, jnp.float64)
    valid = (jnp.ones(Z.shape[:2], bool) if episodes.valid is None
             else jnp.asarray(episodes.valid, bool))
    starts = np.arange(0, Z.shape[1] - config.horizon, config.stride)
    if starts.size == 0:
        raise ValueError(f"trajectories of {Z.shape[1]} frames are too short for open-loop "
                         f"predictions of {config.horizon} steps")
    return _errors(model, Z, U, valid, jnp.asarray(episodes.m0), jnp.asarray(episodes.S0),
                   jnp.asarray(Seps), jnp.asarray(Sw), jnp.asarray(starts), config.horizon)


@partial(jax.jit, static_argnums=(9,))
def _errors(model, Z, U, valid, m0, S0, Seps, Sw, starts, horizon):
    def one(z, u, ok):
        means, covs = _filtered(model, z, u, ok, m0, S0, Seps, Sw)

        def from_start(t):
            actions = jax.lax.dynamic_slice_in_dim(u, t, horizon)
            targets = jax.lax.dynamic_slice_in_dim(z, t + 1, horizon)
            seen = jax.lax.dynamic_slice_in_dim(ok, t + 1, horizon)

            def step(belief, action):
                m, V = filter_predict(model, *belief, action, Sw)
                return (m, V), (m, jnp.diag(V))

            _, (m, var) = jax.lax.scan(step, (means[t], covs[t]), actions)
            error = (targets - m) ** 2 / (var + jnp.diag(Seps))
            return jnp.where(seen[:, None], error, jnp.nan)

        return jax.vmap(from_start)(starts)

    return jax.vmap(one)(Z, U, valid)


def _filtered(model, z, u, ok, m0, S0, Seps, Sw):
    """The filter's beliefs ``m_{t|t}, V_{t|t}`` ``(T+1, D)``, ``(T+1, D, D)`` of one
    trajectory (a lost frame: the prediction alone)."""
    def step(prior, inputs):
        z_t, u_t, ok_t = inputs
        m, V = prior
        m_post, V_post = filter_update(m, V, z_t, Seps)
        m_post, V_post = jnp.where(ok_t, m_post, m), jnp.where(ok_t, V_post, V)
        return filter_predict(model, m_post, V_post, u_t, Sw), (m_post, V_post)

    last_u = jnp.zeros_like(u[:1])  # the last frame's prediction is not used
    _, (means, covs) = jax.lax.scan(step, (m0, S0), (z, jnp.concatenate([u, last_u]), ok))
    return means, covs


def mean_position_errors(model: GPModel, Seps, Sw, episodes: Episodes,
                         pairs: tuple[tuple[int, int], ...], config: CalibrationConfig
                         ) -> np.ndarray:
    """The mean normalised squared error of each pair's position ``(len(pairs),)``."""
    errors = np.asarray(open_loop_errors(model, Seps, Sw, episodes, config))
    return np.array([np.nanmean(errors[..., position]) for position, _ in pairs])


def calibrated_process_noise(model: GPModel, Seps, Sw, episodes: Episodes,
                             pairs: tuple[tuple[int, int], ...],
                             config: CalibrationConfig = CalibrationConfig()
                             ) -> tuple[np.ndarray, np.ndarray]:
    """``Sw`` with process noise added to the velocities (module docstring).

    Args: as :func:`open_loop_errors`; pairs: the ``(position, velocity)`` state indices.
    Returns: the calibrated ``(D, D)`` process noise and the added standard deviations
        ``s (len(pairs),)`` (0 where the model was not overconfident).
    """
    Sw = np.asarray(Sw, np.float64)
    added = np.zeros(len(pairs))

    def with_added(values):
        out = Sw.copy()
        for (_, velocity), s in zip(pairs, values, strict=True):
            out[velocity, velocity] += s**2
        return out

    def mean_error(values, index):
        return mean_position_errors(model, Seps, with_added(values), episodes, pairs,
                                    config)[index]

    for _ in range(config.rounds):
        for index in range(len(pairs)):
            trial = added.copy()
            trial[index] = 0.0
            if mean_error(trial, index) <= 1.0:
                added[index] = 0.0
                continue
            low, high = np.log(config.bracket[0]), np.log(config.bracket[1])
            for _ in range(config.bisections):
                middle = 0.5 * (low + high)
                trial[index] = np.exp(middle)
                low, high = (middle, high) if mean_error(trial, index) > 1.0 else (low, middle)
            added[index] = np.exp(0.5 * (low + high))
    return with_added(added), added
