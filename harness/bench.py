"""``fpilco bench``: performance figures as one JSON-able dict, with the machine they ran on."""

from __future__ import annotations

import os
import platform
import tempfile
from collections.abc import Callable, Sequence
from typing import Any


def machine_info() -> dict[str, Any]:
    """The machine the figures were measured on (figures mean nothing without it)."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as handle:
            for line in handle:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores_visible": os.cpu_count(),
        "cores_usable": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "python": platform.python_version(),
        "platform": platform.platform(),
    }


def _bench_env() -> dict[str, Any]:
    from harness.bench_env import bench_env

    return bench_env()


def _bench_core() -> dict[str, Any]:
    from harness.bench_core import bench_core

    return bench_core()


def _bench_belief() -> dict[str, Any]:
    from harness.bench_core import bench_belief

    return bench_belief()


BENCHMARKS: dict[str, Callable[[], dict[str, Any]]] = {
    "env": _bench_env,
    "core": _bench_core,
    "belief": _bench_belief,
}


def run_benchmarks(targets: Sequence[str] | None = None) -> dict[str, Any]:
    """Run the named benchmarks (all when ``targets`` is empty or None).

    Compilation times are cold: the persistent compilation cache (see :mod:`algorithms`) is
    pointed at a fresh temporary directory for the run (worker processes take this process's
    setting), so nothing compiled by earlier runs is reused (functions already compiled in this
    process stay compiled in memory). The previous cache setting is restored afterwards.
    """
    names = list(targets) if targets else list(BENCHMARKS)
    unknown = [name for name in names if name not in BENCHMARKS]
    if unknown:
        raise ValueError(f"unknown benchmark(s) {unknown}; choose from {sorted(BENCHMARKS)}")
    import jax

    import algorithms

    figures: dict[str, Any] = {"machine": machine_info(),
                               "compilation_cache": "cold (a fresh temporary directory)"}
    previous_dir = jax.config.jax_compilation_cache_dir
    with tempfile.TemporaryDirectory(prefix="fpilco-bench-cache-") as cache:
        algorithms.configure_compilation_cache(cache)
        try:
            for name in names:
                figures[name] = BENCHMARKS[name]()
        finally:
            algorithms.configure_compilation_cache(previous_dir)
    return figures
