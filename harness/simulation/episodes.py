"""Running controllers on the cartpole: one episode, or many executions stepped together.

A controller is anything with the batched interface below (every ``algorithms`` controller has
it, and so has :class:`UniformRandomController`): ``n`` executions keep their controller states
stacked, and one call per control step computes all ``n`` actions (one vmapped JAX call for the
learnt controllers). Each execution is a real dm_control environment of its own seed (initial
state and camera-noise streams); the MuJoCo model is compiled once and shared.

Arrays follow the project's timeline (:mod:`algorithms.problem`): ``T + 1`` states and costs,
``T`` actions. Beliefs are the controller's filter posterior ``m_{t|t}, V_{t|t}`` after seeing
``z_t``, including ``t = T`` (the last observation updates the filter; its action is unused).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from dm_control.rl import control

from harness.records.episode import Episode
from harness.simulation.cameras import FRAME_VALID_KEY, Camera
from harness.simulation.env import (
    CONTROL_TIMESTEP,
    OBSERVATION_KEY,
    CartpolePhysics,
    NoisyCartpoleTask,
    TaskConfig,
    cartpole_cost_np,
)


class BatchController(Protocol):
    """What :func:`run_executions` needs of a controller."""

    def init_batch(self, n: int) -> Any:
        """The stacked states of ``n`` fresh executions."""

    def step_batch(self, states: Any, observations: np.ndarray, valid: Any = None
                   ) -> tuple[Any, np.ndarray]:
        """``observations (n, D) -> (states, actions (n, F))``; ``valid (n,)`` bool, when
        given, marks the camera frames that arrived (``harness.simulation.cameras``)."""

    def belief_batch(self, states: Any) -> tuple[np.ndarray, np.ndarray] | None:
        """``m_{t|t} (n, D)``, ``V_{t|t} (n, D, D)`` after the last step, or None (no filter)."""


@dataclass
class Executions:
    """``n`` executions of ``T`` control steps.

    Attributes:
        latent_state: ``(n, T+1, D)`` noise-free states. observation: ``(n, T+1, D)``.
        action: ``(n, T, F)`` applied (clipped) forces. cost: ``(n, T+1)`` latent costs.
        belief_mean: ``(n, T+1, D)`` or None. belief_cov: ``(n, T+1, D, D)`` or None.
        frame_valid: ``(n, T+1)`` bool, which camera frames arrived, for a camera that loses
            frames (None otherwise: every frame arrived).
    """

    latent_state: np.ndarray
    observation: np.ndarray
    action: np.ndarray
    cost: np.ndarray
    belief_mean: np.ndarray | None
    belief_cov: np.ndarray | None
    frame_valid: np.ndarray | None = None

    @property
    def count(self) -> int:
        return self.latent_state.shape[0]

    def flag_arrays(self) -> dict[str, np.ndarray]:
        """``{"frame_valid": (n, T+1) bool}`` for a camera that loses frames, else ``{}``:
        the arrays an evaluation file adds so that its executions can be read with the frames
        their controllers saw (files of other cameras stay as before)."""
        return {} if self.frame_valid is None else {"frame_valid": self.frame_valid}

    def episode(self, i: int, episode_index: int = 0, metadata: dict | None = None,
                mjcf: str = "") -> Episode:
        """Execution ``i`` as an :class:`Episode` (for the MCAP logs)."""
        steps = self.action.shape[1]
        return Episode(
            time_ns=np.array([step_time_ns(t) for t in range(steps + 1)], dtype=np.int64),
            latent_state=self.latent_state[i],
            observation=self.observation[i],
            action=self.action[i],
            cost=self.cost[i],
            belief_mean=None if self.belief_mean is None else self.belief_mean[i],
            belief_cov=None if self.belief_cov is None else self.belief_cov[i],
            frame_valid=None if self.frame_valid is None else self.frame_valid[i],
            episode_index=episode_index,
            metadata=dict(metadata or {}),
            mjcf=mjcf,
        )


def step_time_ns(step: int) -> int:
    """Simulated time of control step ``step`` in nanoseconds, ``round(step * dt * 1e9)``."""
    return round(step * CONTROL_TIMESTEP * 1e9)


def make_environments(task: TaskConfig, seeds: Sequence[Any]) -> list[control.Environment]:
    """One environment per seed, sharing one compiled MuJoCo model."""
    physics = CartpolePhysics.from_config(task)
    return [
        control.Environment(physics.copy(share_model=True), NoisyCartpoleTask(task, seed),
                            time_limit=float("inf"), control_timestep=CONTROL_TIMESTEP)
        for seed in seeds
    ]


def run_executions(controller: BatchController, task: TaskConfig,
                   seeds: Sequence[Any]) -> Executions:
    """Run ``len(seeds)`` executions of ``task`` under ``controller``, stepped together.

    Args:
        controller: a :class:`BatchController`.
        task: the task (its ``episode_steps`` is ``T``).
        seeds: one environment seed per execution (int or ``np.random.SeedSequence``).
    Raises: ValueError when the controller returns actions of the wrong shape or not finite.
    """
    n, steps = len(seeds), task.episode_steps
    if n < 1:
        raise ValueError("run_executions needs at least one seed")
    environments = make_environments(task, seeds)
    timesteps = [env.reset() for env in environments]
    latent = np.empty((n, steps + 1, 4))
    observed = np.empty((n, steps + 1, 4))
    costs = np.empty((n, steps + 1))
    actions: np.ndarray | None = None
    means: np.ndarray | None = None
    covs: np.ndarray | None = None
    frame_valid = (np.ones((n, steps + 1), dtype=bool) if Camera.parse(task.camera).drops_frames
                   else None)
    states = controller.init_batch(n)
    for t in range(steps + 1):
        latent[:, t] = [env.physics.latent_state() for env in environments]
        observed[:, t] = [ts.observation[OBSERVATION_KEY] for ts in timesteps]
        if frame_valid is None:
            states, commands = controller.step_batch(states, observed[:, t])
        else:
            frame_valid[:, t] = [bool(ts.observation[FRAME_VALID_KEY]) for ts in timesteps]
            states, commands = controller.step_batch(states, observed[:, t], frame_valid[:, t])
        commands = np.asarray(commands, dtype=np.float64)
        if commands.ndim != 2 or commands.shape[0] != n:
            raise ValueError(f"the controller returned actions of shape {commands.shape}, "
                             f"expected ({n}, F)")
        if not np.all(np.isfinite(commands)):
            raise ValueError(f"the controller returned a non-finite action at step {t}: "
                             f"{commands[~np.all(np.isfinite(commands), axis=1)][0]}")
        belief = controller.belief_batch(states)
        if belief is not None:
            if means is None:
                means, covs = np.empty((n, steps + 1, 4)), np.empty((n, steps + 1, 4, 4))
            means[:, t], covs[:, t] = np.asarray(belief[0]), np.asarray(belief[1])
        if t == steps:
            break  # the last observation updates the filter; no action follows it
        if actions is None:
            actions = np.empty((n, steps, commands.shape[1]))
        timesteps = [env.step(u) for env, u in zip(environments, commands, strict=True)]
        actions[:, t] = [env.physics.applied_force() for env in environments]
    costs[:] = cartpole_cost_np(latent, task.pole_length, task.cost_width)
    assert actions is not None
    return Executions(latent, observed, actions, costs, means, covs, frame_valid)


class UniformRandomController:
    """Forces ``u_t ~ U[-limit, limit]`` drawn anew at each control step, one numpy stream per
    execution (the seeds of ``seeds``); no filter."""

    def __init__(self, limit: float, seeds: Sequence[Any]) -> None:
        self.limit = float(limit)
        self._rngs = [np.random.default_rng(seed) for seed in seeds]

    def init_batch(self, n: int) -> None:
        if n != len(self._rngs):
            raise ValueError(f"this controller was made for {len(self._rngs)} executions, not {n}")

    def step_batch(self, states: None, observations: np.ndarray, valid: Any = None
                   ) -> tuple[None, np.ndarray]:
        return None, np.stack([rng.uniform(-self.limit, self.limit, size=1) for rng in self._rngs])

    def belief_batch(self, states: None) -> None:
        return None
