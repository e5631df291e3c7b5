"""Worker processes that evaluate the Direct objective on shards of the trajectories.

The Direct objective (``docs/direct-method.md``) is a sum over trajectories, so ``W`` processes,
each pinned to its own core and holding a contiguous shard of the trajectories, evaluate it
about ``W`` times faster per L-BFGS-B iteration than one process (``DirectConfig.workers``).
The training's own process evaluates the first shard and ``W - 1`` worker processes the others:
it would otherwise sit idle while they compute, and one process fewer starts on the shared
cores. Processes, not threads: one thread per XLA runtime is both the fastest setting and the
one that does not deadlock in LAPACK (see :mod:`algorithms.runtime`). The first shard also
carries the SNR barrier, so the shards' values and gradients add up to the whole objective;
they are summed in shard order, so a training is reproducible for a given number of workers
(not bit-identical across different numbers: the sum is associated differently).

Each worker compiles its shard's objective as soon as it starts, on placeholder parameters of
the final shapes, so the compilation overlaps the parent's initialisation (the AR GP fit). The
shards have equal shapes (a short shard repeats its last trajectory with weight 0, which costs
nothing: the longest shard sets the pace), so with the persistent compilation cache on (see
:mod:`algorithms.runtime`) the workers compile one at a time and all but the first load the
first one's program from the cache, and so does the training's own process once the workers
have answered: one compilation instead of ``W`` competing for the cores. Timings:
``docs/performance.md``. With the delivered-frame flags of a camera that loses frames, each
shard carries its trajectories' flags beside their weights (all True for the padding).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import pickle
import signal
import struct
import subprocess
import sys
import tempfile
import traceback
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import jax
import numpy as np

import algorithms
from algorithms import runtime
from algorithms.core.direct_coordinates import _loss_and_gradient
from algorithms.core.direct_params import DirectData, DirectLossSettings


def padded_shard(data: DirectData, start: int, stop: int, size: int) -> DirectData:
    """Trajectories ``start:stop`` of ``data`` (``Z``, ``U``, the flags ``valid`` and the
    weights, ones where None) padded to ``size`` by repeating the last one, with weight 0 (and
    every frame delivered) for the padding: equal shard shapes share one compiled program.
    The prior and the barrier's weight are ``data``'s."""
    rows = np.minimum(np.arange(start, start + size), stop - 1)
    padding = np.arange(start, start + size) >= stop
    weights = np.ones(len(data.Z)) if data.weights is None else np.asarray(data.weights, float)
    flags = None
    if data.valid is not None:
        flags = np.asarray(data.valid, dtype=bool)[rows]
        flags[padding] = True
    return replace(data, Z=np.asarray(data.Z)[rows], U=np.asarray(data.U)[rows],
                   weights=np.where(padding, 0.0, weights[rows]), valid=flags)


def shard_bounds(num_trajectories: int, num_shards: int) -> list[tuple[int, int]]:
    """Contiguous ``[start, stop)`` ranges of ``num_shards`` near-equal shards (larger first)."""
    num_shards = max(1, min(num_shards, num_trajectories))
    sizes = [num_trajectories // num_shards + (i < num_trajectories % num_shards)
             for i in range(num_shards)]
    stops = np.cumsum(sizes)
    return [(int(stop - size), int(stop)) for size, stop in zip(sizes, stops, strict=True)]


def _worker_cpus(count: int) -> list[int | None]:
    """The core of each worker (None: leave unpinned): the parent's original cores in turn,
    those it is not running on first (the first worker compiles while the parent initialises).
    """
    cpus = runtime.allowed_cpus()
    if os.environ.get("FPILCO_CPU_AFFINITY", "").lower() == "all" or len(cpus) <= 1:
        return [None] * count
    current = os.sched_getaffinity(0)
    order = [cpu for cpu in cpus if cpu not in current] + [cpu for cpu in cpus if cpu in current]
    return [order[i % len(order)] for i in range(count)]


def _set_affinity(pid: int, cpu: int | None) -> None:
    """Move a just-started worker to its core at once: a child inherits the parent's single
    pinned core, and the workers' interpreter start-up and imports would otherwise share it
    with the parent's initialisation until each worker pinned itself."""
    if cpu is not None:
        with contextlib.suppress(OSError):  # the worker re-pins itself when it reads its shard
            os.sched_setaffinity(pid, {cpu})


def _send(stream, message) -> None:
    payload = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(struct.pack("<Q", len(payload)) + payload)
    stream.flush()


def _receive(stream):
    header = stream.read(8)
    if len(header) < 8:
        raise EOFError("the other end closed the pipe")
    (size,) = struct.unpack("<Q", header)
    payload = stream.read(size)
    if len(payload) < size:
        raise EOFError("the other end closed the pipe mid-message")
    return pickle.loads(payload)


def _serve(requests, replies) -> None:
    """Worker loop: a shard message, then ``("fixed", fixed)`` / ``("evaluate", free)`` until
    ``None`` or the end of the input."""
    shard = _receive(requests)
    # Every thread on the worker's core (before the XLA runtime starts its threads), one BLAS
    # thread, the parent's compilation cache.
    if shard["cpu"] is not None:
        os.sched_setaffinity(0, {shard["cpu"]})
    runtime.configure(cpu=None if shard["cpu"] is None else "auto",
                      compilation_cache=shard["cache_dir"])
    data, settings = shard["data"].as_arrays(), shard["settings"]
    template_free, fixed = shard["template"]
    # Trace and lower at once, compile while the parent initialises (the placeholder values do
    # not matter). With the persistent cache on, compile one worker at a time: the shards have
    # equal shapes, so the first one's program serves the others from the cache.
    program = None
    with contextlib.suppress(Exception):
        lowered = _loss_and_gradient.lower(template_free, fixed, data, settings=settings)
        with _compile_lock(shard["lock_path"] if shard["cache_dir"] else None):
            program = lowered.compile()

    def evaluate(free, fixed):
        try:
            value, grad = program(free, fixed, data)
        except (TypeError, ValueError):  # no program, or other shapes than the template's
            value, grad = _loss_and_gradient(free, fixed, data, settings=settings)
        return float(value), {name: np.asarray(g) for name, g in grad.items()}

    while True:
        try:
            request = _receive(requests)
        except EOFError:
            return
        if request is None:
            return
        kind, payload = request
        try:
            if kind == "fixed":
                fixed = payload
                _send(replies, ("ok", None))
            else:
                _send(replies, ("ok", evaluate(payload, fixed)))
        except Exception:  # reported to the parent, which raises
            _send(replies, ("error", traceback.format_exc()))


_WORKER_COMMAND = "from algorithms.core.direct_workers import serve_stdio; serve_stdio()"


@contextlib.contextmanager
def _compile_lock(path: str | None):
    if path is None:
        yield
        return
    with open(path, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _worker_environment() -> dict:
    """The parent's environment, with this checkout's ``algorithms`` first on the path."""
    environment = dict(os.environ)
    root = str(Path(algorithms.__file__).resolve().parents[1])
    environment["PYTHONPATH"] = os.pathsep.join(
        [root, *filter(None, environment.get("PYTHONPATH", "").split(os.pathsep))]
    )
    return environment


class DirectWorkerPool:
    """``W`` worker processes, each evaluating the Direct objective on a trajectory shard.

    Workers are fresh interpreters (:func:`serve_stdio`) talking over pipes, so nothing of the
    caller's ``__main__`` is re-run in them (no ``if __name__ == "__main__"`` guard needed,
    unlike multiprocessing's spawn). Use as a context manager; the processes end on exit, also
    on errors and interrupts.

    Args:
        data: the whole :class:`~algorithms.core.direct_params.DirectData` (numpy arrays); the
            first worker's shard carries its ``barrier_weight``, the others 0 (pass 0 when
            the caller evaluates another shard with the barrier).
        bounds: ``[start, stop)`` trajectory ranges, one per worker (:func:`shard_bounds`).
        settings: the objective's :class:`~algorithms.core.direct_params.DirectLossSettings`.
        template: placeholder coordinates ``(free, fixed)`` (numpy dicts) of the final shapes,
            compiled for by each worker at start.
        shard_size: the padded size of every shard (default: the largest of ``bounds``).
    """

    def __init__(self, data: DirectData, bounds: Sequence[tuple[int, int]],
                 settings: DirectLossSettings, template: tuple[dict, dict],
                 shard_size: int | None = None) -> None:
        self._processes: list[subprocess.Popen] = []
        handle, self._lock_path = tempfile.mkstemp(prefix="fpilco-direct-compile-", suffix=".lock")
        os.close(handle)
        if shard_size is None:
            shard_size = max(stop - start for start, stop in bounds)
        environment = _worker_environment()
        message = {"cache_dir": jax.config.jax_compilation_cache_dir,
                   "lock_path": self._lock_path, "settings": settings, "template": template}
        try:
            for index, ((start, stop), cpu) in enumerate(
                zip(bounds, _worker_cpus(len(bounds)), strict=True)
            ):
                shard = padded_shard(data, start, stop, shard_size)
                self._start(environment, cpu, {**message, "data": replace(
                    shard, barrier_weight=shard.barrier_weight if index == 0 else 0.0)})
        except BaseException:
            self.close(wait_s=0.0)
            raise

    def _start(self, environment: dict, cpu: int | None, message: dict) -> None:
        """Start one worker on ``cpu`` and hand it its shard ``message``."""
        process = subprocess.Popen(
            [sys.executable, "-c", _WORKER_COMMAND],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=environment,
        )
        self._processes.append(process)
        _set_affinity(process.pid, cpu)
        _send(process.stdin, {**message, "cpu": cpu})

    def __enter__(self) -> DirectWorkerPool:
        return self

    def __exit__(self, exc_type, exc_value, traceback_) -> None:
        # After an error or Ctrl-C, do not wait for workers that may still be compiling.
        self.close(wait_s=0.0 if exc_type is not None else 5.0)

    def _lost(self, index: int) -> RuntimeError:
        return RuntimeError(
            f"Direct worker {index} ended unexpectedly (exit code "
            f"{self._processes[index].poll()}); its error, if any, is on standard error above"
        )

    def _broadcast(self, message) -> list:
        self._send_all(message)
        return self._receive_all()

    def _send_all(self, message) -> None:
        for index, process in enumerate(self._processes):
            try:
                _send(process.stdin, message)
            except OSError as error:
                raise self._lost(index) from error

    def _receive_all(self) -> list:
        replies = []
        for index, process in enumerate(self._processes):
            try:
                status, payload = _receive(process.stdout)
            except (EOFError, OSError) as error:
                raise self._lost(index) from error
            if status != "ok":
                raise RuntimeError(f"Direct worker {index} failed:\n{payload}")
            replies.append(payload)
        return replies

    def set_fixed(self, fixed: dict) -> None:
        """Hand every worker the fixed (not optimised) values, numpy arrays by name."""
        self._broadcast(("fixed", fixed))

    def evaluate(self, free: dict) -> tuple[float, dict]:
        """The workers' shards' objective and gradient (dict by coordinate) at ``free`` (numpy)."""
        self.submit(free)
        return self.collect()

    def submit(self, free: dict) -> None:
        """Start an evaluation at ``free`` (numpy) in every worker; :meth:`collect` its result.
        The caller can evaluate a shard of its own meanwhile."""
        self._send_all(("evaluate", free))

    def collect(self) -> tuple[float, dict]:
        """The summed value and gradient of the evaluation :meth:`submit` started."""
        replies = self._receive_all()
        value = sum(reply[0] for reply in replies)
        grad = {name: sum(reply[1][name] for reply in replies) for name in replies[0][1]}
        return value, grad

    def close(self, wait_s: float = 5.0) -> None:
        """End the workers: ask them to stop, wait up to ``wait_s`` seconds each, then kill."""
        for process in self._processes:
            with contextlib.suppress(OSError, ValueError):
                _send(process.stdin, None)
                process.stdin.close()
        for process in self._processes:
            try:
                process.wait(timeout=wait_s)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
            process.stdout.close()
        self._processes = []
        with contextlib.suppress(OSError):
            os.remove(self._lock_path)


def serve_stdio() -> None:
    """A worker's entry point: requests on stdin, replies on the original stdout.

    Anything else the worker prints goes to stderr. Ctrl-C is left to the parent, which ends
    the worker by closing its input.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    replies = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    _serve(sys.stdin.buffer, replies)
