"""``fpilco bench env``: control steps (1/30 s of simulated time) per second of wall time."""

from __future__ import annotations

import time
from typing import Any

import mujoco
import numpy as np

from harness.simulation.env import TaskConfig, cartpole_mjcf, make_env

SUB_STEPS = 10  # RK4 steps of 1/300 s per 1/30 s control step (models/cartpole.xml)


def _raw_mujoco_steps_per_s(steps: int, episode_steps: int, forces: np.ndarray) -> float:
    """Bare ``mujoco.mj_step`` on the compiled model, no dm_control: the physics cost alone."""
    model = mujoco.MjModel.from_xml_string(cartpole_mjcf())
    data = mujoco.MjData(model)
    start = time.perf_counter()
    for step in range(steps):
        if step % episode_steps == 0:
            mujoco.mj_resetData(model, data)
            data.qpos[1] = np.pi
        data.ctrl[0] = forces[step]
        mujoco.mj_step(model, data, SUB_STEPS)
    return steps / (time.perf_counter() - start)


def _dm_control_steps_per_s(steps: int, forces: np.ndarray, noise_factor: float) -> float:
    """Through the dm_control Environment: validation, noise draws, reward, resets included."""
    env = make_env(noise_factor=noise_factor, seed=0)
    actions = forces.reshape(-1, 1)
    taken = 0
    start = time.perf_counter()
    env.reset()
    while taken < steps:
        time_step = env.step(actions[taken])
        taken += 1
        if time_step.last():
            env.reset()
    return steps / (time.perf_counter() - start)


def bench_env(steps: int = 6000, noise_factor: float = 3.0, seed: int = 0) -> dict[str, Any]:
    """Environment throughput in control steps per second (plain floats and ints).

    ``steps`` control steps of uniform random forces in [-10, 10] N for each measurement, in
    episodes of 60 steps (paper section 5); one untimed warm-up pass first.
    """
    episode_steps = TaskConfig().episode_steps
    forces = np.random.default_rng(seed).uniform(-10.0, 10.0, steps)
    warm_up = min(steps, 200)
    _raw_mujoco_steps_per_s(warm_up, episode_steps, forces)
    _dm_control_steps_per_s(warm_up, forces, noise_factor)
    raw = _raw_mujoco_steps_per_s(steps, episode_steps, forces)
    wrapped = _dm_control_steps_per_s(steps, forces, noise_factor)
    return {
        "steps_measured": int(steps),
        "physics_substeps_per_control_step": SUB_STEPS,
        "noise_factor": float(noise_factor),
        "mujoco_control_steps_per_s": float(raw),
        "mujoco_physics_steps_per_s": float(raw * SUB_STEPS),
        "dm_control_env_steps_per_s": float(wrapped),
        "dm_control_overhead_factor": float(raw / wrapped),
        "simulated_seconds_per_wall_second_dm_control": float(wrapped / 30.0),
    }
