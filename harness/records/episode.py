"""One logged episode as numpy arrays: what the MCAP logs hold and replay/render consume."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Episode:
    """A logged episode of ``T`` control steps (state order ``[x_c, theta, xdot_c, thetadot]``).

    Attributes:
        time_ns: ``(T,)`` int64, simulated time of each step in nanoseconds.
        latent_state: ``(T, 4)`` noise-free state ``x_t``.
        observation: ``(T, 4)`` camera observation ``z_t = x_t + eps_t``.
        action: ``(T, 1)`` force applied from ``t`` to ``t+1`` (N), after clipping.
        cost: ``(T,)`` saturating cost of ``x_t``.
        belief_mean: ``(T, 4)`` filter mean ``m_{t|t}`` or ``None`` when no algorithm filtered.
        belief_cov: ``(T, 4, 4)`` filter covariance ``V_{t|t}`` or ``None``.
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
    episode_index: int = 0
    metadata: dict[str, Any] = field(default_factory=dict)
    mjcf: str = ""

    def __post_init__(self) -> None:
        steps = len(self.time_ns)
        expected = {
            "latent_state": (steps, 4),
            "observation": (steps, 4),
            "cost": (steps,),
        }
        for name, shape in expected.items():
            value = np.asarray(getattr(self, name))
            if value.shape != shape:
                raise ValueError(f"Episode.{name} has shape {value.shape}, expected {shape}")
        action = np.asarray(self.action)
        if action.ndim != 2 or action.shape[0] != steps:
            raise ValueError(f"Episode.action has shape {action.shape}, expected ({steps}, F)")
        if (self.belief_mean is None) != (self.belief_cov is None):
            raise ValueError("Episode.belief_mean and belief_cov must be given together")
        if self.belief_mean is not None:
            if np.shape(self.belief_mean) != (steps, 4):
                raise ValueError(f"Episode.belief_mean has shape {np.shape(self.belief_mean)}")
            if np.shape(self.belief_cov) != (steps, 4, 4):
                raise ValueError(f"Episode.belief_cov has shape {np.shape(self.belief_cov)}")

    @property
    def num_steps(self) -> int:
        return len(self.time_ns)

    @property
    def has_belief(self) -> bool:
        return self.belief_mean is not None
