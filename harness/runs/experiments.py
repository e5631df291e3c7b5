"""The paper's experiments as jobs (``fpilco experiment NAME``), paper scale or ``smoke``.

Each experiment is a set of :class:`Job` s with dependencies; :mod:`harness.runs.runner` runs
them in parallel, one core each, and stores every finished job atomically. The folder::

    experiment.json            what was asked (name, preset, seeds, sizes) and the versions
    jobs/<job id>/             one folder per job, job.json written last (the job is done)

Experiments (paper section 6):

* ``common-dataset`` (6.1): a ``pilco`` learning run of ``1 + 10`` episodes (22 s of data)
  -> one Direct-method dynamics model learnt from all of it -> each of the four methods
  optimises its policy from the same random start with its own prediction and is executed
  ``evaluation_executions`` times. One data set per seed (the paper had one; ``--seeds 0-4``
  gives every statistic a spread over five): :func:`common_dataset_job_id`.
* ``full-rl`` (6.2): each method learns from its own data for 15 episodes, per seed.
* ``noise-sweep`` (6.3): ``pilco`` and ``filtered-pilco`` learning runs at ``k`` in
  {1, 2, 4, 8, 16}.
* ``learning-benchmark``: which learner configurations learn the swing-up within
  ``sweep_episodes`` (10) episodes, per seed: :data:`BENCHMARK_ROWS`, seeds 1-10 by default
  (the ablation rows on the first five).
* ``timing`` (6.4): wall times of dynamics learning and policy optimisation, and their growth
  with N (data), M (pseudo-inputs), P (RBF centres) and T (horizon).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from algorithms.dynamics import DynamicsConfig
from algorithms.policy_search import PolicySearchConfig
from harness.records.files import write_json_atomically
from harness.runs.config import RunConfig
from harness.runs.experiment_config import (
    EXPERIMENT_FORMAT,
    ExperimentConfig,
    build_experiment_config,
    migrate_experiment_record,
)
from harness.runs.timing import timing_params_with_defaults

EXPERIMENT_KIND = "fpilco.experiment"
EXPERIMENT_FILE = "experiment.json"
JOB_FILE = "job.json"
JOBS_FOLDER = "jobs"
PAPER_METHODS = ("pilco", "dallaire", "deisenroth-peters", "filtered-pilco")


@dataclass(frozen=True)
class Job:
    """One unit of an experiment: a folder ``jobs/<job_id>`` filled by :func:`run_job`.

    Attributes:
        job_id: the folder name (unique in the experiment).
        kind: ``"learning-run"``, ``"shared-dynamics"``, ``"policy"`` or ``"timing"``.
        params: JSON-able; with the kind, they determine the job's result.
        depends_on: job ids that must be done first.
        episodes: episodes the job runs (for progress).
    """

    job_id: str
    kind: str
    params: dict
    depends_on: tuple[str, ...] = ()
    episodes: int = 0


@dataclass(frozen=True)
class ExperimentSpec:
    """What ``fpilco experiment`` was asked: the identity of an experiment folder."""

    name: str
    preset: str = "paper"
    seeds: tuple[int, ...] = (0,)
    config: ExperimentConfig = field(default_factory=ExperimentConfig)

    @property
    def sizes(self):
        """The experiment's :class:`~harness.runs.experiment_config.ExperimentSizes`."""
        return self.config.sizes

    def to_record(self) -> dict[str, Any]:
        return json.loads(json.dumps({"format": EXPERIMENT_FORMAT, "name": self.name,
                                      "preset": self.preset, "seeds": list(self.seeds),
                                      **self.config.to_record()}))


@dataclass(frozen=True)
class BenchmarkRow:
    """One configuration of the learning benchmark: a method at a noise factor with learner
    options (a partial run record, :mod:`harness.runs.presets`) over the paper's formulation.

    Attributes: name (the row and its job ids), algorithm, noise_factor, options,
    seed_count (how many of the experiment's seeds it runs; None: all of them), seeds (the
    experiment's seeds it runs, in this order, in place of the first ``seed_count``: for a
    row that provably equals another on the other seeds, :data:`BENCHMARK_ROWS`).
    """

    name: str
    algorithm: str
    noise_factor: float
    options: dict
    seed_count: int | None = 5
    seeds: tuple[int, ...] | None = None

    def seeds_of(self, experiment_seeds: tuple[int, ...]) -> tuple[int, ...]:
        """The seeds this row runs of an experiment's."""
        if self.seeds is None:
            return tuple(experiment_seeds[:self.seed_count])
        return tuple(seed for seed in self.seeds if seed in experiment_seeds)


def _learner(**dynamics) -> dict:
    """The ``learning`` preset's options with the dynamics' ``dynamics`` changed."""
    from harness.runs.presets import PRESETS

    options = PRESETS["learning"]
    return {**options, "dynamics": {**options["dynamics"], **dynamics}}


_AUTHORS_COST = {"policy_cost_pole_length": 0.5, "policy_cost_width": 0.25}
# The learning benchmark (``fpilco experiment learning-benchmark``): the ablation from the
# paper's formulation, each learner option added in turn, to the ``learning`` preset (all
# seeds), and the variants with the camera noise given.
BENCHMARK_ROWS = (
    BenchmarkRow("paper", "filtered-pilco", 3.0, {}),
    BenchmarkRow("authors-cost", "filtered-pilco", 3.0, _AUTHORS_COST),
    BenchmarkRow("snr-100", "filtered-pilco", 3.0,
                 {**_AUTHORS_COST, "dynamics": {"snr_limit": 100.0}}),
    BenchmarkRow("periodic", "filtered-pilco", 3.0, _learner(obs_noise="learnt")),
    BenchmarkRow("learning", "filtered-pilco", 3.0, _learner(), seed_count=None),
    BenchmarkRow("learning-restart", "filtered-pilco", 3.0, _learner(restarts=1)),
    BenchmarkRow("learning-refresh", "filtered-pilco", 3.0,
                 _learner(warm_start="refresh", fresh_fits=1), seed_count=2),
    BenchmarkRow("learning-long-fit", "filtered-pilco", 3.0, _learner(iterations=300),
                 seed_count=3),
    # Two fresh policy starts when the search ends above 0.75 a step (the pole left hanging),
    # on seeds where ``learning``'s searches did so at least once (on seeds 1, 2, 6 no restart
    # runs, so the row is ``learning`` step for step there); stopped after five of the seven
    # such seeds (docs/findings.md, 2026-12-22).
    BenchmarkRow("learning-policy-restarts", "filtered-pilco", 3.0,
                 {**_learner(), "search": {"restarts": 2, "restart_above": 0.75}},
                 seeds=(4, 8, 5, 3, 9)),
    # Against the model's errors near the top: twice the pseudo-inputs, a pessimistic search
    # (b = 0.5: the predicted cost's sd penalised, against the optimiser's curse) and an
    # optimistic one (b = -0.2, PILCO's exploration term); each stopped early, for the reasons
    # in docs/findings.md (2026-12-22).
    BenchmarkRow("learning-inducing-100", "filtered-pilco", 3.0, _learner(num_inducing=100),
                 seed_count=2),
    BenchmarkRow("learning-pessimistic", "filtered-pilco", 3.0,
                 {**_learner(), "search": {"exploration": 0.5}}, seeds=(1,)),
    BenchmarkRow("learning-optimistic", "filtered-pilco", 3.0,
                 {**_learner(), "search": {"exploration": -0.2}}, seed_count=3),
    # Against the cart's drift under the learner's cost: the cost's pole length between the
    # authors' 0.5 m (sharp in the angle, lenient on a cart carried off with the pole tilted
    # back over the goal) and the task's 0.2 m; stopped early (docs/findings.md, 2026-12-22).
    BenchmarkRow("learning-pole-0.35", "filtered-pilco", 3.0,
                 {**_learner(), "policy_cost_pole_length": 0.35}, seed_count=3),
    # Against the policy search's exploitation of one model's errors: two independent Direct
    # fits per episode (the warm start or a fresh one, and a fresh one of another seed), both
    # kept, the search minimising the mean predicted cost under the two.
    BenchmarkRow("learning-ensemble", "filtered-pilco", 3.0, _learner(restarts=1, keep="all")),
    # The same at about one model's cost: each of the two fits with half the Direct iterations,
    # the search with half the iterations (two models cost it 1.9x per iteration).
    BenchmarkRow("learning-ensemble-half", "filtered-pilco", 3.0,
                 {**_learner(restarts=1, keep="all", iterations=75, warm_iterations=38),
                  "search": {"max_iterations": 150}}, seed_count=None),
    # Against the Direct fit's overconfidence (its one-step errors in the true velocities are
    # 3-12 of its predicted sd, docs/findings.md, 2026-12-22 fifth session): velocity process
    # noise calibrated on the open-loop predictions of the episodes.
    BenchmarkRow("learning-calibrated", "filtered-pilco", 3.0,
                 _learner(process_noise="calibrated"), seed_count=3),
    # A margin instead: each velocity's process-noise sd at least 0.4 of its camera noise's
    # (the measured one-step errors were 0.2-0.5 of it).
    BenchmarkRow("learning-velocity-floor", "filtered-pilco", 3.0,
                 _learner(process_noise="floor:0.4"), seed_count=3),
    # Against the model's confidence at the top learnt from data at the bottom: one length-scale
    # for the angle's sine and cosine (the periodic kernel, as the authors' gpa ties them), so
    # that a cosine seen only near -1 cannot take a long length-scale and make the upright
    # pole look like the hanging one; stopped early (docs/findings.md, 2026-12-22 sixth
    # session).
    BenchmarkRow("learning-shared-lengthscale", "filtered-pilco", 3.0,
                 _learner(angle_lengthscale="shared"), seed_count=4),
    BenchmarkRow("known-noise", "filtered-pilco", 3.0, _learner(obs_noise="known")),
    BenchmarkRow("tuned", "filtered-pilco", 3.0, _learner(obs_noise="known", restarts=1)),
    BenchmarkRow("pilco-k1-learning", "pilco", 1.0, _learner(), seed_count=None),
)

BENCHMARK_FIRST = ("learning", "learning-shared-lengthscale", "learning-refresh",
                   "learning-restart", "learning-long-fit",
                   "pilco-k1-learning", "learning-inducing-100", "learning-pessimistic",
                   "learning-optimistic", "learning-pole-0.35", "learning-ensemble",
                   "learning-ensemble-half",
                   "learning-calibrated", "learning-velocity-floor")

EXPERIMENTS = ("common-dataset", "full-rl", "noise-sweep", "timing", "learning-benchmark",
               "cameras")
DEFAULT_SEEDS = {"common-dataset": (0,), "full-rl": tuple(range(10)), "noise-sweep": (0,),
                 "timing": (0,), "learning-benchmark": tuple(range(1, 11)),
                 "cameras": (0, 1, 2)}
# The cameras experiment (beyond the paper): each observation model of
# harness/simulation/cameras.py at the experiment's noise factor, for PILCO, Filtered PILCO and
# Filtered PILCO with the policy on the whole belief.
CAMERAS = ("gaussian", "finite-difference", "dropout:0.2", "outliers:0.05:10")
CAMERA_METHODS = ("pilco", "filtered-pilco", "filtered-pilco-belief")


def experiment_spec(name: str, preset: str | None = None, seeds: tuple[int, ...] | None = None,
                    config_file: str | Path | None = None) -> ExperimentSpec:
    """The :class:`ExperimentSpec` of ``name`` at ``preset`` (default: the experiment's,
    :func:`default_preset`), then ``config_file`` (``harness.runs.experiment_config``);
    seeds: the experiment's default."""
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}; experiments: {', '.join(EXPERIMENTS)}")
    preset = default_preset(name) if preset is None else preset
    config = build_experiment_config(preset, config_file)
    seeds = DEFAULT_SEEDS[name] if seeds is None else tuple(int(s) for s in seeds)
    if not seeds or any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct integers >= 0, got {seeds}")
    if preset == "smoke" and seeds == DEFAULT_SEEDS[name] and name in (
            "full-rl", "learning-benchmark", "cameras"):
        seeds = seeds[:1]  # a smoke test of the pipeline, not of the seeds
    if name == "learning-benchmark" and preset not in ("paper", "smoke"):
        raise ValueError("learning-benchmark sets the learner options of each of its rows "
                         "over the paper's formulation: use --preset paper (the paper's "
                         "sizes) or smoke")
    return ExperimentSpec(name, preset, seeds, config)


def default_preset(name: str) -> str:
    """The preset of experiment ``name`` when none is given: the learning benchmark's rows
    start from the paper's formulation, the others run the default learner."""
    from harness.runs.presets import DEFAULT_PRESET

    return "paper" if name == "learning-benchmark" else DEFAULT_PRESET


def jobs_of(spec: ExperimentSpec) -> list[Job]:
    """The jobs of an experiment, dependencies before dependants."""
    config, sizes = spec.config, spec.sizes
    if spec.name == "common-dataset":
        return _common_dataset_jobs(spec)
    if spec.name == "full-rl":
        return [_learning_job(f"{method}-seed{seed}",
                              config.run_config(method, sizes.noise_factor, sizes.rl_episodes,
                                                seed))
                for seed in spec.seeds for method in PAPER_METHODS]
    if spec.name == "learning-benchmark":
        return _benchmark_jobs(spec)
    if spec.name == "cameras":
        return [_learning_job(f"{method}-{camera_label(camera)}-seed{seed}",
                              replace(config.run_config(method, sizes.noise_factor,
                                                        sizes.sweep_episodes, seed),
                                      camera=camera))
                for seed in spec.seeds for camera in CAMERAS for method in CAMERA_METHODS]
    if spec.name == "noise-sweep":
        return [_learning_job(f"{method}-k{_noise_label(k)}-seed{seed}",
                              config.run_config(method, k, sizes.sweep_episodes, seed))
                for seed in spec.seeds for k in sizes.noise_levels
                for method in ("pilco", "filtered-pilco")]
    return [Job("timing", "timing", _timing_params(spec))]


def _benchmark_jobs(spec: ExperimentSpec) -> list[Job]:
    """The learning benchmark's jobs: the rows that decide the default first, seed by seed
    across them (so that an experiment resumed over several sessions gathers evidence on all
    of them at once), then the other rows."""
    first = [(index, rank, row) for rank, row in enumerate(BENCHMARK_ROWS)
             if row.name in BENCHMARK_FIRST
             for index, _ in enumerate(row.seeds_of(spec.seeds))]
    first.sort(key=lambda item: (item[0], BENCHMARK_FIRST.index(item[2].name)))
    order = [(row, row.seeds_of(spec.seeds)[index]) for index, _, row in first]
    order += [(row, seed) for row in BENCHMARK_ROWS if row.name not in BENCHMARK_FIRST
              for seed in row.seeds_of(spec.seeds)]
    return [_learning_job(f"{row.name}-seed{seed}", benchmark_config(row, spec.config, seed))
            for row, seed in order]


def _timing_params(spec: ExperimentSpec) -> dict[str, Any]:
    """The timing job's parameters: its grid of sizes (``harness.runs.timing.GRIDS``: the
    smoke one for the smoke preset), seed and episode length."""
    return {"grid": "smoke" if spec.preset == "smoke" else "paper", "seed": spec.seeds[0],
            "episode_steps": spec.config.learner.episode_steps}


def benchmark_config(row: BenchmarkRow, config: ExperimentConfig, seed: int) -> RunConfig:
    """The run of ``row``: the experiment's learner (the paper's formulation at its sizes)
    with the row's learner options merged in (:func:`harness.runs.presets.merge`)."""
    from harness.runs.presets import merge

    base = config.run_config(row.algorithm, row.noise_factor, config.sizes.sweep_episodes,
                             seed)
    record = merge(base.to_record(), row.options)
    return RunConfig.from_record(record, episodes=base.episodes, figures=base.figures)


def spec_record_with_defaults(found: dict[str, Any]) -> dict[str, Any]:
    """A stored ``experiment.json`` in the current format with its learner completed
    (:func:`~harness.runs.experiment_config.migrate_experiment_record`), so that an
    experiment folder of an older version resumes; unreadable records unchanged."""
    return migrate_experiment_record(found)


def camera_label(camera: str) -> str:
    """A camera spec as part of a job id (``"dropout:0.2"`` -> ``"dropout-0.2"``)."""
    return camera.replace(":", "-")


def _noise_label(k: float) -> str:
    return f"{k:g}"


def _learning_job(job_id: str, config: RunConfig) -> Job:
    return Job(job_id, "learning-run", {"run": config.to_record(), "episodes": config.episodes},
               episodes=config.total_episodes)


def common_dataset_job_id(name: str, seed: int) -> str:
    """The id of the common-data-set job ``name`` (``dataset``, ``dynamics`` or
    ``policy-<method>``) of the data set of ``seed``: ``<name>-seed<seed>``, except for seed 0,
    whose jobs keep the names of the one-data-set experiment (so that a folder of seed 0, such
    as ``make demo``'s, grows by ``--seeds`` without recomputing anything)."""
    return name if seed == 0 else f"{name}-seed{seed}"


def _common_dataset_jobs(spec: ExperimentSpec) -> list[Job]:
    """Per seed, one data set and its jobs: the PILCO data-set run, the shared Direct fit on
    all of its data, and each method's policy on that model (paper section 6.1)."""
    return [job for seed in spec.seeds for job in _one_dataset_jobs(spec, seed)]


def _one_dataset_jobs(spec: ExperimentSpec, seed: int) -> list[Job]:
    sizes, learner = spec.sizes, spec.config.learner
    name = {key: common_dataset_job_id(key, seed) for key in ("dataset", "dynamics")}
    config = spec.config.run_config("pilco", sizes.noise_factor, sizes.dataset_episodes, seed)
    dataset = _learning_job(name["dataset"], replace(config, dynamics=replace(
        config.dynamics, workers=sizes.dataset_dynamics_workers)))
    shared_dynamics = replace(learner.dynamics, workers=sizes.dataset_dynamics_workers)
    dynamics = Job(name["dynamics"], "shared-dynamics",
                   {"dataset": name["dataset"], "dynamics": asdict(shared_dynamics),
                    "seed": seed}, depends_on=(name["dataset"],))
    policies = [
        Job(common_dataset_job_id(f"policy-{method}", seed), "policy",
            {"method": method, "dynamics": name["dynamics"], "dataset": name["dataset"],
             "seed": seed, "noise_factor": sizes.noise_factor,
             "episode_steps": learner.episode_steps,
             "policy": asdict(learner.policy), "search": asdict(learner.search),
             "evaluation_executions": learner.evaluation_executions,
             "policy_cost_width": learner.policy_cost_width,
             "policy_cost_pole_length": learner.policy_cost_pole_length},
            depends_on=(name["dynamics"],))
        for method in PAPER_METHODS
    ]
    return [dataset, dynamics, *policies]


# -- running one job (in a worker process) --------------------------------------------------

def job_dir(experiment_dir: Path | str, job_id: str) -> Path:
    return Path(experiment_dir) / JOBS_FOLDER / job_id


def is_done(experiment_dir: Path | str, job: Job) -> bool:
    """True once the job's ``job.json`` exists with this job's parameters."""
    path = job_dir(experiment_dir, job.job_id) / JOB_FILE
    if not path.exists():
        return False
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise ValueError(f"{path} is not readable ({error}); the experiment folder is "
                         "corrupt") from error
    stored = job_params_with_defaults(job.kind, record.get("params"))
    if record.get("kind") != job.kind or stored != job_params_with_defaults(
            job.kind, json.loads(json.dumps(job.params))):
        raise ValueError(f"{path} belongs to another job than {job.job_id!r} of this "
                         "experiment; use a new folder")
    return True


def job_params_with_defaults(kind: str, params: Any) -> Any:
    """A job's parameters in the current run format, their run record or tables migrated as
    a run folder's (:func:`~harness.runs.config.migrate_run_record`: the keys an older
    version did not write at the values it ran, the removed options dropped; the timing job's
    earlier form mapped), so that a finished job of an older version still counts as done;
    unreadable parameters are compared as they are."""
    from harness.runs.config import migrated_table

    if not isinstance(params, dict):
        return params
    try:
        if kind == "learning-run":
            run = RunConfig.from_record(params["run"], params["episodes"]).to_record()
            return {**params, "run": run}
        if kind == "shared-dynamics":
            dynamics = migrated_table("dynamics", params["dynamics"])
            return {**params, "dynamics": asdict(DynamicsConfig(**dynamics))}
        if kind == "policy":
            search = migrated_table("search", params["search"])
            return {"policy_cost_width": None, "policy_cost_pole_length": None, **params,
                    "search": asdict(PolicySearchConfig(**search))}
        if kind == "timing":
            return timing_params_with_defaults(params)
    except (KeyError, TypeError, ValueError):
        return params
    return params


def run_job(job: Job, experiment_dir: str, plugins: tuple[str, ...] = ()) -> dict[str, Any]:
    """Run ``job`` into its folder (resuming a learning run) and write ``job.json`` last.

    Returns the job record. Called in worker processes: everything it needs is in its
    arguments, and the process set-up is the caller's (``algorithms.runtime.configure``).
    """
    from algorithms.methods import load_plugin

    for plugin in plugins:
        load_plugin(plugin)
    start = time.perf_counter()
    folder = job_dir(experiment_dir, job.job_id)
    folder.mkdir(parents=True, exist_ok=True)
    if job.kind == "learning-run":
        result = _run_learning_job(job, folder)
    elif job.kind == "shared-dynamics":
        result = _run_shared_dynamics(job, folder, Path(experiment_dir))
    elif job.kind == "policy":
        result = _run_policy_job(job, folder, Path(experiment_dir))
    elif job.kind == "timing":
        from harness.runs.timing import run_timing

        result = run_timing(job.params, folder)
    else:
        raise ValueError(f"unknown job kind {job.kind!r}")
    record = {"job_id": job.job_id, "kind": job.kind, "params": job.params, "result": result,
              "wall_time_s": time.perf_counter() - start}
    write_json_atomically(folder / JOB_FILE, record)
    return record


def _run_learning_job(job: Job, folder: Path) -> dict[str, Any]:
    from harness.runs.learn import SUMMARY_FILE, run_learning

    config = RunConfig.from_record(job.params["run"], episodes=job.params["episodes"])
    resume = (folder / SUMMARY_FILE).exists()
    summaries = run_learning(config, folder, resume=resume, progress=False, log=lambda _: None)
    learning = [s for s in summaries if s["kind"] == "learning"]
    return {"episodes": len(summaries),
            "final_evaluation": learning[-1]["evaluation"] if learning else None}


def _episode_data(run_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    from harness.records.logs import read_episodes

    episodes = read_episodes(run_dir / "episodes")
    return (np.stack([e.observation for e in episodes]), np.stack([e.action for e in episodes]))


def _run_shared_dynamics(job: Job, folder: Path, experiment_dir: Path) -> dict[str, Any]:
    from algorithms.checkpoint import CheckpointContent, write_checkpoint
    from algorithms.dynamics import FitStart, TrajectoryData, learn_dynamics
    from algorithms.policy import initial_policy_params

    dataset = job_dir(experiment_dir, job.params["dataset"])
    run = json.loads((dataset / "config.json").read_text())
    config = RunConfig.from_record(run, episodes=1)
    Z, U = _episode_data(dataset)
    fit = learn_dynamics(TrajectoryData(Z, U), config.task.problem(),
                         DynamicsConfig(**job.params["dynamics"]),
                         FitStart(seed=int(job.params["seed"])),
                         obs_noise_std=np.sqrt(np.diag(config.task.observation_noise_cov)))
    # the checkpoint format needs a policy: the shared random start of the policy jobs
    start = initial_policy_params(config.task.problem(), config.policy,
                                  np.random.SeedSequence(job.params["seed"]))
    write_checkpoint(folder / "dynamics.npz", CheckpointContent(
        episode=len(Z), method="none", controller="filter", problem=config.task.problem(),
        policy_params=start, dynamics=fit.dynamics, direct_params=fit.direct_params))
    return {"trajectories": int(Z.shape[0]), "transitions": int(U.shape[0] * U.shape[1]),
            "dynamics": fit.report}


def _run_policy_job(job: Job, folder: Path, experiment_dir: Path) -> dict[str, Any]:
    from algorithms.checkpoint import load_checkpoint
    from algorithms.dynamics import DynamicsFit
    from algorithms.methods import get_method
    from algorithms.policy import PolicyConfig, initial_policy_params
    from harness.records.files import write_npz_atomically
    from harness.report.statistics import evaluation_summary, finite_or_none
    from harness.runs.config import learner_problem
    from harness.runs.learn import stream
    from harness.runs.policy_step import Learner, PolicyStepSeeds, policy_step
    from harness.simulation.env import TaskConfig

    p = job.params
    shared = load_checkpoint(job_dir(experiment_dir, p["dynamics"]) / "dynamics.npz")
    task = TaskConfig(noise_factor=p["noise_factor"], episode_steps=p["episode_steps"])
    learner = Learner(get_method(p["method"]),
                      learner_problem(task.problem(), p.get("policy_cost_width"),
                                      p.get("policy_cost_pole_length")),
                      task, PolicyConfig(**p["policy"]), PolicySearchConfig(**p["search"]))
    start = initial_policy_params(learner.problem, learner.policy,
                                  np.random.SeedSequence(p["seed"]),
                                  learner.method.policy_input)
    # the same evaluation environments for every method (paired comparison)
    seeds = stream(int(p["seed"]), "evaluation", 10_000).spawn(p["evaluation_executions"])
    step = policy_step(learner, start, DynamicsFit(shared.dynamics, shared.direct_params),
                       folder / "policy.npz", 0,
                       PolicyStepSeeds(np.random.SeedSequence(p["seed"]), seeds))
    search, prediction, runs, method = step.search, step.prediction, step.runs, learner.method
    write_npz_atomically(
        folder / "evaluation.npz", latent_cost=runs.cost, latent_state=runs.latent_state,
        action=runs.action, **runs.flag_arrays(),
        belief_mean=np.zeros(0) if runs.belief_mean is None else runs.belief_mean,
        predicted_cost_mean=np.asarray(prediction.cost_mean),
        predicted_cost_var=np.asarray(prediction.cost_var),
        predicted_state_mean=np.asarray(prediction.state_mean),
        predicted_state_cov=np.asarray(prediction.state_cov))
    return {"method": method.name, "predicted_total_cost": finite_or_none(search.predicted_cost),
            "initial_total_cost": finite_or_none(search.initial_cost),
            "iterations": search.iterations,
            "policy_s": search.wall_time_s, "evaluation": evaluation_summary(runs.cost)}
