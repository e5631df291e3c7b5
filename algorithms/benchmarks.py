"""Benchmarks of the JAX core at the paper's sizes (``fpilco bench core`` / ``belief``).

Paper sizes: FITC with M = 50 inducing inputs, d = 5, E = 4; RBF policy with P = 100 centres on
5 inputs; T = 60 steps. Times are medians over repeats after compilation, in the units named.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import jax
import numpy as np

import algorithms.core as core
from algorithms.problem import ControlProblem

HORIZON = 60
NUM_INDUCING = 50
NUM_CENTERS = 100
# The rollouts' horizon and the paper's cost (l = 0.2 m, sigma_c = 0.25 m).
ROLLOUT = {"horizon": HORIZON, "cost": ControlProblem().cost}


def median_seconds(fn: Callable[[], Any], repeats: int, min_total: float = 0.5) -> float:
    return float(np.median(_call_seconds(fn, repeats, min_total)))


def _call_seconds(fn: Callable[[], Any], repeats: int, min_total: float = 0.5) -> np.ndarray:
    """Seconds of each timed call of ``fn`` after one untimed call: at least ``repeats`` calls
    and ``min_total`` seconds, at most ``10 * repeats`` calls."""
    jax.block_until_ready(fn())
    times = []
    start_all = time.perf_counter()
    while len(times) < repeats or time.perf_counter() - start_all < min_total:
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
        if len(times) >= 10 * repeats:
            break
    return np.asarray(times)


def _milliseconds(times: np.ndarray) -> tuple[float, list[float]]:
    """Median and quartiles ``[q1, q3]`` of call times, in milliseconds."""
    return 1e3 * float(np.median(times)), [1e3 * float(q) for q in np.percentile(times, [25, 75])]


def _compile_seconds(fn: Callable[[], Any]) -> float:
    start = time.perf_counter()
    jax.block_until_ready(fn())
    return time.perf_counter() - start


def paper_sized_problem(seed: int = 0):
    """A FITC dynamics model, an RBF policy and the paper's start/noise settings."""
    rng = np.random.default_rng(seed)
    N, d, E = 660, 5, 4
    X = rng.standard_normal((N, d))
    Y = X[:, :E] + 0.1 * np.sin(X @ rng.standard_normal((d, E)))
    Xu = X[rng.choice(N, NUM_INDUCING, replace=False)]
    phi = np.hstack([np.eye(E), np.zeros((E, 1))])
    model = core.gp_fitc(X, Y, Xu, rng.uniform(1.0, 3.0, (E, d)), np.full(E, 0.5),
                         np.full(E, 0.01), phi, np.zeros(E))
    policy = core.RBFPolicy(
        centers=rng.standard_normal((NUM_CENTERS, 5)),
        weights=0.1 * rng.standard_normal((1, NUM_CENTERS)),
        lengthscales=np.ones((1, 5)),
        umax=np.array([10.0]),
    )
    mu0 = np.array([0.0, np.pi, 0.0, 0.0])
    V0 = 0.2**2 * np.eye(4)
    Seps = np.diag((3 * np.array([0.01, 0.01, 0.3, 0.3])) ** 2)
    Sw = 1e-4 * np.eye(4)
    return model, policy, mu0, V0, Seps, Sw


def bench_core() -> dict[str, Any]:
    """Microseconds per moment-matching call and milliseconds per 60-step value+gradient."""
    model, policy, mu0, V0, Seps, Sw = paper_sized_problem()
    mu = np.concatenate([mu0, [0.0]])
    S = np.eye(5) * 0.05
    gp_moments = jax.jit(core.gp_moments)
    policy_moments = jax.jit(core.policy_moments)
    value_grad = core.value_and_grad_unfiltered
    forward = jax.jit(core.expected_cost_unfiltered, static_argnames=("horizon",))
    compile_vg = _compile_seconds(lambda: value_grad(policy, model, mu0, V0, Seps, Sw, **ROLLOUT))
    return {
        "sizes": {"inducing": NUM_INDUCING, "d": 5, "E": 4, "rbf_centers": NUM_CENTERS,
                  "horizon": HORIZON},
        "gp_moments_fitc_us": 1e6 * median_seconds(lambda: gp_moments(model, mu, S), 200),
        "policy_moments_us": 1e6 * median_seconds(lambda: policy_moments(policy, mu0, V0), 200),
        "unfiltered_forward_ms": 1e3 * median_seconds(
            lambda: forward(policy, model, mu0, V0, Seps, Sw, **ROLLOUT), 20),
        "unfiltered_value_and_grad_ms": 1e3 * median_seconds(
            lambda: value_grad(policy, model, mu0, V0, Seps, Sw, **ROLLOUT), 20),
        "unfiltered_value_and_grad_compile_s": compile_vg,
        "goal_unfiltered_value_and_grad_ms": 25.0,
    }


def bench_belief() -> dict[str, Any]:
    """Filtered and MAP rollouts (value+gradient) and the filtered/unfiltered ratio."""
    model, policy, mu0, V0, Seps, Sw = paper_sized_problem()
    filtered = core.value_and_grad_filtered
    unfiltered = core.value_and_grad_unfiltered
    map_vg = core.value_and_grad_map
    compile_filtered = _compile_seconds(lambda: filtered(policy, model, mu0, V0, Seps, Sw,
                                                         **ROLLOUT))
    filtered_ms, filtered_quartiles = _milliseconds(_call_seconds(
        lambda: filtered(policy, model, mu0, V0, Seps, Sw, **ROLLOUT), 20))
    unfiltered_ms, unfiltered_quartiles = _milliseconds(_call_seconds(
        lambda: unfiltered(policy, model, mu0, V0, Seps, Sw, **ROLLOUT), 20))
    map_ms = 1e3 * median_seconds(
        lambda: map_vg(policy, model, mu0, V0, Seps, Sw, **ROLLOUT), 50)
    filter_batch = jax.jit(
        jax.vmap(core.execution_filter_step, in_axes=(None, None, 0, 0, 0, None, None))
    )
    batch = 100
    m_batch = np.tile(mu0, (batch, 1))
    V_batch = np.tile(V0, (batch, 1, 1))
    z_batch = m_batch + 0.01 * np.random.default_rng(1).standard_normal((batch, 4))
    filter_us = 1e6 * median_seconds(
        lambda: filter_batch(model, policy, m_batch, V_batch, z_batch, Seps, Sw), 50)
    figures = {
        "filtered_value_and_grad_ms": filtered_ms,
        "filtered_value_and_grad_ms_quartiles": filtered_quartiles,
        "filtered_value_and_grad_compile_s": compile_filtered,
        "unfiltered_value_and_grad_ms": unfiltered_ms,
        "unfiltered_value_and_grad_ms_quartiles": unfiltered_quartiles,
        "filtered_over_unfiltered": filtered_ms / unfiltered_ms,
        "map_value_and_grad_ms": map_ms,
        "execution_filter_step_100_controllers_us": filter_us,
        "goals_ms": {"filtered_value_and_grad": 60.0, "map_rollout": 5.0},
    }
    return figures
