"""Test-session set-up, run before any test module imports numpy or JAX.

Each pytest-xdist worker (or a run without workers) runs on its own CPU core with one BLAS
thread (``algorithms.runtime.configure``), so two workers never oversubscribe two cores. The
xdist controller itself is left unpinned: the workers it starts inherit its affinity.
"""

import os

from algorithms import runtime  # imports neither numpy nor JAX


def pytest_configure(config) -> None:
    worker = getattr(config, "workerinput", None)
    if worker is None and getattr(config.option, "numprocesses", None):
        return  # the xdist controller
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    index = worker["workerid"].removeprefix("gw") if worker else "0"
    os.environ.setdefault("FPILCO_CPU", index or "0")
    runtime.configure()
