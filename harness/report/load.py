"""Reading experiment folders for the report; a folder that is foreign, unfinished or missing a
file is refused with a ``ValueError`` that names what is missing and how to finish it."""

from __future__ import annotations

import json
import shlex
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harness.report.statistics import second_half
from harness.runs.config import RUN_KIND
from harness.runs.experiment_config import (
    ExperimentConfig,
    ExperimentSizes,
    migrate_experiment_record,
)
from harness.runs.experiments import (
    EXPERIMENT_FILE,
    EXPERIMENT_KIND,
    EXPERIMENTS,
    JOB_FILE,
    ExperimentSpec,
    job_dir,
    jobs_of,
)
from harness.runs.learn import EVALUATION_FOLDER, SUMMARY_FILE, episode_file

EVALUATION_ARRAYS = ("latent_cost", "predicted_cost_mean", "predicted_cost_var")
# The experiment whose report may be built before all of its jobs are done.
PARTIAL_EXPERIMENT = "learning-benchmark"
# The experiments whose report may be built from their whole finished seeds when asked
# (``partial=True``, ``fpilco report --partial``): an interim report of a run over sessions.
SEED_PARTIAL_EXPERIMENTS = ("full-rl",)


@dataclass(frozen=True)
class Experiment:
    """A finished experiment folder: its ``experiment.json`` and every job's ``job.json``.

    Attributes:
        folder: the experiment folder.
        record: the content of ``experiment.json``.
        spec: what was asked (name, preset, seeds, learner and sizes), rebuilt from the
            record (older formats migrated).
        jobs: job id -> ``job.json`` content, in the experiment's job order.
        unfinished: the jobs of an interim report (``load_experiment(partial=True)``) left
            out, finished or not, because a job of their seed is not finished (empty: all).
        unfinished_seeds: those jobs' seeds.
    """

    folder: Path
    record: dict[str, Any]
    spec: ExperimentSpec
    jobs: dict[str, dict[str, Any]]
    unfinished: tuple[str, ...] = ()
    unfinished_seeds: tuple[int, ...] = ()

    @property
    def seeds(self) -> tuple[int, ...]:
        """The seeds in this report: the experiment's, less an interim report's unfinished."""
        return tuple(seed for seed in self.spec.seeds if seed not in self.unfinished_seeds)

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def preset(self) -> str:
        return self.spec.preset

    @property
    def sizes(self) -> ExperimentSizes:
        return self.spec.sizes

    @property
    def config(self) -> ExperimentConfig:
        return self.spec.config

    def job_dir(self, job_id: str) -> Path:
        return job_dir(self.folder, job_id)

    def command(self) -> str:
        """The ``fpilco experiment`` command that (re)makes this folder."""
        return command_line(self.record, self.folder)

    def wall_time_s(self) -> float:
        """The sum of the jobs' wall times (the experiment's cost on one core)."""
        return float(sum(float(job.get("wall_time_s", 0.0)) for job in self.jobs.values()))


def command_line(record: dict[str, Any], folder: Path) -> str:
    """``fpilco experiment NAME --preset P --seeds S --out DIR`` of an experiment record, with
    ``--config DIR/experiment.json`` when its learner or sizes are not the preset's."""
    preset = str(record.get("preset", "paper"))
    parts = ["fpilco", "experiment", str(record.get("name")), "--preset", preset]
    if not _preset_config(record, preset):
        parts += ["--config", str(folder / EXPERIMENT_FILE)]
    seeds = record.get("seeds")
    if seeds:
        parts += ["--seeds", ",".join(str(seed) for seed in seeds)]
    for plugin in record.get("plugins") or ():
        parts += ["--plugin", str(plugin)]
    parts += ["--out", str(folder)]
    return shlex.join(parts)


def _preset_config(record: dict[str, Any], preset: str) -> bool:
    """Whether an experiment record's learner and sizes are those of ``preset``."""
    from harness.runs.experiment_config import build_experiment_config

    try:
        stored = ExperimentConfig.from_record(migrate_experiment_record(record))
        return stored.to_record() == build_experiment_config(preset).to_record()
    except ValueError:
        return True  # nothing better to say than the preset


def load_experiment(folder: Path | str, partial: bool = False) -> Experiment:
    """Read and check an experiment folder (module docstring for the refusals). With
    ``partial``, an unfinished experiment of :data:`SEED_PARTIAL_EXPERIMENTS` is read as its
    seeds whose every job is finished (an interim report; ``ValueError`` while none is)."""
    folder = Path(folder)
    record, spec = load_experiment_record(folder)
    name = spec.name
    jobs = jobs_of(spec)
    expected = [job.job_id for job in jobs]
    missing = [job_id for job_id in expected
               if not (job_dir(folder, job_id) / JOB_FILE).is_file()]
    left_out: list[str] = []
    open_seeds: set[int] = set()
    if name == PARTIAL_EXPERIMENT:  # grows over sessions: its report lists what is missing
        expected = [job_id for job_id in expected if job_id not in missing]
        missing = []
    elif partial and missing and name in SEED_PARTIAL_EXPERIMENTS:
        open_seeds = {int(job.params["run"]["seed"]) for job in jobs if job.job_id in missing}
        left_out = [job.job_id for job in jobs if int(job.params["run"]["seed"]) in open_seeds]
        expected = [job_id for job_id in expected if job_id not in left_out]
        if not expected:
            raise ValueError(f"experiment {name} in {folder} has no seed whose jobs are all "
                             f"finished yet; run `{command_line(record, folder)}` further")
        missing = []
    if missing:
        shown = ", ".join(missing[:12]) + (f" and {len(missing) - 12} more"
                                           if len(missing) > 12 else "")
        hint = (" (or `fpilco report --partial` for its finished seeds)"
                if name in SEED_PARTIAL_EXPERIMENTS else "")
        raise ValueError(
            f"experiment {name} in {folder} is incomplete: {len(missing)} of {len(expected)} "
            f"jobs are not finished (no {JOB_FILE}): {shown}; run "
            f"`{command_line(record, folder)}` again to finish it{hint}")
    jobs = {job_id: read_json(job_dir(folder, job_id) / JOB_FILE, f"job {job_id}")
            for job_id in expected}
    return Experiment(folder, record, spec, jobs, tuple(left_out), tuple(sorted(open_seeds)))


def load_experiment_record(folder: Path) -> tuple[dict[str, Any], ExperimentSpec]:
    """The checked ``experiment.json`` of ``folder`` and the spec it asks for, finished or
    not (a foreign or corrupt folder is refused with a ``ValueError``)."""
    if not folder.exists():
        raise ValueError(f"{folder} does not exist")
    if not folder.is_dir():
        raise ValueError(f"{folder} is not a folder, so not an fpilco experiment folder")
    path = folder / EXPERIMENT_FILE
    if not path.is_file():
        hint = ""
        if _kind_of(folder / "config.json") == RUN_KIND:
            hint = ("; it holds a learning run (config.json of kind fpilco.run): give the "
                    "experiment folder above its jobs/ folder")
        raise ValueError(f"{folder} is not an fpilco experiment folder (no {EXPERIMENT_FILE})"
                         f"{hint}")
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise ValueError(f"{folder} is not an fpilco experiment folder ({path} is not readable "
                         f"JSON: {error})") from error
    kind = record.get("kind") if isinstance(record, dict) else None
    if kind != EXPERIMENT_KIND:
        raise ValueError(f"{folder} is not an fpilco experiment folder ({path} has kind "
                         f"{kind!r}, not {EXPERIMENT_KIND!r})")
    name = record.get("name")
    if name not in EXPERIMENTS:
        raise ValueError(f"{path}: unknown experiment {name!r}; experiments: "
                         f"{', '.join(EXPERIMENTS)}")
    spec = ExperimentSpec(name=name, preset=str(record.get("preset", "paper")),
                          seeds=tuple(int(s) for s in record.get("seeds") or (0,)),
                          config=_config(record, path))
    return record, spec


def _kind_of(path: Path) -> str | None:
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return record.get("kind") if isinstance(record, dict) else None


def _config(record: dict[str, Any], path: Path) -> ExperimentConfig:
    if not isinstance(record.get("sizes"), dict):
        raise ValueError(f"{path} has no sizes; the experiment folder is corrupt")
    try:
        return ExperimentConfig.from_record(migrate_experiment_record(record))
    except ValueError as error:
        raise ValueError(f"{path} has an unreadable configuration ({error})") from error


def read_json(path: Path, what: str) -> dict[str, Any]:
    """The JSON object in ``path``; a ``ValueError`` naming ``what`` needs it otherwise."""
    require(path, what)
    try:
        content = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise ValueError(f"{path} is not readable JSON ({error}); the report needs it for "
                         f"{what}") from error
    if not isinstance(content, dict):
        raise ValueError(f"{path} is not a JSON object; the report needs it for {what}")
    return content


def require(path: Path, what: str) -> Path:
    """``path`` if it is a file, else a ``ValueError`` naming the file and who needs it."""
    if not path.is_file():
        raise ValueError(f"{path} is missing: the report needs the file {path.name} of {what}")
    return path


def read_arrays(path: Path, names: tuple[str, ...], what: str) -> dict[str, np.ndarray]:
    """The arrays ``names`` of the ``.npz`` file ``path`` (all required)."""
    require(path, what)
    try:
        with np.load(path, allow_pickle=False) as data:
            present = set(data.files)
            arrays = {name: np.asarray(data[name]) for name in names if name in present}
    except (OSError, EOFError, ValueError, zipfile.BadZipFile) as error:
        raise ValueError(f"{path} is not a readable .npz file ({error}); the report needs it "
                         f"for {what}") from error
    absent = [name for name in names if name not in arrays]
    if absent:
        raise ValueError(f"{path} lacks the array(s) {', '.join(absent)} that the report "
                         f"needs for {what}")
    return arrays


# -- common-dataset policy jobs ------------------------------------------------------------

@dataclass(frozen=True)
class PolicyJob:
    """One ``policy-<method>`` job of ``common-dataset``: n paired executions of T steps.

    Attributes:
        latent_cost: ``(n, T+1)`` cost of every execution at ``t = 0 .. T``.
        predicted_cost_mean, predicted_cost_var: ``(T+1,)`` the method's own prediction.
        predicted_total: the optimised predicted total cost (job result).
        policy_s: seconds of policy optimisation; wall_time_s: the whole job's.
        policy: the optimised ``algorithms.core.RBFPolicy``; goal: ``(D,)`` the upright state.
    """

    method: str
    latent_cost: np.ndarray
    predicted_cost_mean: np.ndarray
    predicted_cost_var: np.ndarray
    predicted_total: float
    policy_s: float
    iterations: int
    wall_time_s: float
    policy: Any
    goal: np.ndarray


def read_policy_job(experiment: Experiment, job_id: str) -> PolicyJob:
    from algorithms.checkpoint import load_checkpoint

    folder = experiment.job_dir(job_id)
    what = f"job {job_id} of {experiment.folder}"
    arrays = read_arrays(folder / "evaluation.npz", EVALUATION_ARRAYS, what)
    checkpoint = load_checkpoint(require(folder / "policy.npz", what))
    record = experiment.jobs[job_id]
    result = record.get("result") or {}
    try:
        return PolicyJob(
            method=str(result["method"]), latent_cost=arrays["latent_cost"],
            predicted_cost_mean=arrays["predicted_cost_mean"],
            predicted_cost_var=arrays["predicted_cost_var"],
            predicted_total=_number(result["predicted_total_cost"]),
            policy_s=float(result["policy_s"]), iterations=int(result["iterations"]),
            wall_time_s=float(record["wall_time_s"]), policy=checkpoint.policy,
            goal=np.zeros_like(np.asarray(checkpoint.problem.mu0, dtype=float)))
    except (KeyError, TypeError) as error:
        raise ValueError(f"{folder / JOB_FILE} lacks {error} in its result; the report needs "
                         f"it for {what}") from error


# -- learning runs (full-rl, noise-sweep) ----------------------------------------------------

@dataclass(frozen=True)
class RunData:
    """A learning run's E learning episodes, each evaluated on n executions of T steps.

    Attributes:
        episodes: ``(E,)`` episode indices (episode 0 is the random one, so 1 .. E).
        predicted_total: ``(E,)`` the optimised predicted loss (``policy.predicted_total_cost``).
        predicted_cost_mean, predicted_cost_var: ``(E, T+1)`` the prediction per timestep.
        total_cost: ``(E, n)`` each execution's loss (sum of costs over ``t = 0 .. T``).
        window_mean: ``(E, n)`` each execution's mean cost over ``t = T/2 .. T``.
        mean_cost: ``(E, T+1)`` the mean cost over the executions per timestep.
        dynamics_s, policy_s: ``(E,)`` seconds of dynamics learning and policy optimisation.
    """

    job_id: str
    algorithm: str
    noise_factor: float
    seed: int
    episodes: np.ndarray
    predicted_total: np.ndarray
    predicted_cost_mean: np.ndarray
    predicted_cost_var: np.ndarray
    total_cost: np.ndarray
    window_mean: np.ndarray
    mean_cost: np.ndarray
    dynamics_s: np.ndarray
    policy_s: np.ndarray
    wall_time_s: float


def read_summaries(experiment: Experiment, job_id: str) -> list[dict[str, Any]]:
    """The ``summary.jsonl`` lines of the learning run ``job_id``, one per episode."""
    path = require(experiment.job_dir(job_id) / SUMMARY_FILE,
                   f"learning run {job_id} of {experiment.folder}")
    try:
        summaries = [json.loads(line) for line in path.read_text().splitlines()
                     if line.strip()]
    except ValueError as error:
        raise ValueError(f"{path} is not JSON lines ({error}); the report needs it for "
                         f"learning run {job_id} of {experiment.folder}") from error
    if not all(isinstance(summary, dict) for summary in summaries):
        raise ValueError(f"{path} holds a line that is not a JSON object")
    return summaries


DIGEST_FILE = "evaluation_digest.npz"
DIGEST_ARRAYS = ("episodes", "predicted_cost_mean", "predicted_cost_var", "total_cost",
                 "window_mean", "mean_cost")


def evaluation_digest(folder: Path, episodes: list[int], what: str) -> dict[str, np.ndarray]:
    """What the report reads of a learning run's per-episode evaluations
    (``evaluations/episode_<i>.npz`` of each of ``episodes``): the episodes, the prediction
    per timestep ``(E, T+1)``, each execution's loss and window mean cost ``(E, n)`` and the
    mean cost per timestep ``(E, T+1)``. A pruned run keeps it as ``evaluation_digest.npz``
    (:func:`harness.runs.prune.prune_experiment`) in place of the evaluations."""
    columns: dict[str, list] = {key: [] for key in DIGEST_ARRAYS}
    for index in episodes:
        path = folder / EVALUATION_FOLDER / f"{episode_file(index)}.npz"
        arrays = read_arrays(path, EVALUATION_ARRAYS, f"episode {index} of {what}")
        cost = arrays["latent_cost"]
        columns["episodes"].append(index)
        columns["predicted_cost_mean"].append(arrays["predicted_cost_mean"])
        columns["predicted_cost_var"].append(arrays["predicted_cost_var"])
        columns["total_cost"].append(cost.sum(axis=1))
        columns["window_mean"].append(second_half(cost).mean(axis=1))
        columns["mean_cost"].append(cost.mean(axis=0))
    return {key: np.asarray(value) for key, value in columns.items()}


def _stored_digest(folder: Path, episodes: list[int], what: str) -> dict[str, np.ndarray]:
    """The run's ``evaluation_digest.npz`` if it was pruned (checked against its episodes),
    else the digest of its evaluation files."""
    path = folder / DIGEST_FILE
    if not path.exists():
        return evaluation_digest(folder, episodes, what)
    digest = read_arrays(path, DIGEST_ARRAYS, what)
    if digest["episodes"].tolist() != episodes:
        raise ValueError(f"{path} holds episodes {digest['episodes'].tolist()}, its "
                         f"summary.jsonl {episodes}; the report needs them to agree for {what}")
    return digest


def read_run(experiment: Experiment, job_id: str) -> RunData:
    folder = experiment.job_dir(job_id)
    what = f"learning run {job_id} of {experiment.folder}"
    config = read_json(folder / "config.json", what)
    summary_path = folder / SUMMARY_FILE
    learning = [s for s in read_summaries(experiment, job_id) if s.get("kind") == "learning"]
    if not learning:
        raise ValueError(f"{summary_path} holds no learning episode; the report needs them "
                         f"for {what}")
    columns: dict[str, list] = {key: [] for key in ("predicted_total", "dynamics_s",
                                                    "policy_s")}
    for summary in learning:
        try:
            columns["predicted_total"].append(_number(summary["policy"]["predicted_total_cost"]))
            columns["dynamics_s"].append(float(summary["timing"]["dynamics_s"]))
            columns["policy_s"].append(float(summary["timing"]["policy_s"]))
        except (KeyError, TypeError) as error:
            raise ValueError(f"{summary_path}: episode {summary.get('episode')} lacks {error}; "
                             f"the report needs it for {what}") from error
    digest = _stored_digest(folder, [int(s["episode"]) for s in learning], what)
    record = experiment.jobs[job_id]
    return RunData(job_id=job_id, algorithm=str(config.get("algorithm")),
                   noise_factor=float(config.get("noise_factor", np.nan)),
                   seed=int(config.get("seed", 0)), **digest,
                   **{key: np.asarray(value) for key, value in columns.items()},
                   wall_time_s=float(record.get("wall_time_s", 0.0)))


def _number(value: Any) -> float:
    """A summary's number as a float; None (not finite when it was written) becomes NaN."""
    return float("nan") if value is None else float(value)
