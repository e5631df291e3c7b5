"""The configuration of an experiment (``fpilco experiment``) and its versioning.

An experiment runs many learning runs that share one learner: an :class:`ExperimentConfig`
is that learner, a :class:`~harness.runs.config.RunConfig` (built by the same presets and
configuration files as ``fpilco run``, :mod:`harness.runs.presets`), and the
:class:`ExperimentSizes` only an experiment has (its episode counts and noise levels). Each
job's run is the learner with the job's method, camera noise, episodes and seed
(:meth:`ExperimentConfig.run_config`), so ``fpilco experiment --preset P`` and
``fpilco run --preset P`` learn with one configuration.

A configuration file for ``fpilco experiment --config FILE`` is one for ``fpilco run``
(TOML or JSON) with an optional ``[experiment]`` table of :class:`ExperimentSizes` keys; an
experiment folder's ``experiment.json`` is one too, so a folder's configuration loads back.
The method, seed and camera noise of each run are the experiment's to set (``[experiment]
noise_factor``, ``--seeds``), and a file that sets them is refused.

Versioning: an ``experiment.json`` carries ``format`` (:data:`EXPERIMENT_FORMAT`). Format 1
(no ``format`` key) held one flat ``sizes`` table; :func:`migrate_experiment_record` turns it
into the nested form the code of that version ran, so older folders still resume and report.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from algorithms.dynamics import DynamicsConfig
from algorithms.policy import PolicyConfig
from algorithms.policy_search import PolicySearchConfig
from algorithms.validation import integer
from harness.runs.config import RunConfig
from harness.runs.presets import PRESETS, build_run_config, merge, read_config_file

EXPERIMENT_FORMAT = 2
# Keys of a run record that each job sets: the method, its seed and its camera noise.
_PER_JOB_KEYS = ("algorithm", "seed", "noise_factor")
# The algorithm a template learner is built with (each job replaces it).
_TEMPLATE_ALGORITHM = "filtered-pilco"


def _non_negative_number(value: Any) -> bool:
    return (not isinstance(value, bool) and isinstance(value, int | float)
            and math.isfinite(value) and value >= 0)


@dataclass(frozen=True)
class ExperimentSizes:
    """What an experiment adds to its learner.

    Attributes:
        dataset_episodes: learning episodes of ``common-dataset``'s data set (paper: 10).
        rl_episodes: learning episodes of each ``full-rl`` run (paper: 15).
        sweep_episodes: learning episodes of each ``noise-sweep`` and ``learning-benchmark``
            run (10).
        noise_factor: the camera noise factor ``k`` of ``common-dataset`` and ``full-rl``
            (paper: 3).
        noise_levels: the factors of ``noise-sweep`` (paper: 1, 2, 4, 8, 16).
        dataset_dynamics_workers: processes fitting ``common-dataset``'s shared dynamics (the
            only job then running, so it may use every core).
    """

    dataset_episodes: int = 10
    rl_episodes: int = 15
    sweep_episodes: int = 10
    noise_factor: float = 3.0
    noise_levels: tuple[float, ...] = (1.0, 2.0, 4.0, 8.0, 16.0)
    dataset_dynamics_workers: int = 2

    def __post_init__(self) -> None:
        for name in ("dataset_episodes", "rl_episodes", "sweep_episodes",
                     "dataset_dynamics_workers"):
            object.__setattr__(self, name, integer(f"experiment {name}", getattr(self, name), 1))
        levels = self.noise_levels
        if isinstance(levels, str) or not hasattr(levels, "__iter__"):
            raise ValueError(f"experiment noise_levels must be a list of numbers, got {levels!r}")
        levels = tuple(levels)
        factors = (self.noise_factor, *levels)
        if not levels or not all(_non_negative_number(k) for k in factors):
            raise ValueError(f"experiment noise_factor and noise_levels must be finite numbers "
                             f">= 0 (and at least one level), got {self.noise_factor!r}, "
                             f"{self.noise_levels!r}")
        object.__setattr__(self, "noise_factor", float(self.noise_factor))
        object.__setattr__(self, "noise_levels", tuple(float(k) for k in levels))


# The sizes of each preset: the paper's, and a pipeline test of about a minute.
EXPERIMENT_SIZES = {
    "paper": ExperimentSizes(),
    "smoke": ExperimentSizes(dataset_episodes=2, rl_episodes=2, sweep_episodes=1,
                             noise_levels=(1.0, 16.0), dataset_dynamics_workers=1),
}


@dataclass(frozen=True)
class ExperimentConfig:
    """An experiment's learner and sizes (module docstring).

    Attributes:
        learner: the :class:`RunConfig` every job starts from (its algorithm, seed and camera
            noise are replaced per job).
        sizes: :class:`ExperimentSizes`.
    """

    learner: RunConfig = field(default_factory=lambda: RunConfig(_TEMPLATE_ALGORITHM))
    sizes: ExperimentSizes = field(default_factory=ExperimentSizes)

    def run_config(self, algorithm: str, noise_factor: float, episodes: int, seed: int
                   ) -> RunConfig:
        """The learner running ``algorithm`` at ``noise_factor`` for ``episodes``, ``seed``."""
        return replace(self.learner, algorithm=algorithm, noise_factor=float(noise_factor),
                       episodes=episodes, seed=seed, figures=True)

    def to_record(self) -> dict[str, Any]:
        learner = {key: value for key, value in self.learner.to_record().items()
                   if key not in _PER_JOB_KEYS}
        return json.loads(json.dumps({"learner": learner, "sizes": asdict(self.sizes)}))

    @classmethod
    def from_record(cls, record: dict[str, Any]) -> ExperimentConfig:
        """Inverse of :meth:`to_record` (``ValueError`` for bad content)."""
        try:
            sizes = ExperimentSizes(**record["sizes"])
            learner = RunConfig.from_record(
                {**record["learner"], "algorithm": _TEMPLATE_ALGORITHM, "seed": 0,
                 "noise_factor": sizes.noise_factor}, episodes=1)
        except (KeyError, TypeError) as error:
            raise ValueError(f"unreadable experiment configuration ({error!r})") from error
        return cls(learner, sizes)


def build_experiment_config(preset: str, config_file: str | Path | None = None
                            ) -> ExperimentConfig:
    """The :class:`ExperimentConfig` of ``preset`` (a preset of ``fpilco run``: its learner;
    the ``smoke`` sizes for ``smoke``, the paper's otherwise), then ``config_file``.

    Raises ``ValueError`` for an unknown preset or key, a bad value, or a file that sets
    what each job sets (the method, seed or camera noise of a run).
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; presets: {', '.join(PRESETS)}")
    sizes = EXPERIMENT_SIZES["smoke" if preset == "smoke" else "paper"]
    if config_file is None:
        learner = build_run_config(_TEMPLATE_ALGORITHM, preset=preset)
        return ExperimentConfig(replace(learner, noise_factor=sizes.noise_factor), sizes)
    learner_layer, sizes_layer = _experiment_layers(read_config_file(config_file), config_file)
    try:
        sizes = ExperimentSizes(**merge(asdict(sizes), sizes_layer, "experiment."))
    except TypeError as error:
        raise ValueError(f"{config_file}: bad [experiment] table ({error})") from error
    learner = build_run_config(_TEMPLATE_ALGORITHM, preset=preset,
                               overrides={**learner_layer, "noise_factor": sizes.noise_factor})
    return ExperimentConfig(learner, sizes)


def _experiment_layers(record: dict[str, Any], path) -> tuple[dict, dict]:
    """The learner's and the sizes' partial records of a configuration file: a run
    configuration with an ``[experiment]`` table, or an ``experiment.json``."""
    if record.get("kind") == "fpilco.experiment" or "learner" in record:
        record = migrate_experiment_record(record)
        learner, sizes = dict(record.get("learner", {})), dict(record.get("sizes", {}))
    else:
        learner = dict(record)
        sizes = learner.pop("experiment", {})
        if not isinstance(sizes, dict):
            raise ValueError(f"{path}: [experiment] is a table of keys, got {sizes!r}")
    for key in ("name", "preset", "seeds", "plugins", "format"):
        learner.pop(key, None)
    given = [key for key in _PER_JOB_KEYS if key in learner]
    if given:
        raise ValueError(f"{path} sets {', '.join(given)}: each job of an experiment sets its "
                         "own method, seed and camera noise (use [experiment] noise_factor or "
                         "noise_levels, and --seeds)")
    return learner, sizes


def migrate_experiment_record(record: dict[str, Any]) -> dict[str, Any]:
    """An ``experiment.json`` record in the current format (module docstring); a record
    that cannot be read is returned unchanged, for the caller to refuse with its reason."""
    if not isinstance(record, dict):
        return record
    try:
        if record.get("format", 1) == 1 and isinstance(record.get("sizes"), dict) \
                and "learner" not in record:
            config = _config_of_flat_sizes(record["sizes"])
        else:
            config = ExperimentConfig.from_record(record)
    except (TypeError, ValueError):
        return record
    return {**record, **config.to_record(), "format": EXPERIMENT_FORMAT}


# The flat sizes of format 1, with the values that version used for fields it lacked.
_FLAT_SIZES_V1 = {
    "episode_steps": 60, "num_basis": 100, "num_inducing": 50, "policy_iterations": 300,
    "dynamics_iterations": 150, "warm_dynamics_iterations": 75, "ar_iterations": 300,
    "fresh_fits": 7, "evaluation_executions": 100, "dataset_episodes": 10, "rl_episodes": 15,
    "sweep_episodes": 10, "noise_factor": 3.0, "noise_levels": (1.0, 2.0, 4.0, 8.0, 16.0),
    "dataset_dynamics_workers": 2, "policy_cost_width": None, "policy_cost_pole_length": None,
    "dynamics_restarts": 0, "dynamics_snr_limit": 2000.0, "angle_inputs": "raw",
    "obs_noise": "learnt",
}


def _config_of_flat_sizes(flat: dict[str, Any]) -> ExperimentConfig:
    """The learner and sizes that format 1's flat ``sizes`` ran (its ``Sizes.run_config``)."""
    unknown = set(flat) - set(_FLAT_SIZES_V1)
    if unknown:
        raise ValueError(f"unknown sizes {sorted(unknown)}")
    v = {**_FLAT_SIZES_V1, **flat}
    sizes = ExperimentSizes(**{f.name: v[f.name] for f in fields(ExperimentSizes)})
    dynamics = DynamicsConfig(
        num_inducing=v["num_inducing"], iterations=v["dynamics_iterations"],
        warm_iterations=v["warm_dynamics_iterations"], ar_iterations=v["ar_iterations"],
        fresh_fits=v["fresh_fits"], restarts=v["dynamics_restarts"],
        snr_limit=v["dynamics_snr_limit"], angle_inputs=v["angle_inputs"],
        obs_noise=v["obs_noise"])
    learner = RunConfig(
        algorithm=_TEMPLATE_ALGORITHM, noise_factor=sizes.noise_factor,
        evaluation_executions=v["evaluation_executions"], episode_steps=v["episode_steps"],
        policy=PolicyConfig(num_basis=v["num_basis"]),
        search=PolicySearchConfig(max_iterations=v["policy_iterations"]), dynamics=dynamics,
        policy_cost_width=v["policy_cost_width"],
        policy_cost_pole_length=v["policy_cost_pole_length"])
    return ExperimentConfig(learner, sizes)
