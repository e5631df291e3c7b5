"""Process set-up for running fpilco's JAX code fast: one explicit call, never an import effect.

``import algorithms.core`` only switches JAX to float64. Everything that changes the process is
here, in :func:`configure`, which the ``fpilco`` command line, the test suite and every worker
process call before their first JAX computation. Library users may call it too, or not at all.

Why each setting (numbers in ``docs/performance.md``):

* **One core per process.** The core is many tiny operations; XLA's CPU thread pool costs more
  than it gains, and on 2-core machines jax 0.10.2's CPU runtime deadlocked when two of its
  threads ran LAPACK factorisations at once. Run independent jobs as separate processes.
  Every thread is pinned, also those numpy's OpenBLAS started before the call.
* **One BLAS thread.** On one core, a BLAS call split over threads waits for the scheduler,
  and OpenBLAS's idle threads spin against the computation.
* **512-bit vectors on AVX-512 CPUs** (XLA prefers 256-bit ones; a few per cent faster here).
  Only effective before JAX's CPU backend starts.
* **Persistent compilation cache**, one directory per CPU model, so a new process running the
  same functions on the same shapes loads them instead of compiling.

If you import ``algorithms.core`` in your own program on a machine with few cores and JAX
hangs inside a Cholesky or a solve, call ``configure()`` first (see the README).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

DEFAULT_CACHE = "default"


@dataclass(frozen=True)
class RuntimeSettings:
    """What :func:`configure` set up.

    Attributes:
        cpu: the core every thread is pinned to, or None when affinity was left alone.
        blas_threads: the BLAS thread limit, or None when left alone.
        compilation_cache: the persistent cache directory, or None when off.
        wide_vectors: whether ``--xla_cpu_prefer_vector_width=512`` was added to ``XLA_FLAGS``.
    """

    cpu: int | None
    blas_threads: int | None
    compilation_cache: Path | None
    wide_vectors: bool


_allowed_before_pinning: tuple[int, ...] | None = None


def allowed_cpus() -> tuple[int, ...]:
    """The cores this process may use: those it had before :func:`configure` pinned it (worker
    processes are spread over them), else its current affinity (empty where unknown)."""
    if _allowed_before_pinning is not None:
        return _allowed_before_pinning
    if not hasattr(os, "sched_getaffinity"):
        return ()
    return tuple(sorted(os.sched_getaffinity(0)))


def configure(
    *,
    cpu: int | str | None = "auto",
    blas_threads: int | None = 1,
    compilation_cache: str | os.PathLike | None = DEFAULT_CACHE,
    wide_vectors: bool = True,
) -> RuntimeSettings:
    """Set the process up for fpilco's JAX code (see the module docstring).

    Args:
        cpu: ``"auto"`` pins every thread to one allowed core, chosen by ``FPILCO_CPU=<n>``
            (an index into the allowed cores) or else the first core no other fpilco process
            holds (:func:`_claim_free_core`; two runs started side by side get one core each);
            an int pins to that index of the allowed cores; None leaves affinity alone.
            ``FPILCO_CPU_AFFINITY=all`` in the environment overrides to None.
        blas_threads: BLAS threads (``OPENBLAS_NUM_THREADS`` for libraries loaded later,
            ``threadpoolctl`` for those already loaded); None leaves BLAS alone.
        compilation_cache: ``"default"`` (``$FPILCO_JAX_CACHE``, else
            ``$XDG_CACHE_HOME/fpilco/jax/<machine>``; ``FPILCO_JAX_CACHE=off`` turns it off),
            a directory, or None for no persistent cache. A directory set through JAX's own
            ``JAX_COMPILATION_CACHE_DIR`` is left alone.
        wide_vectors: on AVX-512 CPUs ask XLA for 512-bit vectors, unless ``XLA_FLAGS``
            already names a width.
    Returns: the :class:`RuntimeSettings` in force.
    """
    if os.environ.get("FPILCO_CPU_AFFINITY", "").lower() == "all":
        cpu = None
    if blas_threads is not None:
        if not isinstance(blas_threads, int) or blas_threads < 1:
            raise ValueError(f"blas_threads must be an integer >= 1 or None, got {blas_threads!r}")
        os.environ["OPENBLAS_NUM_THREADS"] = str(blas_threads)
        import threadpoolctl

        threadpoolctl.threadpool_limits(limits=blas_threads, user_api="blas")
    pinned = _pin_every_thread(cpu)
    widened = _prefer_wide_vectors() if wide_vectors else False
    cache = _configure_compilation_cache(compilation_cache)
    return RuntimeSettings(pinned, blas_threads, cache, widened)


def _pin_every_thread(cpu: int | str | None) -> int | None:
    global _allowed_before_pinning
    allowed = allowed_cpus()
    _allowed_before_pinning = allowed
    if cpu is None or not hasattr(os, "sched_setaffinity") or not allowed:
        return None
    if cpu == "auto":
        choice = os.environ.get("FPILCO_CPU")
        core = allowed[int(choice) % len(allowed)] if choice else _claim_free_core(allowed)
    elif isinstance(cpu, int) and not isinstance(cpu, bool):
        core = allowed[cpu % len(allowed)]
    else:
        raise ValueError(f"cpu must be 'auto', an integer or None, got {cpu!r}")
    for thread in _thread_ids():
        with contextlib.suppress(OSError):  # the thread ended meanwhile
            os.sched_setaffinity(thread, {core})
    return core


_core_claim: tuple[int, object] | None = None  # (core, its open locked file) this process holds


def core_lock_dir() -> Path:
    """Where processes claim cores: ``$FPILCO_CORE_LOCKS``, else ``<tmp>/fpilco-cores``."""
    return Path(os.environ.get("FPILCO_CORE_LOCKS") or Path(tempfile.gettempdir(),
                                                             "fpilco-cores"))


def _claim_free_core(allowed: tuple[int, ...]) -> int:
    """A core of ``allowed`` that no other fpilco process holds, claimed for this process's
    life by an exclusive ``flock`` on ``core_lock_dir()/cpu<N>.lock`` (the operating system
    releases it when the process ends, however it ends). The search starts at the process id,
    so concurrent processes spread; when every core is held, the process id picks one."""
    global _core_claim
    if _core_claim is not None and _core_claim[0] in allowed:
        return _core_claim[0]  # configured before: keep the core this process holds
    start = os.getpid() % len(allowed)
    try:
        core_lock_dir().mkdir(parents=True, exist_ok=True)
    except OSError:
        return allowed[start]
    for offset in range(len(allowed)):
        core = allowed[(start + offset) % len(allowed)]
        try:
            handle = open(core_lock_dir() / f"cpu{core}.lock", "a")  # noqa: SIM115 (held)
        except OSError:
            continue
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        if _core_claim is not None:
            _core_claim[1].close()
        _core_claim = (core, handle)
        return core
    return allowed[start]


def _thread_ids() -> list[int]:
    """Every thread of this process (Linux ``/proc``), or just this one (0) elsewhere."""
    try:
        return [int(name) for name in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def cpuinfo_lines(*prefixes: str) -> list[str] | None:
    """The lines of ``/proc/cpuinfo`` starting with one of ``prefixes`` (None without it)."""
    try:
        with open("/proc/cpuinfo") as handle:
            return [line for line in handle if line.startswith(prefixes)]
    except OSError:
        return None


def cpu_flags() -> set[str]:
    """The CPU's feature flags (empty where unknown)."""
    lines = cpuinfo_lines("flags")
    return set(lines[0].partition(":")[2].split()) if lines else set()


def _prefer_wide_vectors() -> bool:
    flags = os.environ.get("XLA_FLAGS", "")
    if "avx512f" in cpu_flags() and "xla_cpu_prefer_vector_width" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_cpu_prefer_vector_width=512".strip()
        return True
    return False


def machine_tag() -> str:
    """A short name of this CPU (model and feature flags): compiled code is specific to it."""
    lines = cpuinfo_lines("model name", "flags")
    if lines is None:
        import platform

        description = platform.processor() + platform.machine()
    else:
        description = "".join(sorted(set(lines)))
    return hashlib.sha256(description.encode()).hexdigest()[:16]


def default_compilation_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/fpilco/jax/<machine>`` (``~/.cache`` without ``XDG_CACHE_HOME``)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "fpilco" / "jax" / machine_tag()


def set_compilation_cache(directory: str | os.PathLike | None) -> Path | None:
    """Keep JAX's compiled programs in ``directory`` (created if needed); None turns it off.

    Takes effect for the compilations that follow. Returns the directory in use, or None when
    the cache is off or the directory cannot be created.
    """
    import jax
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


def _configure_compilation_cache(setting: str | os.PathLike | None) -> Path | None:
    import jax

    if setting is None:
        return set_compilation_cache(None)
    if setting != DEFAULT_CACHE:
        return set_compilation_cache(setting)
    from_environment = os.environ.get("FPILCO_JAX_CACHE", "").strip()
    if from_environment.lower() == "off":
        return set_compilation_cache(None)
    if jax.config.jax_compilation_cache_dir and not from_environment:
        return Path(jax.config.jax_compilation_cache_dir)  # the user's own JAX setting
    return set_compilation_cache(from_environment or default_compilation_cache_dir())
