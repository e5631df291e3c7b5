"""What ``import algorithms`` and ``import harness`` set up for the process: the XLA vector width
on AVX-512 CPUs, the pinning of every thread to one core, one OpenBLAS thread."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

import algorithms


def test_wide_vectors_are_asked_for_only_on_avx512_and_never_over_the_users_flags(monkeypatch):
    monkeypatch.setattr(algorithms, "_cpu_flags", lambda: {"avx2", "avx512f"})
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_ftz=true")
    algorithms._prefer_wide_vectors()
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_ftz=true --xla_cpu_prefer_vector_width=512"
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_prefer_vector_width=256")
    algorithms._prefer_wide_vectors()
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_prefer_vector_width=256"
    monkeypatch.delenv("XLA_FLAGS")
    monkeypatch.setattr(algorithms, "_cpu_flags", lambda: {"avx2", "fma"})
    algorithms._prefer_wide_vectors()
    assert "XLA_FLAGS" not in os.environ


def _run_python(code: str, environment: dict) -> dict:
    """Run ``code`` in a fresh interpreter allowed every core; it prints one JSON object."""
    for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "FPILCO_CPU", "FPILCO_CPU_AFFINITY"):
        environment.pop(name, None)
    prologue = "import json, os\nos.sched_setaffinity(0, range(os.cpu_count()))\n"
    result = subprocess.run([sys.executable, "-c", prologue + code], env=environment,
                            capture_output=True, text=True, timeout=300, check=True)
    return json.loads(result.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(len(algorithms.ALLOWED_CPUS) < 2, reason="needs two allowed cores")
def test_threads_started_before_the_import_are_pinned_too():
    """numpy's and scipy's OpenBLAS start their threads when imported; imported before
    ``algorithms``, those threads used to keep every core (one of them spun against the Direct
    workers). Pinned, they must also be idle."""
    report = _run_python(
        "import numpy, scipy.linalg\n"
        "before = len(os.listdir('/proc/self/task'))\n"
        "import algorithms, threadpoolctl\n"
        "cores = [sorted(os.sched_getaffinity(int(t))) for t in os.listdir('/proc/self/task')]\n"
        "blas = [info['num_threads'] for info in threadpoolctl.threadpool_info()\n"
        "        if info['user_api'] == 'blas']\n"
        "print(json.dumps({'before': before, 'cores': cores, 'blas': blas}))\n",
        dict(os.environ),
    )
    assert report["before"] >= 2  # the OpenBLAS threads this test is about exist
    assert len({tuple(cores) for cores in report["cores"]}) == 1
    assert all(len(cores) == 1 for cores in report["cores"])
    # ... and BLAS uses one of them: split over threads on one core, a BLAS call waits for the
    # scheduler (an AR GP fit took 74-78 s instead of 3-6 s).
    assert report["blas"] and all(threads == 1 for threads in report["blas"])


def test_harness_asks_openblas_for_one_thread_before_numpy_starts():
    count = "print(json.dumps({'setting': os.environ.get('OPENBLAS_NUM_THREADS'),\n" \
            "                  'threads': len(os.listdir('/proc/self/task'))}))\n"
    numpy_first = _run_python("import numpy, scipy.linalg\n" + count, dict(os.environ))
    harness_first = _run_python("import harness, numpy, scipy.linalg\n" + count, dict(os.environ))
    assert numpy_first["setting"] is None
    assert harness_first["setting"] == "1"
    if len(algorithms.ALLOWED_CPUS) >= 2:  # OpenBLAS starts no threads on one core anyway
        assert harness_first["threads"] < numpy_first["threads"]
    environment = dict(os.environ, FPILCO_CPU_AFFINITY="all")
    environment.pop("OPENBLAS_NUM_THREADS", None)
    result = subprocess.run(
        [sys.executable, "-c", "import os, harness; print(os.environ.get('OPENBLAS_NUM_THREADS'))"],
        env=environment, capture_output=True, text=True, timeout=300, check=True)
    assert result.stdout.strip() == "None"  # left alone when the user wants every core
