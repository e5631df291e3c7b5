"""``fpilco bench``: performance figures as one JSON-able dict, with the machine they ran on."""

from __future__ import annotations

import os
import platform
import tempfile
from collections.abc import Callable, Sequence
from typing import Any


def machine_info() -> dict[str, Any]:
    """The machine the figures were measured on (figures mean nothing without it)."""
    from algorithms import runtime

    model_names = runtime.cpuinfo_lines("model name")
    if model_names:
        cpu = model_names[0].split(":", 1)[1].strip()
    else:
        cpu = platform.processor() or platform.machine()
    pinned = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    return {
        "cpu": cpu,
        "cores_visible": os.cpu_count(),
        # The cores this command may use (the Direct training's workers spread over them), and
        # the cores of each of its processes: one, see `algorithms.runtime`.
        "cores_usable": len(runtime.allowed_cpus()) or None,
        "cores_per_process": None if pinned is None else len(pinned),
        "python": platform.python_version(),
        "platform": platform.platform(),
    }


def host_speed() -> dict[str, float]:
    """Fixed workloads that show how fast the host runs right now (shared virtual machines
    drift in speed, which moves every figure; ``docs/performance.md``).

    ``exp_sum_ns_per_element``: exp-and-sum over a ``(10, 50, 50)`` float64 array (the Q
    kernels' inner work, in cache); ``small_ops_scan_step_us``: one step of a 60-step scan of
    small dependent operations (ten 5 x 5 Cholesky factorisations, solves and products, the kind
    of code the belief updates are made of); ``memory_sum_gb_per_s``: a sum over 32 MB, out of
    cache, for the shared cache and memory that other guests may be using. Measured before and
    after the benchmarks; compare figures of two runs only together with these."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax import lax

    from algorithms.benchmarks import median_seconds

    exps = jnp.asarray(np.random.default_rng(0).uniform(-3.0, 0.0, (10, 50, 50)))
    exp_sum = jax.jit(lambda x: jnp.sum(jnp.exp(x)))

    def small_ops(matrix, _):
        for _ in range(10):
            factor = jnp.linalg.cholesky(matrix)
            solved = jax.scipy.linalg.solve_triangular(factor, matrix, lower=True)
            matrix = 0.5 * (solved @ solved.T) + jnp.eye(5)
        return matrix, None

    big = jnp.ones(4 * 1024 * 1024)  # 32 MB of float64
    big_sum = jax.jit(jnp.sum)
    steps = 60
    scan = jax.jit(lambda m: lax.scan(small_ops, m, None, length=steps)[0])
    start = jnp.eye(5) * 2.0
    return {
        "exp_sum_ns_per_element": 1e9 * median_seconds(lambda: exp_sum(exps), 50) / exps.size,
        "small_ops_scan_step_us": 1e6 * median_seconds(lambda: scan(start), 20) / steps,
        "memory_sum_gb_per_s": big.nbytes / 1e9 / median_seconds(lambda: big_sum(big), 20),
    }


def cpu_times() -> tuple[float, float] | None:
    """``(steal, total)`` clock ticks of all CPUs so far (``/proc/stat``), None elsewhere.

    ``steal`` is the time the virtual CPUs were ready to run but the hypervisor ran something
    else; ``total`` sums user, nice, system, idle, iowait, irq, softirq and steal.
    """
    try:
        with open("/proc/stat") as handle:
            fields = handle.readline().split()
    except OSError:
        return None
    if len(fields) < 9 or fields[0] != "cpu":
        return None
    ticks = [float(value) for value in fields[1:9]]
    return ticks[7], sum(ticks)


def steal_percent(before: tuple[float, float] | None,
                  after: tuple[float, float] | None) -> float | None:
    """Percentage of all CPU time between two :func:`cpu_times` readings that was stolen."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return 100.0 * (after[0] - before[0]) / (after[1] - before[1])


def _bench_env() -> dict[str, Any]:
    from harness.bench.env import bench_env

    return bench_env()


def _bench_core() -> dict[str, Any]:
    from algorithms.benchmarks import bench_core

    return bench_core()


def _bench_belief() -> dict[str, Any]:
    from algorithms.benchmarks import bench_belief
    from harness.bench.direct import bench_direct

    return {**bench_belief(), **bench_direct()}


BENCHMARKS: dict[str, Callable[[], dict[str, Any]]] = {
    "env": _bench_env,
    "core": _bench_core,
    "belief": _bench_belief,
}


def run_benchmarks(targets: Sequence[str] | None = None) -> dict[str, Any]:
    """Run the named benchmarks (all when ``targets`` is empty or None).

    Compilation times are cold: the persistent compilation cache (see
    :mod:`algorithms.runtime`) is pointed at a fresh temporary directory for the run (worker
    processes take this process's setting), so nothing compiled by earlier runs is reused
    (functions already compiled in this process stay compiled in memory). The previous cache
    setting is restored afterwards.
    ``host_cpu_steal_percent`` is the share of all CPU time, per benchmark and for the whole
    run, that the hypervisor gave to other guests (None where ``/proc/stat`` is missing).
    """
    names = list(targets) if targets else list(BENCHMARKS)
    unknown = [name for name in names if name not in BENCHMARKS]
    if unknown:
        raise ValueError(f"unknown benchmark(s) {unknown}; choose from {sorted(BENCHMARKS)}")
    import jax

    from algorithms import runtime

    figures: dict[str, Any] = {"machine": machine_info(),
                               "compilation_cache": "cold (a fresh temporary directory)"}
    previous_dir = jax.config.jax_compilation_cache_dir
    with tempfile.TemporaryDirectory(prefix="fpilco-bench-cache-") as cache:
        runtime.set_compilation_cache(cache)
        try:
            steal: dict[str, float | None] = {}
            run_start = cpu_times()
            figures["host_speed_before"] = host_speed()
            for name in names:
                start = cpu_times()
                figures[name] = BENCHMARKS[name]()
                steal[name] = steal_percent(start, cpu_times())
            figures["host_speed_after"] = host_speed()
            steal["whole_run"] = steal_percent(run_start, cpu_times())
            figures["host_cpu_steal_percent"] = steal
        finally:
            runtime.set_compilation_cache(previous_dir)
    return figures
