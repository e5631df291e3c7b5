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


import fcntl  # noqa: E402
import shutil  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def smoke_experiment(tmp_path_factory):
    """``smoke_experiment(name) -> Path``: the folder of ``fpilco experiment NAME --preset
    smoke``, computed once per test session and shared by the xdist workers (a lock in their
    common temporary folder). Tests must not modify it: copy it first."""
    # xdist workers' temporary folders share a parent of this session's; without xdist the
    # parent is pytest's root, shared by every session, so the session's own folder is used
    base = tmp_path_factory.getbasetemp()
    shared = (base.parent if "PYTEST_XDIST_WORKER" in os.environ else base) / "smoke-experiments"
    shared.mkdir(exist_ok=True)

    def get(name: str) -> Path:
        from harness.runs.runner import run_experiment

        folder = shared / name
        with open(shared / f"{name}.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            if not (folder / ".complete").exists():
                shutil.rmtree(folder, ignore_errors=True)
                run_experiment(name, folder, preset="smoke", workers=1, progress=False,
                               log=lambda _: None)
                (folder / ".complete").touch()
        return folder

    return get
