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
                                     (and frame_valid, for a camera that loses frames)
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
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from algorithms.checkpoint import (
    CHECKPOINT_FOLDER,
    checkpoint_name,
    load_checkpoint,
)
from algorithms.core import direct_compile_count
from algorithms.dynamics import DynamicsFit, FitStart, TrajectoryData, learn_dynamics
from algorithms.methods import get_method, load_plugin
from algorithms.policy import PolicyParams, initial_policy_params
from algorithms.policy_search import (
    compile_count,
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
from harness.report.statistics import (  # noqa: F401  (second_half, finite_or_none: re-exported)
    cost_summary,
    evaluation_summary,
    finite_or_none,
    second_half,
)
from harness.runs.config import (  # noqa: F401  (re-exported: the run's configuration)
    DEFAULT_POLICY_COST_WIDTH,
    RUN_FORMAT,
    RUN_KIND,
    RunConfig,
    learner_problem,
    run_record_with_defaults,
)
from harness.runs.policy_step import Learner, PolicyStepResult, PolicyStepSeeds, policy_step
from harness.runs.progress import progress_bar, progress_line
from harness.simulation.env import cartpole_mjcf
from harness.simulation.episodes import Executions, UniformRandomController, run_executions

SUMMARY_FILE = "summary.jsonl"
EPISODE_FOLDER = "episodes"
EVALUATION_FOLDER = "evaluations"
FIGURE_FOLDER = "figures"
STREAMS = {"episode": 0, "random_actions": 1, "evaluation": 2, "policy_start": 3,
           "policy_restarts": 4, "dynamics": 5}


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
    frame_valid: np.ndarray | None = None  # (T+1,) bool, a camera that loses frames


@dataclass
class EpisodeData:
    """The finished episodes' data the dynamics are learnt from, in episode order: each
    episode's observations ``(T+1, D)``, actions ``(T, F)`` and delivered-frame flags
    ``(T+1,)`` (None for a camera that loses no frames)."""

    observations: list[np.ndarray] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    frame_valid: list[np.ndarray | None] = field(default_factory=list)

    def append(self, observations: np.ndarray, actions: np.ndarray,
               frame_valid: np.ndarray | None) -> None:
        self.observations.append(observations)
        self.actions.append(actions)
        self.frame_valid.append(frame_valid)

    def trajectories(self) -> TrajectoryData:
        """The episodes as the dynamics learn from them: ``Z (R, T+1, D)``, ``U (R, T, F)``
        and the flags ``(R, T+1)`` bool, or None when no episode has flags (an episode without
        them had every frame delivered)."""
        Z, U = np.stack(self.observations), np.stack(self.actions)
        if all(flags is None for flags in self.frame_valid):
            return TrajectoryData(Z, U)
        valid = np.stack([np.ones(Z.shape[1], dtype=bool) if flags is None
                          else np.asarray(flags, dtype=bool) for flags in self.frame_valid])
        return TrajectoryData(Z, U, valid)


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
        self.learner = Learner(self.method, self.problem, self.task, config.policy, config.search)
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
            normalise=lambda found: run_record_with_defaults(found, config.episodes))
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
        data = self._finished_data()
        previous_fit, previous_policies = self._warm_starts()
        finished = len(self.summaries)
        with progress_bar(self.progress, self.config.total_episodes, finished) as (advance,
                                                                                  show):
            for index in range(finished, self.config.total_episodes):
                if index < self.config.random_episodes:
                    outcome = self._random_episode(index)
                else:
                    outcome, previous_fit, policy = self._learning_episode(
                        index, data, previous_fit, previous_policies)
                    previous_policies.append(policy)
                data.append(outcome.observations, outcome.actions, outcome.frame_valid)
                self._append_summary(outcome.summary)
                (show if self.progress and self._default_log else self.log)(
                    progress_line(outcome.summary, self.config.total_episodes))
                advance()
        return self.summaries

    def _finished_data(self) -> EpisodeData:
        """The finished episodes' data, read back from their logs (flags included)."""
        data = EpisodeData()
        for summary in self.summaries:
            path = self.path(EPISODE_FOLDER, summary["episode"], ".mcap")
            try:
                episode = read_episode(path)
            except LogFormatError as error:
                raise ValueError(f"finished episode log {path} is damaged: {error}") from error
            data.append(episode.observation, episode.action, episode.frame_valid)
        return data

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
                   "episode_cost": cost_summary(runs.cost[0]),
                   "timing": {"episode_s": time.perf_counter() - start}}
        return _outcome(summary, runs)

    def _learning_episode(self, index: int, data: EpisodeData,
                          previous_fit: DynamicsFit | None,
                          previous_policies: list[PolicyParams]
                          ) -> tuple[EpisodeOutcome, DynamicsFit, PolicyParams]:
        """Learning episode ``index`` (one pass of the paper's Algorithm 1, module docstring):
        learn the dynamics, optimise the policy, execute and evaluate its controller and write
        the episode's files; returns the outcome, and the fit and policy the next episode
        starts from."""
        seed = self.config.seed
        fit = self._fit_dynamics(index, data, previous_fit)
        start_params, start_from = self._policy_start(index, fit, previous_policies)
        executions = (stream(seed, "episode", index),
                      *_evaluation_seeds(seed, index, self.config.evaluation_executions))
        step = policy_step(self.learner, start_params, fit,
                           self.out_dir / CHECKPOINT_FOLDER / checkpoint_name(index), index,
                           PolicyStepSeeds(stream(seed, "policy_restarts", index), executions))
        self._write_log(step.runs, index, "learning")
        evaluation = self._write_evaluation(index, step)
        if self.config.figures:
            self._save_figure(index, step, evaluation)
        summary = self._learning_summary(index, fit, step, start_from, evaluation)
        return _outcome(summary, step.runs), fit, step.search.params

    def _fit_dynamics(self, index: int, data: EpisodeData, previous_fit: DynamicsFit | None
                      ) -> DynamicsFit:
        """The dynamics episode ``index`` executes under: learnt from every episode so far,
        warm-started from ``previous_fit`` as the schedule says (``algorithms.dynamics``),
        seeded by the episode's ``dynamics`` stream; a known camera noise is the task's."""
        config = self.config
        dynamics_seed = int(stream(config.seed, "dynamics", index).generate_state(1)[0])
        return learn_dynamics(
            data.trajectories(), self.problem, config.dynamics,
            FitStart(previous_fit, dynamics_seed, fit_index=index - config.random_episodes),
            obs_noise_std=np.sqrt(np.diag(self.task.observation_noise_cov)))

    def _write_evaluation(self, index: int, step: PolicyStepResult) -> Executions | None:
        """The evaluation executions (all but the episode's own) and the prediction, written
        to ``evaluations/``; returns the executions (None without evaluations)."""
        if not self.config.evaluation_executions:
            return None
        evaluation, prediction = _subset(step.runs, slice(1, None)), step.prediction
        write_npz_atomically(
            self.path(EVALUATION_FOLDER, index, ".npz"),
            latent_cost=evaluation.cost, latent_state=evaluation.latent_state,
            action=evaluation.action, **evaluation.flag_arrays(),
            predicted_cost_mean=np.asarray(prediction.cost_mean),
            predicted_cost_var=np.asarray(prediction.cost_var),
            predicted_state_mean=np.asarray(prediction.state_mean),
            predicted_state_cov=np.asarray(prediction.state_cov),
        )
        return evaluation

    def _save_figure(self, index: int, step: PolicyStepResult,
                     evaluation: Executions | None) -> None:
        """The episode's figure: predicted against executed costs and states."""
        from harness.viewing.episode_figure import save_episode_figure

        save_episode_figure(self.path(FIGURE_FOLDER, index, ".png"), step.prediction,
                            _subset(step.runs, slice(0, 1)), evaluation,
                            title=f"{self.method.name}, k = {self.config.noise_factor:g}, "
                                  f"episode {index}")

    def _learning_summary(self, index: int, fit: DynamicsFit, step: PolicyStepResult,
                          start_from: int | None, evaluation: Executions | None
                          ) -> dict[str, Any]:
        """The summary line of learning episode ``index`` (``summary.jsonl``)."""
        search = step.search
        return {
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
            "predicted_cost": cost_summary(np.asarray(step.prediction.cost_mean)),
            "episode_cost": cost_summary(step.runs.cost[0]),
            "evaluation": None if evaluation is None else evaluation_summary(evaluation.cost),
            "timing": {
                "dynamics_s": fit.report.get("wall_time_s"),
                "policy_s": search.wall_time_s,
                "execution_and_evaluation_s": step.execution_s,
                "policy_objective_compilations": compile_count(),
                "dynamics_objective_compilations": direct_compile_count(),
            },
        }

    def _policy_start(self, index: int, fit: DynamicsFit, previous: list[PolicyParams]
                      ) -> tuple[PolicyParams, int | None]:
        """The policy search's start: a random policy at first; then, as the authors'
        ``learnPolicy``, the earlier policy with the lowest predicted cost under the new model
        (a random one where none is predictable). Returns it and its episode."""
        config = self.config
        if not previous:
            return initial_policy_params(self.problem, config.policy,
                                         stream(config.seed, "policy_start", index),
                                         self.method.policy_input), None
        costs = [float(search_objective(predict(self.method, params, fit.dynamics, self.problem,
                                                config.policy.pseudo_noise_std),
                                        config.search.exploration))
                 for params in previous]
        costs = [cost if np.isfinite(cost) else np.inf for cost in costs]
        best = int(np.argmin(costs))
        if not np.isfinite(costs[best]):  # no earlier policy is predictable under this model
            return initial_policy_params(self.problem, config.policy,
                                         stream(config.seed, "policy_start", index),
                                         self.method.policy_input), None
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


def _outcome(summary: dict[str, Any], runs: Executions) -> EpisodeOutcome:
    """The outcome of an episode whose execution is the first of ``runs``."""
    flags = None if runs.frame_valid is None else runs.frame_valid[0]
    return EpisodeOutcome(summary, runs.observation[0], runs.action[0], flags)


def _subset(runs: Executions, rows: slice) -> Executions:
    def pick(array):
        return None if array is None else array[rows]

    return replace(runs, latent_state=runs.latent_state[rows], observation=runs.observation[rows],
                   action=runs.action[rows], cost=runs.cost[rows],
                   belief_mean=pick(runs.belief_mean), belief_cov=pick(runs.belief_cov),
                   frame_valid=pick(runs.frame_valid))
