"""One logged episode as numpy arrays: what the MCAP logs hold and replay/render consume."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from algorithms.problem import STATE_NAMES

STATE_DIM = len(STATE_NAMES)


@dataclass
class Episode:
    """A logged episode of ``T`` control steps: the states ``x_0 .. x_T`` and the actions
    ``u_0 .. u_{T-1}`` between them (state order ``[x_c, theta, xdot_c, thetadot]``).

    Attributes:
        time_ns: ``(T+1,)`` int64, simulated time of each state in nanoseconds.
        latent_state: ``(T+1, 4)`` noise-free states ``x_t``.
        observation: ``(T+1, 4)`` camera observations ``z_t = x_t + eps_t``.
        action: ``(T, F)`` force applied from ``t`` to ``t+1`` (N), after clipping.
        cost: ``(T+1,)`` saturating cost ``c(x_t)``.
        belief_mean: ``(T+1, 4)`` filter means ``m_{t|t}``, or ``None`` when no filter ran.
        belief_cov: ``(T+1, 4, 4)`` filter covariances ``V_{t|t}``, or ``None``.
        frame_valid: ``(T+1,)`` bool, whether the camera delivered each frame (False: lost,
            the observation repeats the last delivered one), or ``None`` for a camera that
            loses no frames (``harness.simulation.cameras``).
        episode_index: index of the episode inside its run.
        metadata: run configuration (strings), as stored in the MCAP metadata record.
        mjcf: the MJCF text of the simulated model (the log's attachment), or ``""``.
    """

    time_ns: np.ndarray
    latent_state: np.ndarray
    observation: np.ndarray
    action: np.ndarray
    cost: np.ndarray
    belief_mean: np.ndarray | None = None
    belief_cov: np.ndarray | None = None
    frame_valid: np.ndarray | None = None
    episode_index: int = 0
    metadata: dict[str, Any] = field(default_factory=dict)
    mjcf: str = ""

    def __post_init__(self) -> None:
        states = len(self.time_ns)
        if states < 2:
            raise ValueError(f"an Episode needs at least 2 states (one step), got {states}")
        expected = {
            "latent_state": (states, STATE_DIM),
            "observation": (states, STATE_DIM),
            "cost": (states,),
        }
        for name, shape in expected.items():
            value = np.asarray(getattr(self, name))
            if value.shape != shape:
                raise ValueError(f"Episode.{name} has shape {value.shape}, expected {shape}")
        action = np.asarray(self.action)
        if action.ndim != 2 or action.shape[0] != states - 1:
            raise ValueError(f"Episode.action has shape {action.shape}, expected "
                             f"({states - 1}, F): one action between each two states")
        if (self.belief_mean is None) != (self.belief_cov is None):
            raise ValueError("Episode.belief_mean and belief_cov must be given together")
        if self.belief_mean is not None:
            if np.shape(self.belief_mean) != (states, STATE_DIM):
                raise ValueError(f"Episode.belief_mean has shape {np.shape(self.belief_mean)}")
            if np.shape(self.belief_cov) != (states, STATE_DIM, STATE_DIM):
                raise ValueError(f"Episode.belief_cov has shape {np.shape(self.belief_cov)}")

        if self.frame_valid is not None:
            valid = np.asarray(self.frame_valid)
            if valid.shape != (states,) or valid.dtype != bool:
                raise ValueError(f"Episode.frame_valid must be a ({states},) bool array, got "
                                 f"{valid.dtype} of shape {valid.shape}")

    @property
    def num_steps(self) -> int:
        """Control steps ``T`` (actions)."""
        return len(self.time_ns) - 1

    @property
    def num_states(self) -> int:
        """States ``T + 1`` (rows of the state, observation and cost arrays)."""
        return len(self.time_ns)

    @property
    def has_belief(self) -> bool:
        return self.belief_mean is not None
