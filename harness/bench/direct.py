"""The Direct-method training benchmark of ``fpilco bench belief`` (needs simulated data)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

import algorithms.core as core
from algorithms import runtime
from algorithms.benchmarks import median_seconds


def bench_direct() -> dict[str, Any]:
    """One Direct-method training on 11 x 60 = 660 noisy points (goal: under 60 s), on one
    shard of the trajectories per usable core (this process and worker processes): first cold
    (compilation included, empty compilation cache), then again as the next training of a
    learning run would be (compiled functions in memory, the worker's compiled objective from
    the persistent cache). With its parts, the single-process cost of one evaluation, and what
    it learnt."""
    from harness.runs.simulate import random_policy_trajectories
    from harness.simulation.env import TaskConfig, observation_noise_std

    Z, U, _ = random_policy_trajectories(episodes=11, steps=60, noise_factor=3.0, seed=0)
    task = TaskConfig()  # the prior on x_1 is the task's known initial-state distribution
    prior = {"m0": np.asarray(task.initial_mean), "S0": np.diag(task.initial_std_vector**2)}
    workers = max(1, len(runtime.allowed_cpus()))
    config = core.DirectConfig(workers=workers)
    start = time.perf_counter()
    result = core.train_direct(Z, U, config, start=core.DirectStart(seed=0), **prior)
    total = time.perf_counter() - start
    start = time.perf_counter()
    warm = core.train_direct(Z, U, config, start=core.DirectStart(seed=0), **prior)
    warm_total = time.perf_counter() - start
    data = core.DirectData(Z, U, result.m0, result.S0)
    evaluation_s = median_seconds(lambda: core.direct_loss_and_gradient(
        result.params, result.pseudo_inputs, data, config), 5)
    optimisation_s = result.wall_time_s - result.init_time_s - result.first_evaluation_s
    return {
        "direct_training_660_points_s": total,
        "direct_training_660_points_warm_s": warm_total,
        "direct_workers": workers,
        "direct_initialisation_s": result.init_time_s,
        "direct_first_evaluation_s": result.first_evaluation_s,
        "direct_iterations": result.iterations,
        "direct_evaluations": result.evaluations,
        "direct_ms_per_evaluation_with_workers": 1e3 * optimisation_s
        / max(1, result.evaluations - 1),
        "direct_value_and_grad_ms_one_process": 1e3 * evaluation_s,
        "direct_warm_initialisation_s": warm.init_time_s,
        "direct_warm_first_evaluation_s": warm.first_evaluation_s,
        "direct_same_result_warm": bool(np.array_equal(warm.loss_history, result.loss_history)),
        "direct_final_loss": result.final_loss,
        "direct_obs_noise_std": result.obs_noise_std.tolist(),
        "true_obs_noise_std": observation_noise_std(3.0).tolist(),
        "goal_direct_training_s": 60.0,
    }
