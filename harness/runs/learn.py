"""``fpilco run``: one method learning the noisy cartpole (the paper's Algorithm 1).

Episode 0 (``random_episodes`` of them) applies random forces. Then, per learning episode
``i``: learn the dynamics from all episodes so far (warm-started from the previous fit), optimise
the policy with the method's prediction (warm-started from the previous policy), run episode
``i`` on the simulator with the method's controller, and evaluate that controller on
``evaluation_executions`` independent executions (fresh initial states and noise), all
stepped together with one vmapped controller call per control step.

The run folder::

    config.json                      the run's configuration (written first)
    summary.jsonl                    one JSON line per finished episode (rewritten atomically)
    episodes/episode_0003.mcap       each episode's log, belief channels included
    checkpoints/episode_0003.npz     the dynamics and policy episode 3 executed
    evaluations/episode_0003.npz     per-execution latent costs and states, and the prediction
    figures/episode_0003.png         predicted against executed costs and states

An episode is finished when its summary line exists; its other files are written before it.
``resume=True`` continues after the last finished episode (files of an unfinished one are
redone) and gives the same records as an uninterrupted run: every random stream is derived
from the seed and the episode index alone, and the warm starts are read back from the last
checkpoint.

Seeding: ``SeedSequence(seed, spawn_key=(purpose, episode))`` with the purposes of
:data:`STREAMS`: episode environments, random actions, evaluation environments, the policy's
random start and restarts, and the dynamics fit's inducing-input start.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from algorithms.checkpoint import (
    CHECKPOINT_FOLDER,
    checkpoint_name,
    load_checkpoint,
    save_checkpoint,
)
from algorithms.core.direct_coordinates import compile_count as direct_compile_count
from algorithms.dynamics import DynamicsConfig, DynamicsFit, learn_dynamics
from algorithms.methods import get_method, load_plugin
from algorithms.methods.predictions import Prediction, scored
from algorithms.policy import PolicyConfig, PolicyParams, initial_policy_params
from algorithms.policy_search import (
    PolicySearchConfig,
    compile_count,
    optimise_policy,
    predict,
    search_objective,
)
from algorithms.problem import ControlProblem
from harness.records.files import (
    load_or_create_config,
    software_versions,
    write_bytes_atomically,
    write_npz_atomically,
)
from harness.records.logs import LogFormatError, read_episode, write_episode
from harness.simulation.cameras import loggable_camera
from harness.simulation.env import TaskConfig, cartpole_mjcf
from harness.simulation.episodes import Executions, UniformRandomController, run_executions

# The learner's cost width sigma_c (m) by default: None, the task's (the paper's 0.25 m).
DEFAULT_POLICY_COST_WIDTH: float | None = None
RUN_KIND = "fpilco.run"
RUN_FORMAT = 1
SUMMARY_FILE = "summary.jsonl"
EPISODE_FOLDER = "episodes"
EVALUATION_FOLDER = "evaluations"
FIGURE_FOLDER = "figures"
STREAMS = {"episode": 0, "random_actions": 1, "evaluation": 2, "policy_start": 3,
           "policy_restarts": 4, "dynamics": 5}


@dataclass(frozen=True)
class RunConfig:
    """A learning run. The same config always gives the same records.

    Attributes:
        algorithm: registered method name (``pilco``, ``dallaire``, ``deisenroth-peters``,
            ``filtered-pilco``, or a plugin's).
        noise_factor: camera noise factor ``k`` (paper: 3), ``>= 0``.
        episodes: learning episodes after the random ones, ``>= 1`` (not part of the run's
            identity: a finished run can be extended with ``resume``).
        seed: the run's seed, ``>= 0``.
        random_episodes: episodes of random forces before learning starts (paper: 1).
        evaluation_executions: executions evaluating each episode's controller (paper: 100).
        episode_steps: control steps per episode (paper: 60).
        policy, search, dynamics: the policy's size and start, its optimiser, the dynamics.
        plugins: modules or ``.py`` files imported first (they register extra methods).
        figures: draw the per-episode figure.
        pole_mass: the simulated pole (``harness.simulation.env.TaskConfig.pole_mass``).
        policy_cost_width: ``sigma_c`` (m) of the cost the learner predicts and the policy
            search minimises, or a tuple of widths for their scale mixture (pilco-matlab's
            ``loss_cp``); None (default): the task's (paper: 0.25). Executions and
            evaluations always score the task's cost, so runs with another width stay
            comparable.
        policy_cost_pole_length: the pole length ``l`` (m) in that cost (None: the task's,
            0.2); with ``policy_cost_width`` it sets the learner's cost geometry (the
            authors' cartpole code: ``l = 0.5``, ``sigma_c = 0.25``).
        policy_horizon: control steps the learner predicts and the policy search sums the
            cost over (None: the episode's ``episode_steps``; at least that many). A longer
            horizon makes the search value a pole still balanced after the episode's end
            (PILCO's cartpole predicts 4 s); the recorded predictions keep the episode's rows.
        camera: the observation model (``harness.simulation.cameras``): ``"gaussian"`` (the
            paper's), ``"finite-difference"`` or ``"outliers:P:S"``; the learners' models
            and filters assume the paper's camera either way, which is what such a run
            measures. Cameras that lose frames are refused until the filters handle them.
    """

    algorithm: str
    noise_factor: float = 3.0
    episodes: int = 10
    seed: int = 0
    random_episodes: int = 1
    evaluation_executions: int = 100
    episode_steps: int = 60
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    search: PolicySearchConfig = field(default_factory=PolicySearchConfig)
    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    plugins: tuple[str, ...] = ()
    figures: bool = True
    pole_mass: str = "tip"
    policy_cost_width: float | tuple[float, ...] | None = DEFAULT_POLICY_COST_WIDTH
    policy_cost_pole_length: float | None = None
    policy_horizon: int | None = None
    camera: str = "gaussian"

    def __post_init__(self) -> None:
        object.__setattr__(self, "camera", loggable_camera(self.camera))
        if isinstance(self.policy_cost_width, tuple | list):
            widths = tuple(self.policy_cost_width)
            if not widths or not all(_positive_number(w) for w in widths):
                raise ValueError(f"policy_cost_width must be a positive number, a non-empty "
                                 f"tuple of them or None, got {self.policy_cost_width!r}")
            object.__setattr__(self, "policy_cost_width",
                               float(widths[0]) if len(widths) == 1
                               else tuple(float(w) for w in widths))
        for name in ("policy_cost_width", "policy_cost_pole_length"):
            value = getattr(self, name)
            if isinstance(value, tuple):
                continue
            if value is not None and not _positive_number(value):
                raise ValueError(f"{name} must be a positive number or None, got {value!r}")
        if not isinstance(self.algorithm, str) or not self.algorithm:
            raise ValueError(f"algorithm must be a method name, got {self.algorithm!r}")
        for name, minimum in (("episodes", 1), ("seed", 0), ("random_episodes", 1),
                              ("evaluation_executions", 0), ("episode_steps", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
        horizon = self.policy_horizon
        if horizon is not None and (isinstance(horizon, bool) or not isinstance(horizon, int)
                                    or horizon < self.episode_steps):
            raise ValueError(f"policy_horizon must be None or an integer >= episode_steps "
                             f"({self.episode_steps}), got {horizon!r}")
        noise = self.noise_factor
        if isinstance(noise, bool) or not isinstance(noise, int | float) \
                or not math.isfinite(noise) or noise < 0:
            raise ValueError(f"noise_factor must be a finite number >= 0, got {noise!r}")
        object.__setattr__(self, "noise_factor", float(noise))
        if self.dynamics.obs_noise == "known" and noise == 0:
            raise ValueError("dynamics obs_noise='known' holds the camera noise: it needs "
                             "noise_factor > 0")
        object.__setattr__(self, "plugins", tuple(str(p) for p in self.plugins))

    @property
    def task(self) -> TaskConfig:
        return TaskConfig(noise_factor=self.noise_factor, episode_steps=self.episode_steps,
                          pole_mass=self.pole_mass, camera=self.camera)

    @property
    def total_episodes(self) -> int:
        return self.random_episodes + self.episodes

    def to_record(self) -> dict[str, Any]:
        """JSON-able, without ``episodes`` (see the attribute) and ``figures``."""
        record = asdict(self)
        del record["episodes"], record["figures"]
        record["plugins"] = list(self.plugins)
        return json.loads(json.dumps(record))

    @classmethod
    def from_record(cls, record: dict[str, Any], episodes: int, figures: bool = True) -> RunConfig:
        """Inverse of :meth:`to_record`."""
        values = {f.name: record[f.name] for f in fields(cls) if f.name in record
                  and f.name not in ("policy", "search", "dynamics", "plugins")}
        for name in ("policy_cost_width", "policy_cost_pole_length", "policy_horizon"):
            values.setdefault(name, None)  # records from before them: the task's problem
        if isinstance(values["policy_cost_width"], list):  # a scale mixture, from JSON
            values["policy_cost_width"] = tuple(values["policy_cost_width"])
        return cls(**values, episodes=episodes, figures=figures,
                   policy=PolicyConfig(**record["policy"]),
                   search=PolicySearchConfig(**record["search"]),
                   dynamics=DynamicsConfig(**record["dynamics"]),
                   plugins=tuple(record.get("plugins", ())))


def learner_problem(task_problem: ControlProblem,
                    cost_width: float | tuple[float, ...] | None = None,
                    cost_pole_length: float | None = None,
                    horizon: int | None = None) -> ControlProblem:
    """The task's problem with the learner's cost geometry and prediction horizon (None keeps
    the task's value)."""
    if horizon is not None:
        task_problem = replace(task_problem, horizon=int(horizon))
    if cost_width is not None:
        task_problem = replace(task_problem, cost_width=(
            tuple(float(w) for w in cost_width) if isinstance(cost_width, tuple | list)
            else float(cost_width)))
    if cost_pole_length is not None:
        task_problem = replace(task_problem, pole_length=float(cost_pole_length))
    return task_problem


def _positive_number(value: Any) -> bool:
    return (not isinstance(value, bool) and isinstance(value, int | float)
            and math.isfinite(value) and value > 0)


def _first_rows(prediction: Prediction, rows: int) -> Prediction:
    """The prediction's rows ``t = 0 .. rows - 1`` (a longer learner horizon's first part)."""
    return Prediction(*(part[:rows] for part in prediction))


def _with_defaults(found: dict[str, Any], episodes: int) -> dict[str, Any]:
    """A stored run record with the options added since it was written at their defaults
    (which reproduce what that version did), so that older run folders can be resumed."""
    try:
        return {**found, **RunConfig.from_record(found, episodes).to_record()}
    except (KeyError, TypeError, ValueError):
        return found  # compared as it is: the differences are reported


def stream(seed: int, purpose: str, episode: int) -> np.random.SeedSequence:
    """The random stream of ``purpose`` (a key of :data:`STREAMS`) for ``episode``."""
    return np.random.SeedSequence(seed, spawn_key=(STREAMS[purpose], episode))


def episode_file(index: int) -> str:
    return f"episode_{index:04d}"


@dataclass
class EpisodeOutcome:
    """What one finished episode produced (the summary line and the data for the next)."""

    summary: dict[str, Any]
    observations: np.ndarray  # (T+1, D)
    actions: np.ndarray  # (T, F)


class LearningRun:
    """A run folder being filled, episode by episode (see the module docstring)."""

    def __init__(self, config: RunConfig, out_dir: Path | str, resume: bool = False,
                 progress: bool = True, log: Callable[[str], None] | None = None) -> None:
        for plugin in config.plugins:
            load_plugin(plugin)
        self.method = get_method(config.algorithm)  # unknown names raise, listing known ones
        self.config = config
        self.out_dir = Path(out_dir)
        self.task = config.task
        self.problem: ControlProblem = learner_problem(
            self.task.problem(), config.policy_cost_width, config.policy_cost_pole_length,
            config.policy_horizon)
        self.progress = progress
        self._default_log = log is None
        self.log = log or (lambda line: print(line, file=sys.stderr, flush=True))
        summary_exists = (self.out_dir / SUMMARY_FILE).exists()
        if summary_exists and not resume:
            raise ValueError(f"{self.out_dir} already holds a run; pass resume=True (--resume) "
                             "to continue it, or use a new folder")
        record = {**config.to_record(), "format": RUN_FORMAT, "problem": self.problem.to_record(),
                  "versions": software_versions()}
        self.record = load_or_create_config(
            self.out_dir, record, RUN_KIND,
            normalise=lambda found: _with_defaults(found, config.episodes))
        self.summaries = self._read_summaries()

    # -- the folder ---------------------------------------------------------------------------

    def path(self, folder: str, index: int, suffix: str) -> Path:
        return self.out_dir / folder / f"{episode_file(index)}{suffix}"

    def _read_summaries(self) -> list[dict[str, Any]]:
        path = self.out_dir / SUMMARY_FILE
        if not path.exists():
            return []
        summaries = []
        for number, line in enumerate(path.read_text().splitlines(), start=1):
            try:
                summary = json.loads(line)
            except ValueError as error:
                raise ValueError(f"{path} line {number} is not JSON ({error}); the run folder "
                                 "is corrupt") from error
            if not isinstance(summary, dict) or summary.get("episode") != number - 1:
                raise ValueError(f"{path} line {number} is not the summary of episode "
                                 f"{number - 1}; the run folder is corrupt")
            summaries.append(summary)
        for summary in summaries:
            missing = [name for name in self._episode_files(summary["episode"])
                       if not name.exists()]
            if missing:
                raise ValueError(f"episode {summary['episode']} is marked finished in {path} "
                                 f"but {missing[0]} is missing; the run folder is corrupt")
        return summaries

    def _episode_files(self, index: int) -> list[Path]:
        files = [self.path(EPISODE_FOLDER, index, ".mcap")]
        if index >= self.config.random_episodes:
            files.append(self.out_dir / CHECKPOINT_FOLDER / checkpoint_name(index))
            if self.config.evaluation_executions:
                files.append(self.path(EVALUATION_FOLDER, index, ".npz"))
        return files

    def _append_summary(self, summary: dict[str, Any]) -> None:
        self.summaries.append(summary)
        text = "".join(json.dumps(s, sort_keys=True, allow_nan=False) + "\n"
                       for s in self.summaries)
        write_bytes_atomically(self.out_dir / SUMMARY_FILE, text.encode())

    # -- running ------------------------------------------------------------------------------

    def run(self) -> list[dict[str, Any]]:
        """Run (or finish) every episode; returns the summary lines."""
        observations, actions = self._finished_data()
        previous_fit, previous_policies = self._warm_starts()
        finished = len(self.summaries)
        with _progress_bar(self.progress, self.config.total_episodes, finished) as (advance,
                                                                                  show):
            for index in range(finished, self.config.total_episodes):
                if index < self.config.random_episodes:
                    outcome = self._random_episode(index)
                else:
                    outcome, previous_fit, policy = self._learning_episode(
                        index, np.stack(observations), np.stack(actions), previous_fit,
                        previous_policies)
                    previous_policies.append(policy)
                observations.append(outcome.observations)
                actions.append(outcome.actions)
                self._append_summary(outcome.summary)
                (show if self.progress and self._default_log else self.log)(
                    _progress_line(outcome.summary, self.config.total_episodes))
                advance()
        return self.summaries

    def _finished_data(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        observations, actions = [], []
        for summary in self.summaries:
            path = self.path(EPISODE_FOLDER, summary["episode"], ".mcap")
            try:
                episode = read_episode(path)
            except LogFormatError as error:
                raise ValueError(f"finished episode log {path} is damaged: {error}") from error
            observations.append(episode.observation)
            actions.append(episode.action)
        return observations, actions

    def _warm_starts(self) -> tuple[DynamicsFit | None, list[PolicyParams]]:
        """The last fit and every policy so far, read back from the checkpoints."""
        learnt = [s for s in self.summaries if s["kind"] == "learning"]
        checkpoints = [load_checkpoint(self.out_dir / CHECKPOINT_FOLDER
                                       / checkpoint_name(s["episode"])) for s in learnt]
        if not checkpoints:
            return None, []
        last = checkpoints[-1]
        return (DynamicsFit(last.dynamics, last.direct_params),
                [c.policy_params for c in checkpoints])

    def _episode_config(self, index: int, kind: str) -> dict[str, Any]:
        return {**self.record, "episode_index": index, "episode_kind": kind,
                "episode_seed": {"entropy": self.config.seed,
                                 "spawn_key": [STREAMS["episode"], index]}}

    def _random_episode(self, index: int) -> EpisodeOutcome:
        start = time.perf_counter()
        controller = UniformRandomController(self.task.force_limit,
                                             [stream(self.config.seed, "random_actions", index)])
        runs = run_executions(controller, self.task, [stream(self.config.seed, "episode", index)])
        self._write_log(runs, index, "random")
        summary = {"episode": index, "kind": "random", "algorithm": self.config.algorithm,
                   "episode_cost": _cost_summary(runs.cost[0]),
                   "timing": {"episode_s": time.perf_counter() - start}}
        return EpisodeOutcome(summary, runs.observation[0], runs.action[0])

    def _learning_episode(self, index: int, Z: np.ndarray, U: np.ndarray,
                          previous_fit: DynamicsFit | None,
                          previous_policies: list[PolicyParams]):
        config, seed = self.config, self.config.seed
        dynamics_seed = int(stream(seed, "dynamics", index).generate_state(1)[0])
        fit = learn_dynamics(Z, U, self.problem, config.dynamics, previous_fit, dynamics_seed,
                             fit_index=index - config.random_episodes,
                             obs_noise_std=np.sqrt(np.diag(self.task.observation_noise_cov)))
        start_params, start_from = self._policy_start(index, fit, previous_policies)
        search = optimise_policy(self.method, start_params, fit.dynamics, self.problem,
                                 config.search, config.policy,
                                 stream(seed, "policy_restarts", index))
        prediction = predict(self.method, search.params, fit.dynamics, self.problem,
                             config.policy.pseudo_noise_std)
        if self.problem != self.task.problem():  # recorded as the executions are scored:
            prediction = scored(_first_rows(prediction, self.task.episode_steps + 1),
                                self.task.problem())
        save_checkpoint(self.out_dir / CHECKPOINT_FOLDER / checkpoint_name(index),
                        episode=index, method=self.method.name,
                        controller=self.method.controller.name, problem=self.problem,
                        policy_params=search.params, dynamics=fit.dynamics,
                        direct_params=fit.direct_params,
                        pseudo_noise_std=config.policy.pseudo_noise_std)
        controller = load_checkpoint(self.out_dir / CHECKPOINT_FOLDER
                                     / checkpoint_name(index)).controller_object()
        start = time.perf_counter()
        seeds = [stream(seed, "episode", index),
                 *_evaluation_seeds(seed, index, config.evaluation_executions)]
        runs = run_executions(controller, self.task, seeds)
        execution_time = time.perf_counter() - start
        self._write_log(runs, index, "learning")
        evaluation = None
        if config.evaluation_executions:
            evaluation = _subset(runs, slice(1, None))
            write_npz_atomically(
                self.path(EVALUATION_FOLDER, index, ".npz"),
                latent_cost=evaluation.cost, latent_state=evaluation.latent_state,
                action=evaluation.action,
                predicted_cost_mean=np.asarray(prediction.cost_mean),
                predicted_cost_var=np.asarray(prediction.cost_var),
                predicted_state_mean=np.asarray(prediction.state_mean),
                predicted_state_cov=np.asarray(prediction.state_cov),
            )
        if config.figures:
            from harness.viewing.episode_figure import save_episode_figure

            save_episode_figure(self.path(FIGURE_FOLDER, index, ".png"), prediction,
                                _subset(runs, slice(0, 1)), evaluation,
                                title=f"{self.method.name}, k = {config.noise_factor:g}, "
                                      f"episode {index}")
        summary = {
            "episode": index, "kind": "learning", "algorithm": self.method.name,
            "dynamics": {k: v for k, v in fit.report.items()
                         if k not in ("wall_time_s", "init_time_s")},
            "policy": {
                "predicted_total_cost": finite_or_none(search.predicted_cost),
                "initial_total_cost": finite_or_none(search.initial_cost),
                "start_costs": [c if np.isfinite(c) else None for c in search.start_costs],
                "started_from_episode": start_from,
                "iterations": search.iterations, "evaluations": search.evaluations,
                "rejected_steps": search.rejected,
            },
            "predicted_cost": _cost_summary(np.asarray(prediction.cost_mean)),
            "episode_cost": _cost_summary(runs.cost[0]),
            "evaluation": None if evaluation is None else evaluation_summary(evaluation.cost),
            "timing": {
                "dynamics_s": fit.report.get("wall_time_s"),
                "policy_s": search.wall_time_s,
                "execution_and_evaluation_s": execution_time,
                "policy_objective_compilations": compile_count(),
                "dynamics_objective_compilations": direct_compile_count(),
            },
        }
        outcome = EpisodeOutcome(summary, runs.observation[0], runs.action[0])
        return outcome, fit, search.params

    def _policy_start(self, index: int, fit: DynamicsFit, previous: list[PolicyParams]
                      ) -> tuple[PolicyParams, int | None]:
        """The policy search's start: a random policy at first; then the last episode's policy,
        or (``start_from="best-previous"``, the authors' ``learnPolicy``) the previous policy
        with the lowest predicted cost under the new model. Returns it and its episode."""
        config = self.config
        if not previous:
            return initial_policy_params(self.problem, config.policy,
                                         stream(config.seed, "policy_start", index)), None
        if config.search.start_from == "previous":
            return previous[-1], index - 1
        costs = [float(search_objective(predict(self.method, params, fit.dynamics, self.problem,
                                                config.policy.pseudo_noise_std),
                                        config.search.exploration))
                 for params in previous]
        costs = [cost if np.isfinite(cost) else np.inf for cost in costs]
        best = int(np.argmin(costs))
        if not np.isfinite(costs[best]):  # no earlier policy is predictable under this model
            return initial_policy_params(self.problem, config.policy,
                                         stream(config.seed, "policy_start", index)), None
        return previous[best], config.random_episodes + best

    def _write_log(self, runs: Executions, index: int, kind: str) -> None:
        mjcf = cartpole_mjcf(self.task.pole_length, self.task.force_limit,
                             self.task.pole_mass)
        episode = runs.episode(0, episode_index=index,
                               metadata=self._episode_config(index, kind), mjcf=mjcf)
        write_episode(self.path(EPISODE_FOLDER, index, ".mcap"), episode)


def run_learning(config: RunConfig, out_dir: Path | str, resume: bool = False,
                 progress: bool = True, log: Callable[[str], None] | None = None
                 ) -> list[dict[str, Any]]:
    """Run ``config`` into ``out_dir`` (see the module docstring); returns the summary lines.

    Raises:
        ValueError: an unknown algorithm (the message lists the known ones), bad sizes or
            noise, ``out_dir`` holding another configuration, a run without ``resume``, or a
            corrupt run folder.
    """
    return LearningRun(config, out_dir, resume, progress, log).run()


def _evaluation_seeds(seed: int, episode: int, count: int) -> list[np.random.SeedSequence]:
    return stream(seed, "evaluation", episode).spawn(count) if count else []


def _subset(runs: Executions, rows: slice) -> Executions:
    def pick(array):
        return None if array is None else array[rows]

    return replace(runs, latent_state=runs.latent_state[rows], observation=runs.observation[rows],
                   action=runs.action[rows], cost=runs.cost[rows],
                   belief_mean=pick(runs.belief_mean), belief_cov=pick(runs.belief_cov))


def second_half(costs: np.ndarray) -> np.ndarray:
    """The rows ``t = T/2 .. T`` of ``costs (..., T+1)`` (``t = 30 .. 60`` for ``T = 60``, the
    window of the paper's statistics), as the last axis."""
    steps = costs.shape[-1] - 1
    return costs[..., steps // 2:]


def finite_or_none(value: float) -> float | None:
    """``value``, or None where it is not finite (JSON has no NaN)."""
    return float(value) if np.isfinite(value) else None


def _cost_summary(costs: np.ndarray) -> dict[str, float | None]:
    return {"total": finite_or_none(np.sum(costs)),
            "mean_second_half": finite_or_none(np.mean(second_half(costs)))}


def evaluation_summary(costs: np.ndarray) -> dict[str, Any]:
    """Summary of ``costs (n, T+1)``: the mean cost over ``t = T/2 .. T`` and the totals.

    ``balanced_fraction``: the executions whose mean cost over that window is below 0.2 (the
    hanging pole costs 0.72, a pole swinging through the top about 0.5).
    """
    window = second_half(costs).mean(axis=1)
    totals = costs.sum(axis=1)
    return {
        "executions": int(costs.shape[0]),
        "mean_second_half": float(window.mean()),
        "median_second_half": float(np.median(window)),
        "total_mean": float(totals.mean()),
        "total_sd": float(totals.std(ddof=1)) if costs.shape[0] > 1 else 0.0,
        "balanced_fraction": float(np.mean(window < 0.2)),
    }


def _progress_line(summary: dict[str, Any], total: int) -> str:
    head = f"episode {summary['episode']:>2}/{total - 1} {summary['algorithm']}"
    if summary["kind"] == "random":
        return f"{head}: random forces, observed cost {summary['episode_cost']['total']:.1f}"
    timing, dynamics, policy = summary["timing"], summary["dynamics"], summary["policy"]
    evaluation = summary["evaluation"]
    predicted = policy["predicted_total_cost"]
    predicted = "not finite" if predicted is None else f"{predicted:.1f}"
    line = (f"{head}: dynamics {timing['dynamics_s']:.1f} s ({dynamics['iterations']} it, "
            f"loss {dynamics['final_loss']:.1f}) | policy {timing['policy_s']:.1f} s "
            f"({policy['iterations']} it, predicted {predicted}) | "
            f"observed {summary['episode_cost']['total']:.1f}")
    if evaluation is not None:
        line += (f" | evaluation ({evaluation['executions']}) mean cost t>=T/2 "
                 f"{evaluation['mean_second_half']:.3f}, balanced "
                 f"{evaluation['balanced_fraction']:.0%}")
    return line


@contextmanager
def _progress_bar(enabled: bool, total: int, done: int) -> Iterator[tuple[Callable, Callable]]:
    """``(advance, show)``: advance the bar by one episode; print a line above the bar."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    progress = Progress(TextColumn("[bold]learning[/bold]"), BarColumn(), MofNCompleteColumn(),
                        TextColumn("episodes"), TimeElapsedColumn(),
                        console=Console(file=sys.stderr), disable=not enabled)
    with progress:
        task = progress.add_task("episodes", total=total, completed=done)
        yield (lambda: progress.advance(task)), progress.console.print

