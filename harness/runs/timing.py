"""The ``timing`` experiment (paper section 6.4): how the two expensive parts scale.

* Dynamics learning: seconds per evaluation of the Direct objective (value and gradient) as the
  data grow (N transitions) and as the pseudo-inputs grow (M).
* Policy optimisation: seconds per evaluation of each method's objective (value and gradient,
  ``T + 1`` predicted rows) as M, the policy's centres P and the horizon T grow.

Each figure is the median of repeated calls after compilation, on random data and parameters
of the right shapes (the time does not depend on the values). The growth exponent is the
slope of a least-squares line through ``log time`` against ``log size``. The paper states the
complexities ``O(D N M^2)`` for the dynamics and ``O(M^2 D^2 (D+F)^2 T + P^2 D^2 F^2 T)`` for
the policy optimisation of every method but ``dallaire`` (``O(M D (D+F) T + P D F T)``).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from algorithms.core import (
    DirectConfig,
    DirectData,
    GPModel,
    GPTrainConfig,
    direct_loss_and_gradient,
    train_direct,
)
from algorithms.dynamics import Dynamics
from algorithms.methods import get_method
from algorithms.policy import PolicyConfig, initial_policy_params
from algorithms.policy_search import value_and_gradient
from algorithms.problem import ControlProblem
from harness.records.files import write_json_atomically
from harness.runs.simulate import random_policy_trajectories

PAPER_METHODS = ("pilco", "dallaire", "deisenroth-peters", "filtered-pilco")
GRIDS = {
    "paper": {"trajectories": (2, 4, 8, 16), "inducing": (25, 50, 100),
              "basis": (25, 50, 100, 200), "horizon": (15, 30, 60, 120),
              "base": {"M": 50, "P": 100, "T": 60, "R": 11}, "methods": PAPER_METHODS},
    # a few shapes only: every shape is a compilation
    "smoke": {"trajectories": (1, 2), "inducing": (10,), "basis": (10,), "horizon": (10, 20),
              "base": {"M": 10, "P": 10, "T": 10, "R": 1}, "methods": ("pilco", "dallaire")},
}


def median_seconds(function, repeats: int = 5) -> float:
    jax.block_until_ready(function())  # compile
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(function())
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def growth_exponent(sizes, seconds) -> float | None:
    """Slope of ``log seconds`` on ``log sizes`` (least squares); None for fewer than 2 sizes."""
    if len(sizes) < 2:
        return None
    return float(np.polyfit(np.log(np.asarray(sizes, float)), np.log(np.asarray(seconds)), 1)[0])


def _direct_evaluation_seconds(R: int, M: int, steps: int, seed: int) -> float:
    Z, U, _ = random_policy_trajectories(R, steps=steps, noise_factor=3.0, seed=seed)
    problem = ControlProblem(horizon=steps)
    ar = GPTrainConfig(kind="fitc", num_inducing=M, restarts=1, max_iterations=5)
    result = train_direct(Z, U, DirectConfig(max_iterations=0, ar_config=ar), m0=problem.mu0,
                          S0=problem.V0)
    data = DirectData(Z, U, result.m0, result.S0)
    return median_seconds(lambda: direct_loss_and_gradient(
        result.params, result.pseudo_inputs, data)[0], repeats=3)


def _random_dynamics(M: int, rng: np.random.Generator) -> Dynamics:
    d, E = 5, 4
    inputs = rng.standard_normal((M, d)) * [0.5, 2.0, 1.0, 3.0, 5.0] + [0, np.pi, 0, 0, 0]
    A = rng.standard_normal((E, M, M)) * 0.01
    model = GPModel(inputs=jnp.asarray(inputs),
                    beta=jnp.asarray(0.1 * rng.standard_normal((E, M))),
                    variance_matrix=jnp.asarray(A @ np.swapaxes(A, 1, 2)),
                    lengthscales=jnp.asarray(rng.uniform(1.0, 3.0, (E, d))),
                    signal_var=jnp.full(E, 0.5), noise_var=jnp.full(E, 1e-4),
                    phi=jnp.asarray(np.hstack([np.eye(E), np.zeros((E, 1))])), b=jnp.zeros(E))
    Seps = jnp.diag((3 * jnp.array([0.01, 0.01, 0.3, 0.3])) ** 2)
    return Dynamics(model, Seps, 1e-4 * jnp.eye(4))


def _policy_evaluation_seconds(method: str, M: int, P: int, T: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    problem = ControlProblem(horizon=T)
    params = initial_policy_params(problem, PolicyConfig(num_basis=P), seed)
    dynamics = _random_dynamics(M, rng)
    objective = get_method(method)
    return median_seconds(lambda: value_and_gradient(objective, params, dynamics, problem)[0])


def timing_params_with_defaults(params: dict[str, Any]) -> dict[str, Any]:
    """The timing job's parameters ``{"grid", "seed", "episode_steps"}``, also from the
    ``{"preset", "seed", "sizes"}`` that experiment folders of format 1 stored."""
    if "grid" in params:
        return params
    preset = params["preset"]
    return {"grid": preset if preset in GRIDS else "paper", "seed": params["seed"],
            "episode_steps": params["sizes"]["episode_steps"]}


def run_timing(params: dict[str, Any], folder: Path) -> dict[str, Any]:
    """Measure (module docstring) and write ``folder/timing.json``; returns the tables."""
    params = timing_params_with_defaults(params)
    grid = GRIDS[params["grid"]]
    base, seed = grid["base"], int(params["seed"])
    steps = int(params["episode_steps"])
    tables: dict[str, Any] = {"machine": _machine()}
    dynamics_N = [_direct_evaluation_seconds(R, base["M"], steps, seed)
                  for R in grid["trajectories"]]
    N = [R * steps for R in grid["trajectories"]]
    dynamics_M = [_direct_evaluation_seconds(base["R"], M, steps, seed)
                  for M in grid["inducing"]]
    tables["dynamics"] = {
        "per_evaluation_s_vs_N": dict(zip(map(str, N), dynamics_N, strict=True)),
        "exponent_N": growth_exponent(N, dynamics_N),
        "per_evaluation_s_vs_M": dict(zip(map(str, grid["inducing"]), dynamics_M, strict=True)),
        "exponent_M": growth_exponent(grid["inducing"], dynamics_M),
        "fixed": {"M": base["M"], "N_for_M": base["R"] * steps},
    }
    policy: dict[str, Any] = {}
    for method in grid["methods"]:
        rows: dict[str, Any] = {}
        for name, values, key in (("M", grid["inducing"], "M"), ("P", grid["basis"], "P"),
                                  ("T", grid["horizon"], "T")):
            sizes = dict(base)
            seconds = []
            for value in values:
                sizes[key] = value
                seconds.append(_policy_evaluation_seconds(method, sizes["M"], sizes["P"],
                                                          sizes["T"], seed))
            rows[f"per_evaluation_s_vs_{name}"] = dict(zip(map(str, values), seconds,
                                                           strict=True))
            rows[f"exponent_{name}"] = growth_exponent(values, seconds)
        policy[method] = rows
    tables["policy"] = policy
    tables["fixed"] = {key: base[key] for key in ("M", "P", "T")}
    write_json_atomically(folder / "timing.json", tables)
    return {"dynamics_exponent_N": tables["dynamics"]["exponent_N"],
            "policy_exponent_T": {method: rows["exponent_T"] for method, rows in policy.items()}}


def _machine() -> dict[str, Any]:
    from harness.bench.run import machine_info

    return machine_info()
