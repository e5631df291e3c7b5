"""The paper's experiments as jobs (``fpilco experiment NAME``), paper scale or ``smoke``.

Each experiment is a set of :class:`Job` s with dependencies; :mod:`harness.runs.runner` runs
them in parallel, one core each, and stores every finished job atomically. The folder::

    experiment.json            what was asked (name, preset, seeds, sizes) and the versions
    jobs/<job id>/             one folder per job, job.json written last (the job is done)

Experiments (paper section 6):

* ``common-dataset`` (6.1): a ``pilco`` learning run of ``1 + 10`` episodes (22 s of data)
  -> one Direct-method dynamics model learnt from all of it -> each of the four methods
  optimises its policy from the same random start with its own prediction and is executed
  ``evaluation_executions`` times.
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
from algorithms.policy import PolicyConfig
from algorithms.policy_search import PolicySearchConfig
from harness.records.files import write_json_atomically
from harness.runs.learn import DEFAULT_POLICY_COST_WIDTH, RunConfig

EXPERIMENT_KIND = "fpilco.experiment"
EXPERIMENT_FILE = "experiment.json"
JOB_FILE = "job.json"
JOBS_FOLDER = "jobs"
PAPER_METHODS = ("pilco", "dallaire", "deisenroth-peters", "filtered-pilco")
PRESETS = ("paper", "learning", "tuned", "smoke")


@dataclass(frozen=True)
class Sizes:
    """The sizes of an experiment's runs (``paper``: the paper's; ``smoke``: about a minute).

    Attributes: as :class:`harness.runs.learn.RunConfig` and its parts; ``dataset_episodes``
    are the learning episodes of ``common-dataset``'s data set, ``rl_episodes`` those of
    ``full-rl``, ``sweep_episodes`` those of ``noise-sweep``; ``dataset_dynamics_workers``
    processes fit the dynamics of ``common-dataset``'s data set (the only job then running,
    so it may use every core); ``policy_cost_width`` and ``policy_cost_pole_length`` are the
    learner's cost geometry (:class:`~harness.runs.learn.RunConfig`); ``dynamics_restarts``,
    ``dynamics_snr_limit``, ``angle_inputs`` and ``obs_noise`` are the dynamics options of
    :class:`~algorithms.dynamics.DynamicsConfig` (``restarts``, ``snr_limit``, the others by
    name).
    """

    episode_steps: int = 60
    num_basis: int = 100
    num_inducing: int = 50
    policy_iterations: int = 300
    dynamics_iterations: int = 150
    warm_dynamics_iterations: int = 75
    ar_iterations: int = 300
    fresh_fits: int = 7
    evaluation_executions: int = 100
    dataset_episodes: int = 10
    rl_episodes: int = 15
    sweep_episodes: int = 10
    noise_factor: float = 3.0
    noise_levels: tuple[float, ...] = (1.0, 2.0, 4.0, 8.0, 16.0)
    dataset_dynamics_workers: int = 2
    policy_cost_width: float | None = DEFAULT_POLICY_COST_WIDTH
    policy_cost_pole_length: float | None = None
    dynamics_restarts: int = 0
    dynamics_snr_limit: float = 2000.0
    angle_inputs: str = "raw"
    obs_noise: str = "learnt"

    def run_config(self, algorithm: str, noise_factor: float, episodes: int, seed: int
                   ) -> RunConfig:
        return RunConfig(
            algorithm=algorithm, noise_factor=noise_factor, episodes=episodes, seed=seed,
            evaluation_executions=self.evaluation_executions, episode_steps=self.episode_steps,
            policy=PolicyConfig(num_basis=self.num_basis),
            search=PolicySearchConfig(max_iterations=self.policy_iterations),
            dynamics=self.dynamics_config(), figures=True,
            policy_cost_width=self.policy_cost_width,
            policy_cost_pole_length=self.policy_cost_pole_length,
        )

    def dynamics_config(self) -> DynamicsConfig:
        return DynamicsConfig(num_inducing=self.num_inducing,
                              iterations=self.dynamics_iterations,
                              warm_iterations=self.warm_dynamics_iterations,
                              ar_iterations=self.ar_iterations, fresh_fits=self.fresh_fits,
                              restarts=self.dynamics_restarts, snr_limit=self.dynamics_snr_limit,
                              angle_inputs=self.angle_inputs, obs_noise=self.obs_noise)


PRESET_SIZES = {
    "paper": Sizes(),
    # The paper's sizes with the learner options of ``fpilco run --preset learning``
    # (harness.runs.presets): the authors' cost geometry, the SNR cap of 100, a model periodic
    # in the angle and the camera noise estimated from the observations' kinematics.
    "learning": Sizes(policy_cost_width=0.25, policy_cost_pole_length=0.5,
                      dynamics_snr_limit=100.0, angle_inputs="periodic", obs_noise="estimated"),
    # The paper's sizes with the learner options under which filtered-pilco at k = 3 learnt
    # within ten episodes in the learning benchmark (docs/findings.md): the authors' cost
    # geometry, one Direct-fit restart, the SNR cap of 100, a model periodic in the angle and
    # the camera noise known.
    "tuned": Sizes(policy_cost_width=0.25, policy_cost_pole_length=0.5, dynamics_restarts=1,
                   dynamics_snr_limit=100.0, angle_inputs="periodic", obs_noise="known"),
    "smoke": Sizes(episode_steps=20, num_basis=10, num_inducing=12, policy_iterations=10,
                   dynamics_iterations=10, warm_dynamics_iterations=5, ar_iterations=20,
                   fresh_fits=1, evaluation_executions=10, dataset_episodes=2, rl_episodes=2,
                   sweep_episodes=1, noise_levels=(1.0, 16.0), dataset_dynamics_workers=1),
}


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
    sizes: Sizes = field(default_factory=Sizes)

    def to_record(self) -> dict[str, Any]:
        return json.loads(json.dumps({"name": self.name, "preset": self.preset,
                                      "seeds": list(self.seeds), "sizes": asdict(self.sizes)}))


@dataclass(frozen=True)
class BenchmarkRow:
    """One configuration of the learning benchmark: a method at a noise factor with learner
    options (a partial run record, :mod:`harness.runs.presets`) over the paper's formulation.

    Attributes: name (the row and its job ids), algorithm, noise_factor, options,
    seed_count (how many of the experiment's seeds it runs; None: all of them).
    """

    name: str
    algorithm: str
    noise_factor: float
    options: dict
    seed_count: int | None = 5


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
    BenchmarkRow("known-noise", "filtered-pilco", 3.0, _learner(obs_noise="known")),
    BenchmarkRow("tuned", "filtered-pilco", 3.0, _learner(obs_noise="known", restarts=1)),
    BenchmarkRow("pilco-k1-learning", "pilco", 1.0, _learner(), seed_count=None),
)

BENCHMARK_FIRST = ("learning", "learning-restart", "pilco-k1-learning")

EXPERIMENTS = ("common-dataset", "full-rl", "noise-sweep", "timing", "learning-benchmark")
DEFAULT_SEEDS = {"common-dataset": (0,), "full-rl": tuple(range(10)), "noise-sweep": (0,),
                 "timing": (0,), "learning-benchmark": tuple(range(1, 11))}


def experiment_spec(name: str, preset: str = "paper", seeds: tuple[int, ...] | None = None
                    ) -> ExperimentSpec:
    """The :class:`ExperimentSpec` of ``name`` at ``preset`` (seeds: the experiment's default)."""
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}; experiments: {', '.join(EXPERIMENTS)}")
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; presets: {', '.join(PRESETS)}")
    seeds = DEFAULT_SEEDS[name] if seeds is None else tuple(int(s) for s in seeds)
    if not seeds or any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct integers >= 0, got {seeds}")
    if preset == "smoke" and seeds == DEFAULT_SEEDS[name] and name in ("full-rl",
                                                                       "learning-benchmark"):
        seeds = seeds[:1]  # a smoke test of the pipeline, not of the seeds
    if name == "learning-benchmark" and preset not in ("paper", "smoke"):
        raise ValueError("learning-benchmark sets the learner options of each of its rows "
                         "itself: use --preset paper (the paper's sizes) or smoke")
    return ExperimentSpec(name, preset, seeds, PRESET_SIZES[preset])


def jobs_of(spec: ExperimentSpec) -> list[Job]:
    """The jobs of an experiment, dependencies before dependants."""
    sizes = spec.sizes
    if spec.name == "common-dataset":
        return _common_dataset_jobs(spec)
    if spec.name == "full-rl":
        return [_learning_job(f"{method}-seed{seed}",
                              sizes.run_config(method, sizes.noise_factor, sizes.rl_episodes, seed))
                for seed in spec.seeds for method in PAPER_METHODS]
    if spec.name == "learning-benchmark":
        # The rows that decide the default first: they matter most when the experiment is
        # resumed over several sessions.
        rows = sorted(BENCHMARK_ROWS, key=lambda row: (row.name not in BENCHMARK_FIRST,
                                                       BENCHMARK_FIRST.index(row.name)
                                                       if row.name in BENCHMARK_FIRST else 0))
        return [_learning_job(f"{row.name}-seed{seed}", benchmark_config(row, sizes, seed))
                for row in rows for seed in spec.seeds[:row.seed_count]]
    if spec.name == "noise-sweep":
        return [_learning_job(f"{method}-k{_noise_label(k)}-seed{seed}",
                              sizes.run_config(method, k, sizes.sweep_episodes, seed))
                for seed in spec.seeds for k in sizes.noise_levels
                for method in ("pilco", "filtered-pilco")]
    return [Job("timing", "timing", {"preset": spec.preset, "seed": spec.seeds[0],
                                     "sizes": asdict(sizes)})]


def benchmark_config(row: BenchmarkRow, sizes: Sizes, seed: int) -> RunConfig:
    """The run of ``row`` at ``sizes``: the paper's formulation at those sizes with the row's
    learner options merged in (:func:`harness.runs.presets.merge`)."""
    from harness.runs.presets import merge

    base = sizes.run_config(row.algorithm, row.noise_factor, sizes.sweep_episodes, seed)
    record = merge(base.to_record(), row.options)
    return RunConfig.from_record(record, episodes=base.episodes, figures=base.figures)


def sizes_with_defaults(record: dict[str, Any]) -> Sizes:
    """The :class:`Sizes` of a stored record, with the fields added since it was written at
    the values that reproduce what that version did (the task's cost, the paper's dynamics)."""
    values = {"policy_cost_width": None, "policy_cost_pole_length": None, **record}
    values["noise_levels"] = tuple(float(k) for k in values.get("noise_levels",
                                                                 Sizes().noise_levels))
    return Sizes(**values)


def spec_record_with_defaults(found: dict[str, Any]) -> dict[str, Any]:
    """A stored ``experiment.json`` with its sizes completed (:func:`sizes_with_defaults`),
    so that an experiment folder of an older version resumes; unreadable records unchanged."""
    try:
        sizes = json.loads(json.dumps(asdict(sizes_with_defaults(found["sizes"]))))
    except (KeyError, TypeError, ValueError):
        return found
    return {**found, "sizes": sizes}


def _noise_label(k: float) -> str:
    return f"{k:g}"


def _learning_job(job_id: str, config: RunConfig) -> Job:
    return Job(job_id, "learning-run", {"run": config.to_record(), "episodes": config.episodes},
               episodes=config.total_episodes)


def _common_dataset_jobs(spec: ExperimentSpec) -> list[Job]:
    sizes, seed = spec.sizes, spec.seeds[0]
    config = sizes.run_config("pilco", sizes.noise_factor, sizes.dataset_episodes, seed)
    dataset = _learning_job("dataset", replace(config, dynamics=replace(
        config.dynamics, workers=sizes.dataset_dynamics_workers)))
    shared_dynamics = replace(sizes.dynamics_config(), workers=sizes.dataset_dynamics_workers)
    dynamics = Job("dynamics", "shared-dynamics",
                   {"dataset": "dataset", "dynamics": asdict(shared_dynamics),
                    "seed": seed}, depends_on=("dataset",))
    policies = [
        Job(f"policy-{method}", "policy",
            {"method": method, "dynamics": "dynamics", "dataset": "dataset", "seed": seed,
             "noise_factor": sizes.noise_factor, "episode_steps": sizes.episode_steps,
             "policy": asdict(PolicyConfig(num_basis=sizes.num_basis)),
             "search": asdict(PolicySearchConfig(max_iterations=sizes.policy_iterations)),
             "evaluation_executions": sizes.evaluation_executions,
             "policy_cost_width": sizes.policy_cost_width,
             "policy_cost_pole_length": sizes.policy_cost_pole_length},
            depends_on=("dynamics",))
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
    if record.get("kind") != job.kind or _with_defaults(job.kind, record.get("params")) != \
            _with_defaults(job.kind, json.loads(json.dumps(job.params))):
        raise ValueError(f"{path} belongs to another job than {job.job_id!r} of this "
                         "experiment; use a new folder")
    return True


def _with_defaults(kind: str, params: Any) -> Any:
    """A job's parameters with the options added since they were written at their defaults
    (which reproduce what that version did), so that a finished job of an older version
    still counts as done; unreadable parameters are compared as they are."""
    if not isinstance(params, dict):
        return params
    try:
        if kind == "learning-run":
            run = RunConfig.from_record(params["run"], params["episodes"]).to_record()
            return {**params, "run": run}
        if kind == "shared-dynamics":
            return {**params, "dynamics": asdict(DynamicsConfig(**params["dynamics"]))}
        if kind == "policy":
            return {"policy_cost_width": None, "policy_cost_pole_length": None, **params,
                    "search": asdict(PolicySearchConfig(**params["search"]))}
        if kind == "timing":
            return {**params, "sizes": asdict(sizes_with_defaults(params["sizes"]))}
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
    from algorithms.checkpoint import save_checkpoint
    from algorithms.dynamics import learn_dynamics
    from algorithms.policy import initial_policy_params

    dataset = job_dir(experiment_dir, job.params["dataset"])
    run = json.loads((dataset / "config.json").read_text())
    config = RunConfig.from_record(run, episodes=1)
    Z, U = _episode_data(dataset)
    fit = learn_dynamics(Z, U, config.task.problem(), DynamicsConfig(**job.params["dynamics"]),
                         seed=int(job.params["seed"]),
                         obs_noise_std=np.sqrt(np.diag(config.task.observation_noise_cov)))
    # the checkpoint format needs a policy: the shared random start of the policy jobs
    start = initial_policy_params(config.task.problem(), config.policy,
                                  np.random.SeedSequence(job.params["seed"]))
    save_checkpoint(folder / "dynamics.npz", episode=len(Z), method="none",
                    controller="filter", problem=config.task.problem(), policy_params=start,
                    dynamics=fit.dynamics, direct_params=fit.direct_params)
    return {"trajectories": int(Z.shape[0]), "transitions": int(U.shape[0] * U.shape[1]),
            "dynamics": fit.report}


def _run_policy_job(job: Job, folder: Path, experiment_dir: Path) -> dict[str, Any]:
    from algorithms.checkpoint import load_checkpoint, save_checkpoint
    from algorithms.methods import get_method
    from algorithms.methods.predictions import scored
    from algorithms.policy import PolicyConfig, initial_policy_params
    from algorithms.policy_search import optimise_policy, predict
    from harness.records.files import write_npz_atomically
    from harness.runs.learn import evaluation_summary, finite_or_none, learner_problem, stream
    from harness.simulation.env import TaskConfig
    from harness.simulation.episodes import run_executions

    p = job.params
    shared = load_checkpoint(job_dir(experiment_dir, p["dynamics"]) / "dynamics.npz")
    method = get_method(p["method"])
    task = TaskConfig(noise_factor=p["noise_factor"], episode_steps=p["episode_steps"])
    problem = learner_problem(task.problem(), p.get("policy_cost_width"),
                              p.get("policy_cost_pole_length"))
    policy_config = PolicyConfig(**p["policy"])
    start = initial_policy_params(problem, policy_config, np.random.SeedSequence(p["seed"]))
    search = optimise_policy(method, start, shared.dynamics, problem,
                             PolicySearchConfig(**p["search"]), policy_config,
                             np.random.SeedSequence(p["seed"]))
    prediction = predict(method, search.params, shared.dynamics, problem,
                         policy_config.pseudo_noise_std)
    if problem != task.problem():  # recorded under the cost that scores the executions
        prediction = scored(prediction, task.problem())
    save_checkpoint(folder / "policy.npz", episode=0, method=method.name,
                    controller=method.controller.name, problem=problem,
                    policy_params=search.params, dynamics=shared.dynamics,
                    direct_params=shared.direct_params,
                    pseudo_noise_std=policy_config.pseudo_noise_std)
    controller = load_checkpoint(folder / "policy.npz").controller_object()
    # the same evaluation environments for every method (paired comparison)
    seeds = stream(int(p["seed"]), "evaluation", 10_000).spawn(p["evaluation_executions"])
    runs = run_executions(controller, task, seeds)
    write_npz_atomically(
        folder / "evaluation.npz", latent_cost=runs.cost, latent_state=runs.latent_state,
        action=runs.action,
        belief_mean=np.zeros(0) if runs.belief_mean is None else runs.belief_mean,
        predicted_cost_mean=np.asarray(prediction.cost_mean),
        predicted_cost_var=np.asarray(prediction.cost_var),
        predicted_state_mean=np.asarray(prediction.state_mean),
        predicted_state_cov=np.asarray(prediction.state_cov))
    return {"method": method.name, "predicted_total_cost": finite_or_none(search.predicted_cost),
            "initial_total_cost": finite_or_none(search.initial_cost),
            "iterations": search.iterations,
            "policy_s": search.wall_time_s, "evaluation": evaluation_summary(runs.cost)}
