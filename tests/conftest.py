"""Test-session set-up, run before any test module imports numpy or JAX.

Each pytest-xdist worker gets its own CPU core (``algorithms`` pins the process to one core; see
its docstring) and single-threaded BLAS, so two workers never oversubscribe two cores.
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
_worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
os.environ.setdefault("FPILCO_CPU", _worker.removeprefix("gw") or "0")
