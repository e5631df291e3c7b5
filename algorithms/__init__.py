"""Algorithms of fpilco: the JAX GP/belief core (``algorithms.core``) and the methods built on it.

Importing this package

* switches JAX to float64 (the core's formulas subtract close numbers), and
* pins the process (every thread of it) to one CPU core before JAX starts its CPU runtime,
  and limits BLAS to one thread (``OPENBLAS_NUM_THREADS=1`` for the libraries loaded later,
  ``threadpoolctl`` for those already loaded: OpenBLAS's idle threads spin, and on one core a
  BLAS call split over threads waits for the scheduler), unless ``FPILCO_CPU_AFFINITY=all``
  is set. Two reasons, both measured on the 2-core
  machines we run on: XLA's CPU runtime deadlocked when two of its threads ran LAPACK
  factorisations of the same program concurrently (jax 0.10.2), and one thread per job was
  also the fastest setting (``shared/PERFORMANCE.md``). Run independent jobs (seeds,
  methods) as separate processes.
  ``FPILCO_CPU=<n>`` chooses the core; by default the process id picks one of the allowed cores,
  which spreads concurrent processes.
* on CPUs with AVX-512, asks XLA's CPU compiler for 512-bit vectors
  (``--xla_cpu_prefer_vector_width=512`` appended to ``XLA_FLAGS``; XLA's default prefers
  256-bit ones). Measured on the Intel Xeon (AVX-512) 2-core guest, same process, programs
  compiled both ways and called alternately: value+gradient of the 60-step filtered rollout
  0.945x the time, of the unfiltered one 0.944x. Left alone when ``XLA_FLAGS`` already sets
  a vector width, and without effect when JAX's CPU backend started before this import.
* turns on JAX's persistent compilation cache (compiled programs kept on disk, so a new
  process running the same functions on the same shapes skips XLA's compiler: the Direct
  objective's 15 s became 3 s), in ``$XDG_CACHE_HOME/fpilco/jax/<machine>`` (default
  ``~/.cache``), one directory per CPU model and feature set so that a home directory shared
  by different machines never hands one machine another's code. ``FPILCO_JAX_CACHE=<dir>``
  chooses the directory, ``FPILCO_JAX_CACHE=off`` turns it off; a cache directory set through
  JAX's own configuration (``JAX_COMPILATION_CACHE_DIR``) is left alone. Cached programs are
  the compiled ones, so results are bit-identical with and without the cache.
"""

import contextlib
import hashlib
import os
from pathlib import Path

if os.environ.get("FPILCO_CPU_AFFINITY", "").lower() != "all":
    # One BLAS thread in a process pinned to one core (see the module docstring), for the BLAS
    # libraries loaded from now on; _pin_to_one_core limits those loaded before.
    os.environ["OPENBLAS_NUM_THREADS"] = "1"

import jax
import threadpoolctl


def _allowed_cpus() -> tuple[int, ...]:
    if not hasattr(os, "sched_getaffinity"):
        return ()
    return tuple(sorted(os.sched_getaffinity(0)))


# The cores this process was allowed before pinning; worker processes (e.g. the Direct
# training's, ``DirectConfig.workers``) are spread over them.
ALLOWED_CPUS = _allowed_cpus()


def _process_thread_ids() -> list[int]:
    """Every thread of this process (Linux ``/proc``), or just this one (0) elsewhere."""
    try:
        return [int(name) for name in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def _pin_to_one_core() -> None:
    """Pin every thread of the process to one of the allowed cores.

    ``sched_setaffinity`` moves one thread only, and the threads started before this import
    (those of numpy's and scipy's OpenBLAS, when they were imported first) kept every core:
    measured in ``fpilco bench belief`` (Intel Xeon 2-core guest), one of them spun at 59 % of
    a core, also on the core of the Direct training's worker, whose computation then had 67 %
    of it, and an evaluation with workers took 237-257 ms instead of 156-194 ms.
    """
    if os.environ.get("FPILCO_CPU_AFFINITY", "").lower() == "all":
        return
    if not hasattr(os, "sched_setaffinity"):
        return
    allowed = list(ALLOWED_CPUS)
    if len(allowed) <= 1:
        return
    choice = os.environ.get("FPILCO_CPU")
    core = allowed[int(choice) % len(allowed)] if choice else allowed[os.getpid() % len(allowed)]
    # BLAS libraries loaded before this import started their threads for every core; on one
    # core, a BLAS call split between two of them waits for the scheduler (an AR GP fit took
    # 74-78 s instead of 3-6 s with numpy imported first and every thread pinned).
    threadpoolctl.threadpool_limits(limits=1, user_api="blas")
    for thread in _process_thread_ids():
        with contextlib.suppress(OSError):  # the thread ended meanwhile
            os.sched_setaffinity(thread, {core})


_pin_to_one_core()
jax.config.update("jax_enable_x64", True)


def _cpuinfo_lines(*prefixes: str) -> list[str] | None:
    """The lines of ``/proc/cpuinfo`` that start with one of ``prefixes`` (None without it)."""
    try:
        with open("/proc/cpuinfo") as handle:
            return [line for line in handle if line.startswith(prefixes)]
    except OSError:
        return None


def _cpu_flags() -> set[str]:
    lines = _cpuinfo_lines("flags")
    return set(lines[0].partition(":")[2].split()) if lines else set()


def _prefer_wide_vectors() -> None:
    flags = os.environ.get("XLA_FLAGS", "")
    if "avx512f" in _cpu_flags() and "xla_cpu_prefer_vector_width" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_cpu_prefer_vector_width=512".strip()


_prefer_wide_vectors()


def _machine_tag() -> str:
    """A short name of this CPU (model and feature flags): compiled code is specific to it."""
    lines = _cpuinfo_lines("model name", "flags")
    if lines is None:
        import platform

        description = platform.processor() + platform.machine()
    else:
        description = "".join(sorted(set(lines)))
    return hashlib.sha256(description.encode()).hexdigest()[:16]


def default_compilation_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/fpilco/jax/<machine>`` (``~/.cache`` without ``XDG_CACHE_HOME``)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "fpilco" / "jax" / _machine_tag()


def configure_compilation_cache(directory: str | os.PathLike | None) -> Path | None:
    """Keep JAX's compiled programs in ``directory`` (created if needed); None turns it off.

    Takes effect for the compilations that follow, also after earlier ones. Returns the
    directory in use, or None when the cache is off or the directory cannot be created.
    """
    from jax.experimental.compilation_cache import compilation_cache

    path = None
    if directory is not None:
        path = Path(directory).expanduser()
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError:
            path = None
    jax.config.update("jax_compilation_cache_dir", None if path is None else str(path))
    compilation_cache.reset_cache()  # the next compilation opens the cache anew
    return path


def _configure_default_cache() -> None:
    setting = os.environ.get("FPILCO_JAX_CACHE", "").strip()
    if setting.lower() == "off" or jax.config.jax_compilation_cache_dir:
        return
    configure_compilation_cache(setting or default_compilation_cache_dir())


_configure_default_cache()
