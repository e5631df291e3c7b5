"""Named learner configurations and configuration files of ``fpilco run``.

A run's configuration is built in layers, each overriding the one before:

1. the defaults of :class:`~harness.runs.config.RunConfig` and its parts;
2. a preset of :data:`PRESETS` (``--preset NAME``);
3. a configuration file (``--config FILE``): TOML, or JSON such as the ``config.json`` a run
   folder holds, so a finished run's configuration loads back to the same configuration;
4. the options given on the command line.

Each layer is a partial record: the keys of :meth:`RunConfig.to_record`, nested for the
policy (``[policy]``), its search (``[search]``) and the dynamics (``[dynamics]``). A key that
no configuration has is refused with the list of valid ones, so a misspelt option never
silently falls back to its default.

The presets (the default is :data:`DEFAULT_PRESET`, ``learning``: the learner the learning
benchmark measured to learn; the dataclass defaults of ``RunConfig`` stay the paper's
formulation, so configuration records of older versions keep their meaning):

* ``paper``: the paper's formulation (McAllister & Rasmussen 2017, section 5): the cost the
  policy search minimises is the task's (``l = 0.2 m``, ``sigma_c = 0.25 m``), the dynamics GP
  sees the raw angle, the Direct method learns the camera noise with the dynamics.
* ``learning``: the options under which the learners learn the swing-up at ``k = 3``
  (ablation in ``docs/findings.md``): the authors' cost geometry (``l = 0.5 m``, their
  cartpole code), the Direct method's signal-to-noise cap at 100, a model periodic in the
  angle, and the camera noise estimated from the observations' kinematics
  (:mod:`algorithms.core.noise_estimate`) and held in the fit.
* ``tuned``: ``learning`` with the camera noise *given* (a calibrated camera) and one more
  Direct fit per episode (the configuration of the earlier learning benchmark).
* ``smoke``: tiny sizes (seconds per episode), for tests and trying the pipeline.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

from harness.runs.config import RunConfig, without_removed_options

_LEARNER_OPTIONS: dict[str, Any] = {
    "policy_cost_pole_length": 0.5, "policy_cost_width": 0.25,
    "dynamics": {"snr_limit": 100.0, "angle_inputs": "periodic", "obs_noise": "estimated"},
}
PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "learning": _LEARNER_OPTIONS,
    "tuned": {**_LEARNER_OPTIONS,
              "dynamics": {**_LEARNER_OPTIONS["dynamics"], "obs_noise": "known", "restarts": 1}},
    "smoke": {"episode_steps": 20, "evaluation_executions": 10, "policy": {"num_basis": 10},
              "search": {"max_iterations": 10},
              "dynamics": {"num_inducing": 12, "iterations": 10, "warm_iterations": 5,
                           "ar_iterations": 20, "fresh_fits": 1}},
}
DEFAULT_PRESET = "learning"
# Keys of a run folder's config.json that describe the run rather than configure it.
_BOOKKEEPING_KEYS = frozenset({"created", "format", "kind", "problem", "versions"})


def read_config_file(path: str | Path) -> dict[str, Any]:
    """The partial record in a ``.toml`` or ``.json`` file (bookkeeping keys of a run
    folder's ``config.json`` dropped, and the options of older versions that run format 2
    removed: :func:`~harness.runs.config.without_removed_options`). Raises ``ValueError`` for
    another suffix, bad syntax or a removed option off its one value, ``FileNotFoundError``
    for a missing file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no configuration file {path}")
    try:
        if path.suffix == ".toml":
            record = tomllib.loads(path.read_text())
        elif path.suffix == ".json":
            record = json.loads(path.read_text())
        else:
            raise ValueError(f"a configuration file is .toml or .json, got {path.name}")
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"{path}: {error}") from error
    if not isinstance(record, dict):
        raise ValueError(f"{path}: a configuration is a table of keys, got {type(record)}")
    record = {key: value for key, value in record.items() if key not in _BOOKKEEPING_KEYS}
    try:
        return without_removed_options(record)
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from error


def merge(base: dict[str, Any], layer: dict[str, Any], where: str = "") -> dict[str, Any]:
    """``base`` with the keys of ``layer`` replaced, recursively into nested tables; a key of
    ``layer`` that ``base`` lacks raises ``ValueError`` naming the valid keys."""
    merged = dict(base)
    for key, value in layer.items():
        if key not in base:
            valid = ", ".join(sorted(base))
            raise ValueError(f"unknown configuration key {where + key!r}; valid keys"
                             f"{' of ' + where.rstrip('.') if where else ''}: {valid}")
        if isinstance(base[key], dict):
            if not isinstance(value, dict):
                raise ValueError(f"configuration key {where + key!r} is a table of keys, "
                                 f"got {value!r}")
            merged[key] = merge(base[key], value, f"{where}{key}.")
        else:
            merged[key] = value
    return merged


def build_run_config(algorithm: str | None = None, preset: str = DEFAULT_PRESET,
                     config_file: str | Path | None = None,
                     overrides: dict[str, Any] | None = None, episodes: int = 10,
                     figures: bool = True) -> RunConfig:
    """The :class:`RunConfig` of ``preset``, then ``config_file``, then ``overrides`` (a
    partial record, e.g. from command-line options); ``algorithm`` overrides the file's.

    Raises ``ValueError`` for an unknown preset or key, a bad value, or no algorithm.
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; presets: {', '.join(PRESETS)}")
    layers = [PRESETS[preset]]
    if config_file is not None:
        layers.append(read_config_file(config_file))
    layers.append(dict(overrides or {}))
    if algorithm is not None:
        layers.append({"algorithm": algorithm})
    name = next((layer["algorithm"] for layer in reversed(layers) if "algorithm" in layer), None)
    if not isinstance(name, str) or not name:
        raise ValueError("no algorithm: give --algorithm or an 'algorithm' key in --config")
    record = RunConfig(algorithm=name).to_record()
    for layer in layers:
        record = merge(record, layer)
    try:
        return RunConfig.from_record(record, episodes=episodes, figures=figures)
    except TypeError as error:  # a value of the wrong kind where a table was expected
        raise ValueError(f"bad configuration: {error}") from error
