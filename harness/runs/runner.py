"""Running an experiment's jobs in parallel: local worker processes or a Ray cluster.

Each job runs in its own process on one core (``algorithms.runtime.configure``); a job starts
once the jobs it depends on are done. A finished job is stored atomically (its ``job.json``
last), so an interrupted experiment resumes where it stopped, inside a learning run at its
last finished episode, and a second invocation with the same arguments recomputes nothing.
Results do not depend on the executor or the number of workers: each job is a pure function
of its parameters.

* ``executor="local"``: ``workers`` processes of this machine (spawned, each pinned to its
  own core for its lifetime, so compiled programs are reused from job to job).
* ``executor="ray"``: Ray tasks of one CPU each, on a new local Ray instance or on the
  cluster at ``address`` (``pip install 'fpilco[ray]'``). The experiment folder must be
  visible to every node (a shared file system).
"""

from __future__ import annotations

import concurrent.futures
import json
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness.records.files import (
    differences,
    identity,
    load_or_create_config,
    software_versions,
    write_json_atomically,
)
from harness.runs.experiments import (
    EXPERIMENT_FILE,
    EXPERIMENT_KIND,
    ExperimentSpec,
    Job,
    experiment_spec,
    is_done,
    job_dir,
    jobs_of,
    run_job,
    spec_record_with_defaults,
)

EXECUTORS = ("local", "ray")


@dataclass(frozen=True)
class Execution:
    """How an experiment's jobs run: the keyword options of :func:`run_experiment`, which
    travel together to its pool and scheduler (none changes a result).

    Attributes:
        workers: processes (local) or parallel Ray tasks; None: one per usable core.
        executor: ``"local"`` or ``"ray"`` (module docstring).
        address: the Ray cluster's address (None: a new local Ray instance).
        plugins: plugin modules (``algorithms.methods.load_plugin``) each job loads first.
        progress: show progress bars (else one line per finished job through ``log``).
        log: where the lines without progress bars go (None: standard error).
    """

    workers: int | None = None
    executor: str = "local"
    address: str | None = None
    plugins: tuple[str, ...] = ()
    progress: bool = True
    log: Callable[[str], None] | None = None

    def __post_init__(self) -> None:
        if self.executor not in EXECUTORS:
            raise ValueError(f"unknown executor {self.executor!r}; executors: "
                             f"{', '.join(EXECUTORS)}")
        object.__setattr__(self, "workers", max(1, self.workers or len(_allowed_cpus()) or 1))
        object.__setattr__(self, "plugins", tuple(self.plugins))
        object.__setattr__(self, "log", self.log or _print_to_stderr)


def run_experiment(name: str, out_dir: Path | str, *, preset: str | None = None,
                   seeds: tuple[int, ...] | None = None, config_file: Path | str | None = None,
                   **options: Any) -> list[dict[str, Any]]:
    """Run experiment ``name`` into ``out_dir``; returns the records of all its jobs.

    ``preset`` (default: the experiment's), ``seeds`` and ``config_file`` give its learner,
    sizes and seeds (:func:`~harness.runs.experiments.experiment_spec`); the other keywords
    are the fields of :class:`Execution`, how its jobs run (``workers``, ``executor``,
    ``address``, ``plugins``, ``progress``, ``log``).

    Raises:
        ValueError: unknown experiment, preset or executor; ``out_dir`` holding another
            experiment or a corrupt job; a job that failed (after the others finished).
        TypeError: a keyword that is no field of :class:`Execution`.
    """
    execution = Execution(**options)
    spec = experiment_spec(name, preset, seeds, config_file)
    out_dir = Path(out_dir)
    jobs = _prepare_folder(out_dir, spec, execution.plugins)
    pending = [job for job in jobs if not is_done(out_dir, job)]
    if not pending:
        execution.log(f"{name}: all {len(jobs)} jobs already done in {out_dir}")
        return _records(out_dir, jobs)
    failures = _run_pending(jobs, pending, out_dir, execution)
    if failures:
        raise ValueError(f"{len(failures)} job(s) of {name} failed (finished jobs are kept; "
                         "run again to retry): " + "; ".join(failures))
    return _records(out_dir, jobs)


def _print_to_stderr(line: str) -> None:
    """The default ``log``: one line on standard error, at once."""
    print(line, file=sys.stderr, flush=True)


def _prepare_folder(out_dir: Path, spec: ExperimentSpec, plugins: tuple[str, ...]) -> list[Job]:
    """Create ``out_dir``'s ``experiment.json`` or check that it holds this experiment (grown
    by new seeds where :func:`_grow_seeds` allows); returns the experiment's jobs."""
    record = {**spec.to_record(), "plugins": list(plugins), "versions": software_versions()}
    _grow_seeds(out_dir, record)
    load_or_create_config(out_dir, record, EXPERIMENT_KIND, file_name="experiment.json",
                          normalise=spec_record_with_defaults)
    return jobs_of(spec)


def _run_pending(jobs: list[Job], pending: list[Job], out_dir: Path,
                 execution: Execution) -> list[str]:
    """Run the ``pending`` of the experiment's ``jobs`` on a new pool; returns one line per
    job that failed or could not run. An interruption (Ctrl-C, SIGTERM) stops the workers
    without waiting for them; the finished jobs stay stored."""
    done = {job.job_id for job in jobs} - {job.job_id for job in pending}
    submit, close = (_local_pool(execution.workers) if execution.executor == "local"
                     else _ray_pool(execution.workers, execution.address))
    interrupted = True  # until the loop ends normally: stop the workers, do not wait for them
    previous_handler = _stop_on_sigterm()
    try:
        with _progress(execution.progress, jobs, done, out_dir) as (advance, show):
            failures = _schedule(
                pending, done, lambda job: submit(job, str(out_dir), execution.plugins),
                advance, show if execution.progress else execution.log)
        interrupted = False
    finally:
        close(interrupted)
        if previous_handler is not None:
            signal.signal(signal.SIGTERM, previous_handler)
    return failures


def _schedule(pending: list[Job], done: set[str], submit: Callable[[Job], Any],
              advance: Callable[[Job | None], None], say: Callable[[str], None]) -> list[str]:
    """Submit each of ``pending`` once the jobs it depends on are ``done``, and wait for them
    all; returns one line per job that failed (reported after the others finish) or was not
    run because a job it needs failed. ``advance`` follows the progress, ``say`` tells of
    each finished job."""
    failures: list[str] = []
    running: dict[Any, Job] = {}
    while pending or running:
        ready = [job for job in pending if set(job.depends_on) <= done]
        for job in ready:
            pending.remove(job)
            running[submit(job)] = job
        if not running:  # the remaining jobs depend on failed ones
            failures.extend(f"{job.job_id}: not run (a job it needs failed)" for job in pending)
            break
        finished, _ = concurrent.futures.wait(
            list(running), timeout=2.0, return_when=concurrent.futures.FIRST_COMPLETED)
        advance(None)
        for future in finished:
            job = running.pop(future)
            try:
                future.result()
            except Exception as error:  # reported after the others finish
                failures.append(f"{job.job_id}: {type(error).__name__}: {error}")
                say(f"job {job.job_id} failed: {error}")
                continue
            done.add(job.job_id)
            advance(job)
            say(f"job {job.job_id} done")
    return failures


def _grow_seeds(out_dir: Path, record: dict[str, Any]) -> None:
    """Let ``--seeds`` grow an experiment folder: when its ``experiment.json`` differs from
    ``record`` only in holding fewer seeds, all of them among the new ones, it is rewritten
    with the new seeds (atomically). Job ids name their seed and every job depends on its
    parameters alone, so the finished jobs stay done and only the new seeds' jobs run."""
    path = out_dir / EXPERIMENT_FILE
    try:
        existing = json.loads(path.read_text())
    except (OSError, ValueError):
        return  # no folder yet, or one that load_or_create_config refuses with its reason
    if not isinstance(existing, dict) or not isinstance(existing.get("seeds"), list):
        return
    old, new = existing["seeds"], record["seeds"]
    if old == new or not set(old) <= set(new):
        return
    grown = {**spec_record_with_defaults(existing), "seeds": new}
    if differences(identity(grown), identity({**record, "kind": existing.get("kind")})):
        return  # another configuration as well: refused below with every difference
    write_json_atomically(path, {**existing, "seeds": new})


def _stop_on_sigterm():
    """Make SIGTERM to this process stop the experiment as Ctrl-C does (the pool's workers
    are ended too, finished jobs kept); returns the previous handler (None off the main
    thread, where handlers cannot be set)."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    return signal.signal(signal.SIGTERM, interrupt)


def _records(out_dir: Path, jobs: list[Job]) -> list[dict[str, Any]]:
    return [json.loads((job_dir(out_dir, job.job_id) / "job.json").read_text()) for job in jobs]


def _allowed_cpus() -> tuple[int, ...]:
    from algorithms import runtime

    return runtime.allowed_cpus()


# -- local processes ------------------------------------------------------------------------

def _init_local_worker(cpus: tuple[int, ...]) -> None:
    """Pin a pool worker to a core that no other fpilco process holds (the flock claim of
    :func:`algorithms.runtime.configure`), so that the workers of one experiment, of two
    experiments run side by side and ``fpilco run`` s beside them each get a core of their own
    while there are free ones. (Pinning by the worker's index in its pool put the first worker
    of every experiment on the same core.)"""
    from algorithms import runtime

    if cpus and os.environ.get("FPILCO_CPU_AFFINITY", "").lower() != "all":
        # every usable core first (a spawned process inherits the controller's affinity), so
        # that the claim may pick any of them and a job's own worker processes (the Direct
        # fit's) may use the others; FPILCO_CPU would pin every worker to one core
        os.sched_setaffinity(0, set(cpus))
        os.environ.pop("FPILCO_CPU", None)
        runtime.configure()
    else:
        runtime.configure(cpu=None)


def _local_pool(workers: int):
    context = multiprocessing.get_context("spawn")
    pool = concurrent.futures.ProcessPoolExecutor(
        max_workers=workers, mp_context=context, initializer=_init_local_worker,
        initargs=(_allowed_cpus(),))

    def submit(job: Job, out: str, plugins: tuple[str, ...]):
        return pool.submit(run_job, job, out, plugins)

    def close(interrupted: bool = False) -> None:
        if interrupted:
            # concurrent.futures has no public way to stop running workers before Python
            # 3.14's terminate_workers(): end each process; its unfinished job is redone on
            # resume (every file of a job is written atomically).
            for process in list(getattr(pool, "_processes", {}).values()):
                with suppress(OSError):
                    process.terminate()
        pool.shutdown(wait=not interrupted, cancel_futures=True)

    return submit, close


# -- Ray ------------------------------------------------------------------------------------

def _ray_job(job: Job, out: str, plugins: tuple[str, ...]) -> dict[str, Any]:
    from algorithms import runtime

    runtime.configure()
    return run_job(job, out, plugins)


def _ray_pool(workers: int, address: str | None):
    try:
        import ray
    except ImportError as error:
        raise ValueError("the Ray executor needs Ray: pip install 'fpilco[ray]'") from error
    started_here = not ray.is_initialized()
    if started_here:
        source = str(Path(__file__).resolve().parents[2])
        options: dict[str, Any] = {"runtime_env": {"env_vars": {
            "PYTHONPATH": os.pathsep.join(filter(None, [source, os.environ.get("PYTHONPATH")])),
            "OPENBLAS_NUM_THREADS": "1"}}, "include_dashboard": False,
            "logging_level": "error", "log_to_driver": False}
        if address:
            ray.init(address=address, **options)
        else:
            ray.init(num_cpus=workers, **options)
    remote = ray.remote(num_cpus=1, max_calls=1)(_ray_job)

    def submit(job: Job, out: str, plugins: tuple[str, ...]):
        return remote.remote(job, out, plugins).future()

    def close(interrupted: bool = False) -> None:
        if started_here:
            ray.shutdown()

    return submit, close


# -- progress -------------------------------------------------------------------------------

@contextmanager
def _progress(enabled: bool, jobs: list[Job], done: set[str], out_dir: Path
              ) -> Iterator[tuple[Callable[[Job | None], None], Callable[[str], None]]]:
    """``(advance, show)``: ``advance(job)`` after a job finished (None: refresh the episode
    count from the job folders), ``show(line)`` prints above the bars."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                        TimeElapsedColumn(), console=Console(file=sys.stderr),
                        disable=not enabled)
    total_episodes = sum(job.episodes for job in jobs)
    with progress:
        job_bar = progress.add_task("jobs", total=len(jobs), completed=len(done))
        episode_bar = progress.add_task("episodes", total=max(total_episodes, 1),
                                        completed=_episodes_done(jobs, out_dir))
        last = {"time": 0.0}

        def advance(job: Job | None) -> None:
            if job is not None:
                progress.advance(job_bar)
            if job is not None or time.monotonic() - last["time"] > 5.0:
                last["time"] = time.monotonic()
                progress.update(episode_bar, completed=_episodes_done(jobs, out_dir))

        yield advance, progress.console.print


def _episodes_done(jobs: list[Job], out_dir: Path) -> int:
    count = 0
    for job in jobs:
        summary = job_dir(out_dir, job.job_id) / "summary.jsonl"
        if job.episodes and summary.exists():
            with suppress(OSError):
                count += len(summary.read_text().splitlines())
    return count
