"""Imports change nothing but float64; ``algorithms.runtime.configure`` sets the process up."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from algorithms import runtime

MULTICORE = len(runtime.allowed_cpus()) >= 2


def _run_python(code: str, environment: dict | None = None) -> dict:
    """Run ``code`` in a fresh interpreter allowed every core, with the process settings of
    this test session removed and ``environment`` added; it prints one JSON object."""
    base = dict(os.environ)
    for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "FPILCO_CPU", "FPILCO_CPU_AFFINITY",
                 "XLA_FLAGS", "FPILCO_JAX_CACHE"):
        base.pop(name, None)
    environment = {**base, **(environment or {})}
    prologue = "import json, os\nos.sched_setaffinity(0, range(os.cpu_count()))\n"
    result = subprocess.run([sys.executable, "-c", prologue + code], env=environment,
                            capture_output=True, text=True, timeout=300, check=True)
    return json.loads(result.stdout.strip().splitlines()[-1])


_SNAPSHOT = (
    "def snapshot():\n"
    "    return {'env': dict(os.environ),\n"
    "            'cores': sorted({tuple(sorted(os.sched_getaffinity(int(t))))\n"
    "                             for t in os.listdir('/proc/self/task')})}\n"
)


def test_importing_the_core_and_harness_changes_no_process_setting():
    report = _run_python(
        _SNAPSHOT + "before = snapshot()\n"
        "import harness, harness.simulation.env, algorithms.core, jax, jax.numpy as jnp\n"
        "after = snapshot()\n"
        "print(json.dumps({'before': before, 'after': after,\n"
        "                  'x64': jnp.zeros(1).dtype == jnp.float64,\n"
        "                  'cache': jax.config.jax_compilation_cache_dir}))\n"
    )
    assert report["x64"]
    assert report["cache"] is None
    assert report["after"]["cores"] == report["before"]["cores"]
    changed = {key for key in set(report["before"]["env"]) | set(report["after"]["env"])
               if report["before"]["env"].get(key) != report["after"]["env"].get(key)}
    # harness chooses MuJoCo's GL backend for headless rendering; nothing else may change.
    assert changed <= {"MUJOCO_GL", "PYOPENGL_PLATFORM"}


@pytest.mark.skipif(not MULTICORE, reason="needs two allowed cores")
def test_configure_pins_every_thread_and_limits_blas_even_after_numpy_started_them():
    """numpy's and scipy's OpenBLAS start their threads when imported; those threads must be
    pinned too, and BLAS limited to one of them (split over threads on one core, a BLAS call
    waits for the scheduler)."""
    report = _run_python(
        "import numpy, scipy.linalg\n"
        "before = len(os.listdir('/proc/self/task'))\n"
        "from algorithms import runtime\n"
        "settings = runtime.configure(compilation_cache=None)\n"
        "import threadpoolctl\n"
        "cores = [sorted(os.sched_getaffinity(int(t))) for t in os.listdir('/proc/self/task')]\n"
        "blas = [info['num_threads'] for info in threadpoolctl.threadpool_info()\n"
        "        if info['user_api'] == 'blas']\n"
        "print(json.dumps({'before': before, 'cores': cores, 'blas': blas,\n"
        "                  'cpu': settings.cpu, 'allowed': runtime.allowed_cpus(),\n"
        "                  'env': os.environ.get('OPENBLAS_NUM_THREADS')}))\n"
    )
    assert report["before"] >= 2  # the OpenBLAS threads this test is about exist
    assert {tuple(cores) for cores in report["cores"]} == {(report["cpu"],)}
    assert report["blas"] and all(threads == 1 for threads in report["blas"])
    assert report["env"] == "1"
    assert len(report["allowed"]) >= 2  # the cores before pinning, for worker processes


def test_configure_respects_the_users_opt_out_and_cache_choice(tmp_path):
    report = _run_python(
        "from algorithms import runtime\n"
        "settings = runtime.configure()\n"
        "import jax\n"
        "print(json.dumps({'cpu': settings.cpu, 'cache': jax.config.jax_compilation_cache_dir,\n"
        "                  'cores': len(os.sched_getaffinity(0))}))\n",
        {"FPILCO_CPU_AFFINITY": "all", "FPILCO_JAX_CACHE": str(tmp_path / "c")},
    )
    assert report["cpu"] is None
    assert report["cores"] == os.cpu_count() or not MULTICORE
    assert report["cache"] == str(tmp_path / "c")


def test_wide_vectors_are_asked_for_only_on_avx512_and_never_over_the_users_flags(monkeypatch):
    monkeypatch.setattr(runtime, "cpu_flags", lambda: {"avx2", "avx512f"})
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_ftz=true")
    assert runtime._prefer_wide_vectors()
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_ftz=true --xla_cpu_prefer_vector_width=512"
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_prefer_vector_width=256")
    assert not runtime._prefer_wide_vectors()
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_prefer_vector_width=256"
    monkeypatch.delenv("XLA_FLAGS")
    monkeypatch.setattr(runtime, "cpu_flags", lambda: {"avx2", "fma"})
    assert not runtime._prefer_wide_vectors()
    assert "XLA_FLAGS" not in os.environ


@pytest.mark.skipif(not MULTICORE, reason="needs two allowed cores")
def test_processes_started_side_by_side_pin_themselves_to_different_cores(tmp_path):
    """Two processes that pin themselves ("auto", no ``FPILCO_CPU``) never share a core while
    a free one exists, whatever their process ids; a core is free again when its holder ends."""
    code = ("import sys\nfrom algorithms import runtime\n"
            "print(runtime.configure(compilation_cache=None).cpu, flush=True)\n"
            "sys.stdin.readline()\n")
    environment = {key: value for key, value in os.environ.items()
                   if key not in ("FPILCO_CPU", "FPILCO_CPU_AFFINITY")}
    environment["FPILCO_CORE_LOCKS"] = str(tmp_path)
    prologue = "import os\nos.sched_setaffinity(0, range(os.cpu_count()))\n"

    def start():
        return subprocess.Popen([sys.executable, "-c", prologue + code], env=environment,
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    first = start()
    first_core = int(first.stdout.readline())
    second = start()
    second_core = int(second.stdout.readline())
    assert first_core != second_core
    first.communicate("\n", timeout=60)
    third = start()  # the first ended, the second still holds its core
    third_core = int(third.stdout.readline())
    assert third_core != second_core
    if len(runtime.allowed_cpus()) == 2:
        assert third_core == first_core  # the only free one: released when the first ended
    for process in (second, third):
        process.communicate("\n", timeout=60)


@pytest.mark.skipif(not MULTICORE, reason="needs two allowed cores")
def test_an_experiment_worker_pins_itself_to_a_core_no_other_process_holds(tmp_path,
                                                                           monkeypatch):
    """A local pool worker of ``fpilco experiment`` claims a free core: with the first allowed
    core held by another fpilco process (this one, through its lock file), the worker of a
    one-worker pool pins itself to another core, even with the test session's ``FPILCO_CPU``
    in its environment. (Pinned by its index in the pool, as before, every experiment's first
    worker took the first core, so two experiments side by side shared one.)"""
    import concurrent.futures
    import fcntl
    import multiprocessing

    from harness.runs.runner import _init_local_worker

    monkeypatch.setenv("FPILCO_CORE_LOCKS", str(tmp_path))
    monkeypatch.setenv("FPILCO_CPU", "0")
    monkeypatch.delenv("FPILCO_CPU_AFFINITY", raising=False)
    allowed = runtime.allowed_cpus()
    with open(tmp_path / f"cpu{allowed[0]}.lock", "a") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with concurrent.futures.ProcessPoolExecutor(
                1, mp_context=multiprocessing.get_context("spawn"),
                initializer=_init_local_worker, initargs=(allowed,)) as pool:
            core = pool.submit(os.sched_getaffinity, 0).result(timeout=300)
    assert len(core) == 1 and core <= set(allowed) and core != {allowed[0]}
