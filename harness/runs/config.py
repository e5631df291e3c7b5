"""The configuration of a learning run (``fpilco run``) and its versioning.

A :class:`RunConfig` is everything that determines a run's records (the same config always
gives the same records); ``to_record`` is what a run folder's ``config.json`` holds, and
:func:`migrate_run_record` reads the records of older versions, in steps:

* format 1 grew options without a version bump: a key a record lacks takes the value of
  :data:`FORMAT_1_VALUES`, what the versions without it ran (the paper's formulation, which the
  dataclass defaults stay; the default learner of the command line is a preset,
  :mod:`harness.runs.presets`);
* format 2 removed the options no configuration set off their one value
  (:data:`FORMAT_2_REMOVED`): a record of format 1 holding that value loads to the same
  configuration, one holding another is refused (:func:`without_removed_options`).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

from algorithms.dynamics import DynamicsConfig
from algorithms.policy import PolicyConfig
from algorithms.policy_search import PolicySearchConfig
from algorithms.problem import ControlProblem
from harness.simulation.cameras import canonical_camera
from harness.simulation.env import TaskConfig

# The learner's cost width sigma_c (m) by default: None, the task's (the paper's 0.25 m).
DEFAULT_POLICY_COST_WIDTH: float | None = None
RUN_KIND = "fpilco.run"
RUN_FORMAT = 2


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
            paper's), ``"finite-difference"``, ``"outliers:P:S"`` or ``"dropout:P"``. The
            learners' models and predictions assume the paper's camera either way, which is
            what such a run measures; a lost frame of ``dropout:P`` is known as lost: the
            execution filter predicts without an update there and the dynamics fits leave
            its held reading out (``algorithms.dynamics``).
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
        object.__setattr__(self, "camera", canonical_camera(self.camera))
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
        """Inverse of :meth:`to_record`; a record of an older format is migrated first
        (:func:`migrate_run_record`)."""
        record = migrate_run_record(record)
        values = {f.name: record[f.name] for f in fields(cls) if f.name in record
                  and f.name not in ("policy", "search", "dynamics", "plugins")}
        if isinstance(values["policy_cost_width"], list):  # a scale mixture, from JSON
            values["policy_cost_width"] = tuple(values["policy_cost_width"])
        return cls(**values, episodes=episodes, figures=figures,
                   policy=PolicyConfig(**record["policy"]),
                   search=PolicySearchConfig(**record["search"]),
                   dynamics=DynamicsConfig(**record["dynamics"]),
                   plugins=tuple(record.get("plugins", ())))


# What a run record of format 1 means where it lacks a key. Format 1 grew options without a
# version bump, each absent from the records written before it and run as below (the paper's
# formulation). Written out rather than taken from the dataclass defaults, so that a later
# change of a default cannot change what an old record means (tests/test_presets.py checks
# that they agree today; a default that changes needs a new format and a migration step).
FORMAT_1_VALUES: dict[str, Any] = {
    "random_episodes": 1, "evaluation_executions": 100, "episode_steps": 60, "plugins": [],
    "pole_mass": "tip", "policy_cost_width": None, "policy_cost_pole_length": None,
    "policy_horizon": None, "camera": "gaussian",
    "policy": {"num_basis": 100, "center_spread": [1.0] * 5, "target_std": 0.1,
               "initial_lengthscales": [1.0, 1.0, 1.0, 0.7, 0.7], "pseudo_noise_std": 0.01},
    "search": {"max_iterations": 300, "history_size": 20, "restarts": 0,
               "start_from": "best-previous", "exploration": 0.0, "restart_above": None},
    "dynamics": {"method": "direct", "num_inducing": 50, "iterations": 150,
                 "warm_iterations": 75, "warm_start": "continue", "fresh_fits": 7,
                 "ar_iterations": 300, "workers": 1, "pad_multiple": 4, "prior_mean": "euler",
                 "angle_inputs": "raw", "restarts": 0, "snr_limit": 2000.0,
                 "obs_noise": "learnt", "keep": "best",
                 "process_noise": "learnt", "angle_lengthscale": "separate"},
}

# The options format 2 removed, (table, key) -> the one value any record held (no preset,
# experiment or ablation set the other, "identity" or "previous"), which is how every run
# still goes: the GP's linear prior mean with Euler terms (the authors' cartpole GP) and the
# policy search started from the earlier policy predicted best (the authors' learnPolicy).
FORMAT_2_REMOVED: dict[tuple[str, str], Any] = {
    ("dynamics", "prior_mean"): "euler",
    ("search", "start_from"): "best-previous",
}


def migrate_run_record(record: dict[str, Any]) -> dict[str, Any]:
    """``record`` in the current format (:data:`RUN_FORMAT`; module docstring): every key it
    lacks, nested tables too, at its :data:`FORMAT_1_VALUES` value, then the options format 2
    removed dropped (:func:`without_removed_options`). A record without ``format`` (a
    partial record, an experiment's learner, a job's run) is read alike: either step leaves
    what it need not change. A record of a format this version does not know, or one that
    sets a removed option off its one value, is refused with ``ValueError``."""
    found = record.get("format", RUN_FORMAT)
    if found not in range(1, RUN_FORMAT + 1):
        raise ValueError(f"run record of format {found!r}; this fpilco reads formats 1 to "
                         f"{RUN_FORMAT}")
    migrated = dict(record)
    for key, value in FORMAT_1_VALUES.items():
        if isinstance(value, dict):
            migrated[key] = {**value, **dict(record.get(key) or {})}
        else:
            migrated.setdefault(key, value)
    return {**without_removed_options(migrated), "format": RUN_FORMAT}


def without_removed_options(record: dict[str, Any]) -> dict[str, Any]:
    """The step from run format 1 to 2: ``record`` (a run record or a partial one, such as a
    configuration file) without the options of :data:`FORMAT_2_REMOVED`, each checked to hold
    the one value it ran with; ``ValueError`` for another (this fpilco cannot run it)."""
    migrated = dict(record)
    for (table, key), only in FORMAT_2_REMOVED.items():
        options = migrated.get(table)
        if not isinstance(options, dict) or key not in options:
            continue
        if options[key] != only:
            raise ValueError(f"{table}.{key} = {options[key]!r} is no longer an option: run "
                             f"format 2 removed {table}.{key}, and every run goes as "
                             f"{only!r} (an fpilco that reads only run format 1 ran "
                             f"{options[key]!r})")
        migrated[table] = {name: value for name, value in options.items() if name != key}
    return migrated


def migrated_table(name: str, table: dict[str, Any]) -> dict[str, Any]:
    """One nested table of a run record (``"policy"``, ``"search"`` or ``"dynamics"``), such
    as a job's stored parameters, migrated as :func:`migrate_run_record` migrates it in a
    record."""
    return migrate_run_record({name: table})[name]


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


def run_record_with_defaults(found: dict[str, Any], episodes: int) -> dict[str, Any]:
    """A stored run record completed by :func:`migrate_run_record` and checked by a round
    trip through :class:`RunConfig`, so that older run folders can be resumed (an unreadable
    record is returned as it is, for the caller to report its differences; one that sets a
    removed option off its one value raises the ``ValueError`` naming it)."""
    without_removed_options(found)
    try:
        return {**found, **RunConfig.from_record(found, episodes).to_record(),
                "format": RUN_FORMAT}
    except (KeyError, TypeError, ValueError):
        return found  # compared as it is: the differences are reported
