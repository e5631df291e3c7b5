"""Algorithms of fpilco: the JAX GP/belief core (``algorithms.core``) and the methods built on it.

Importing this package

* switches JAX to float64 (the core's formulas subtract close numbers), and
* pins the process to one CPU core before JAX starts its CPU runtime, unless
  ``FPILCO_CPU_AFFINITY=all`` is set. Two reasons, both measured on the 2-core machines we run
  on: XLA's CPU runtime deadlocked when two of its threads ran LAPACK factorisations of the
  same program concurrently (jax 0.10.2), and one thread per job was also the fastest setting
  (``shared/PERFORMANCE.md``). Run independent jobs (seeds, methods) as separate processes.
  ``FPILCO_CPU=<n>`` chooses the core; by default the process id picks one of the allowed cores,
  which spreads concurrent processes.
"""

import os

import jax


def _pin_to_one_core() -> None:
    if os.environ.get("FPILCO_CPU_AFFINITY", "").lower() == "all":
        return
    if not hasattr(os, "sched_setaffinity"):
        return
    allowed = sorted(os.sched_getaffinity(0))
    if len(allowed) <= 1:
        return
    choice = os.environ.get("FPILCO_CPU")
    core = allowed[int(choice) % len(allowed)] if choice else allowed[os.getpid() % len(allowed)]
    os.sched_setaffinity(0, {core})


_pin_to_one_core()
jax.config.update("jax_enable_x64", True)
