"""``fpilco prune``: shrink the finished learning runs of experiment folders to what the report
reads, so that a paper-scale experiment can be kept (and committed) whole.

A learning run writes per episode an MCAP log, a checkpoint, an evaluation file of every
execution and a figure (2-4 MB a run at the paper's sizes). Of a *finished* job (its
``job.json`` written) the report reads only ``config.json``, ``summary.jsonl``, ``job.json``
and, of the evaluations, their digest (:func:`harness.report.load.evaluation_digest`: the
prediction, each execution's loss and window cost, the mean cost per timestep). Pruning writes
that digest as ``evaluation_digest.npz`` and then removes the episode logs, checkpoints,
evaluations and figures; rerunning the job (``fpilco run --config <job>/config.json``)
recreates them bit for bit. Unfinished jobs, and jobs of other kinds (the common data set's
dynamics and policy jobs, whose files are small and read whole), are left as they are.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from harness.records.files import write_npz_atomically
from harness.report.load import DIGEST_FILE, evaluation_digest, load_experiment_record
from harness.runs.experiments import JOB_FILE, JOBS_FOLDER
from harness.runs.learn import SUMMARY_FILE

PRUNED_FOLDERS = ("episodes", "checkpoints", "evaluations", "figures")


def prune_experiment(folder: Path | str) -> list[str]:
    """Prune every finished learning run of the experiment ``folder`` (module docstring);
    returns the ids of the jobs pruned now. Raises ``ValueError`` for a folder that is not an
    fpilco experiment."""
    folder = Path(folder)
    load_experiment_record(folder)
    pruned = []
    for job in sorted((folder / JOBS_FOLDER).glob(f"*/{JOB_FILE}")):
        run_dir = job.parent
        if json.loads(job.read_text()).get("kind") != "learning-run":
            continue
        if not any((run_dir / name).exists() for name in PRUNED_FOLDERS):
            continue  # pruned before
        _write_digest(run_dir)
        for name in PRUNED_FOLDERS:
            shutil.rmtree(run_dir / name, ignore_errors=True)
        pruned.append(run_dir.name)
    return pruned


def _write_digest(run_dir: Path) -> None:
    """``evaluation_digest.npz`` of the run's learning episodes, written atomically before
    anything is removed (so an interrupted prune loses nothing; one interrupted after its
    evaluations were removed finds its digest and goes on)."""
    if (run_dir / DIGEST_FILE).exists() and not (run_dir / "evaluations").exists():
        return
    summaries = [json.loads(line) for line in (run_dir / SUMMARY_FILE).read_text().splitlines()
                 if line.strip()]
    episodes = [int(s["episode"]) for s in summaries if s.get("kind") == "learning"]
    write_npz_atomically(run_dir / DIGEST_FILE,
                         **evaluation_digest(run_dir, episodes, f"learning run {run_dir}"))
