"""The step every learning episode and every experiment policy job shares: optimise a policy
under a learnt model, record the method's prediction as the executions are scored, save the
checkpoint, and execute the controller it holds.

A learning run (:mod:`harness.runs.learn`) wraps it with the dynamics fit before and its logs,
evaluation arrays and summary line after; the common-dataset experiment's policy jobs
(:mod:`harness.runs.experiments`) with a shared model before and their evaluation arrays
after. The controller executed is the one read back from the checkpoint just written, so what
ran is what a user loads with ``algorithms.load_controller``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from algorithms.checkpoint import CheckpointContent, load_checkpoint, write_checkpoint
from algorithms.dynamics import Dynamics, DynamicsFit
from algorithms.methods import Method
from algorithms.methods.predictions import Prediction, scored
from algorithms.policy import PolicyConfig, PolicyParams
from algorithms.policy_search import (
    PolicySearchConfig,
    PolicySearchResult,
    optimise_policy,
    predict,
)
from algorithms.problem import ControlProblem
from harness.simulation.env import TaskConfig
from harness.simulation.episodes import Executions, run_executions


@dataclass(frozen=True)
class Learner:
    """What a policy step needs besides its data: the method, the problem it optimises (the
    learner's cost geometry and horizon), the task that scores and executes, the policy's size
    and its search."""

    method: Method
    problem: ControlProblem
    task: TaskConfig
    policy: PolicyConfig
    search: PolicySearchConfig


@dataclass(frozen=True)
class PolicyStepResult:
    """Attributes: search (the policy search), prediction (its ``T + 1`` rows as the
    executions are scored), runs (the executions, in the order of their seeds), execution_s
    (seconds of the executions)."""

    search: PolicySearchResult
    prediction: Prediction
    runs: Executions
    execution_s: float


@dataclass(frozen=True)
class PolicyStepSeeds:
    """The random streams of a policy step.

    Attributes:
        restarts: the policy search's fresh random starts (``PolicySearchConfig.restarts``).
        executions: one per execution of the controller, in order (each execution's
            environment: initial state and noise).
    """

    restarts: np.random.SeedSequence
    executions: Sequence[np.random.SeedSequence]


def policy_step(learner: Learner, start: PolicyParams, fit: DynamicsFit, checkpoint: Path,
                episode: int, seeds: PolicyStepSeeds) -> PolicyStepResult:
    """Search from ``start`` under the model(s) of ``fit`` (``DynamicsFit.models``), save
    ``checkpoint`` (for ``episode``: the fit's dynamics and Direct parameters, and the policy
    found) and execute its controller once per execution seed (module docstring)."""
    method, problem, dynamics = learner.method, learner.problem, fit.dynamics
    search = optimise_policy(method, start, fit.models, problem, learner.search,
                             learner.policy, seeds.restarts)
    prediction = recorded_prediction(learner, search.params, dynamics)
    write_checkpoint(checkpoint, CheckpointContent(
        episode=episode, method=method.name, controller=method.controller.name,
        problem=problem, policy_params=search.params, dynamics=dynamics,
        direct_params=fit.direct_params, pseudo_noise_std=learner.policy.pseudo_noise_std))
    controller = load_checkpoint(checkpoint).controller_object()
    begin = time.perf_counter()
    runs = run_executions(controller, learner.task, list(seeds.executions))
    return PolicyStepResult(search, prediction, runs, time.perf_counter() - begin)


def recorded_prediction(learner: Learner, params: PolicyParams, dynamics: Dynamics
                        ) -> Prediction:
    """The method's prediction for ``params`` as it is recorded beside the executions: its
    first ``T + 1`` rows (a longer learner horizon predicts more), with the cost rescored to
    the task's where the learner's cost differs."""
    prediction = predict(learner.method, params, dynamics, learner.problem,
                         learner.policy.pseudo_noise_std)
    task_problem = learner.task.problem()
    if learner.problem == task_problem:
        return prediction
    rows = learner.task.episode_steps + 1
    return scored(Prediction(*(part[:rows] for part in prediction)), task_problem)
