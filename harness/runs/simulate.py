"""``fpilco simulate``: a random policy on the noisy cartpole, logged as one MCAP file per episode.

Policy: at every control step a new force ``u_t ~ U[-10, 10]`` N, held for the step by the
zero-order hold of the environment.

What a log holds (see :mod:`harness.records.logs`): for ``t = 0 .. steps`` the simulated time
``round(t * 1e9 / 30)`` ns, the latent state ``x_t``, the observation ``z_t`` and the cost
``c(x_t)``, and for ``t < steps`` the force applied from ``t`` to ``t+1``: whole transitions,
the final state included.

Seeding: the run seed ``s`` determines everything. Episode ``i`` uses
``SeedSequence(s, spawn_key=(i,))`` (the same as ``SeedSequence(s).spawn(n)[i]`` for any
``n > i``), so its data do not depend on how many episodes ran before it. That sequence spawns
two children: the first seeds the environment (which spawns its own initial-state and
observation-noise streams), the second the random actions. The noise is drawn from its own
stream, so the noise factor never changes the latent trajectory of a seed.

Resuming: ``config.json`` is written first (atomically). Run again with the same arguments and
every complete, valid episode file of this configuration is kept and skipped, and missing,
truncated or corrupt ones are simulated again, giving the same file content as an uninterrupted
run (``created`` is taken from the existing ``config.json``); partial files left by a killed run
are removed. A folder holding another configuration, or a log of another run, raises
``ValueError`` instead of mixing runs.
"""

from __future__ import annotations

import math
import numbers
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from algorithms.problem import CONTROL_RATE_HZ
from algorithms.validation import integer
from harness.records.files import (
    differences,
    identity,
    load_or_create_config,
    software_versions,
)
from harness.records.logs import (
    LogFormatError,
    encode_metadata,
    partial_path_for,
    read_episode,
    write_episode,
)
from harness.simulation.cameras import canonical_camera
from harness.simulation.env import TaskConfig, cartpole_mjcf
from harness.simulation.episodes import Executions, UniformRandomController, run_executions

CONFIG_KIND = "fpilco.simulate_random"
CONFIG_FORMAT_VERSION = 2
ACTION_LIMIT_NEWTON = 10.0
POLICY = "uniform_random_zero_order_hold"


def episode_file_name(episode_index: int) -> str:
    """``episode_0003.mcap`` for episode 3."""
    return f"episode_{episode_index:04d}.mcap"


@dataclass(frozen=True)
class SimulationConfig:
    """What a random-policy run is: the same config always gives the same data.

    Attributes:
        episodes: number of episodes, >= 1.
        noise_factor: camera noise factor ``k``, finite and >= 0.
        seed: run seed, an int >= 0.
        steps: control steps per episode, >= 1.
        camera: the observation model's spec (``harness.simulation.cameras``); the logs of
            a camera that loses frames mark each frame delivered or lost (format 3).
    """

    episodes: int
    noise_factor: float
    seed: int
    steps: int = 60
    camera: str = "gaussian"

    def __post_init__(self) -> None:
        for name, minimum in (("episodes", 1), ("seed", 0), ("steps", 1)):
            object.__setattr__(self, name, integer(name, getattr(self, name), minimum))
        noise = self.noise_factor
        if isinstance(noise, bool) or not isinstance(noise, numbers.Real):
            raise ValueError(f"noise_factor must be a number, got {noise!r}")
        if not math.isfinite(noise) or noise < 0:
            raise ValueError(f"noise_factor must be a finite number >= 0, got {noise}")
        object.__setattr__(self, "noise_factor", float(noise))
        object.__setattr__(self, "camera", canonical_camera(self.camera))

    @property
    def task(self) -> TaskConfig:
        return TaskConfig(noise_factor=self.noise_factor, episode_steps=self.steps,
                          camera=self.camera)

    def episode_seed(self, episode_index: int) -> np.random.SeedSequence:
        """The seed of episode ``episode_index``: ``SeedSequence(seed, spawn_key=(i,))``."""
        return np.random.SeedSequence(self.seed, spawn_key=(episode_index,))

    def record(self, created: str) -> dict[str, Any]:
        """The JSON-able run configuration written to ``config.json`` and into every log
        (``camera`` only when it is not the paper's, so folders written before cameras
        existed keep their identity)."""
        camera = {} if self.camera == "gaussian" else {"camera": self.camera}
        return {**camera,
            "kind": CONFIG_KIND,
            "format_version": CONFIG_FORMAT_VERSION,
            "policy": POLICY,
            "action_low_newton": -ACTION_LIMIT_NEWTON,
            "action_high_newton": ACTION_LIMIT_NEWTON,
            "control_rate_hz": CONTROL_RATE_HZ,
            "episodes": self.episodes,
            "noise_factor": self.noise_factor,
            "seed": self.seed,
            "steps": self.steps,
            "seeding": "episode i: SeedSequence(seed, spawn_key=(i,)).spawn(2) -> "
            "(environment seed, action seed)",
            "episode_seeds": [
                {"entropy": self.seed, "spawn_key": [index]} for index in range(self.episodes)
            ],
            "episode_files": [episode_file_name(index) for index in range(self.episodes)],
            "versions": software_versions(),
            "created": created,
        }


def _load_or_create_run_record(config: SimulationConfig, out_dir: Path) -> dict[str, Any]:
    """The run's configuration record: the existing ``config.json`` if it matches, else a new one
    (see :func:`harness.records.files.load_or_create_config`)."""
    record = config.record(created="")
    del record["kind"], record["created"]
    return load_or_create_config(out_dir, record, CONFIG_KIND)


def _episode_config(
    run_record: dict[str, Any], config: SimulationConfig, index: int
) -> dict[str, Any]:
    return {**run_record, "episode_seed": {"entropy": config.seed, "spawn_key": [index]}}


def _is_complete_episode(
    path: Path, episode_config: dict[str, Any], config: SimulationConfig, index: int
) -> bool:
    """True for a valid log of this episode of this run, False for a missing or damaged file.

    Raises:
        ValueError: the file is a valid log of another run or another episode.
    """
    if not path.exists():
        return False
    try:
        episode = read_episode(path)
    except LogFormatError:
        return False
    expected = identity(encode_metadata(episode_config))
    changed = differences(identity(episode.metadata), expected)
    if changed or episode.episode_index != index or episode.num_steps != config.steps:
        raise ValueError(
            f"{path} is a log of another run or episode; use a new folder. Differences: "
            + "; ".join(changed or [f"episode {episode.episode_index}, "
                                        f"{episode.num_steps} steps"])
        )
    return True


def run_random_episodes(config: SimulationConfig, indices: Sequence[int]) -> Executions:
    """Episodes ``indices`` of ``config`` under the random policy, stepped together (no logs).

    Episode ``i``'s environment and actions are seeded from ``config.episode_seed(i)`` alone.
    """
    environment_seeds, action_seeds = zip(*(config.episode_seed(i).spawn(2) for i in indices),
                                          strict=True)
    task = config.task
    return run_executions(UniformRandomController(ACTION_LIMIT_NEWTON, action_seeds), task,
                          environment_seeds)


def random_policy_trajectories(
    episodes: int, steps: int = 60, noise_factor: float = 3.0, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """In-memory random-policy data for learning dynamics (same seeding as ``simulate_random``).

    Returns:
        ``Z (R, T+1, 4)`` observations, ``U (R, T, 1)`` actions, ``X (R, T+1, 4)`` latent
        states (for evaluation only), ``R = episodes``, ``T = steps``.
    """
    config = SimulationConfig(episodes=episodes, noise_factor=noise_factor, seed=seed,
                              steps=steps)
    runs = run_random_episodes(config, range(episodes))
    return runs.observation, runs.action, runs.latent_state


def simulate_episode(config: SimulationConfig, episode_config: dict[str, Any], index: int,
                     path: Path) -> Path:
    """Simulate episode ``index`` of ``config`` under the random policy and log it at ``path``."""
    task = config.task
    episode = run_random_episodes(config, [index]).episode(
        0, episode_index=index, metadata=episode_config,
        mjcf=cartpole_mjcf(task.pole_length, task.force_limit, task.pole_mass))
    return write_episode(path, episode)


@contextmanager
def _progress_bar(enabled: bool, total: int) -> Iterator[Any]:
    """Yields ``advance()``: one call per finished episode (a rich bar on stderr if enabled)."""
    progress = Progress(
        TextColumn("[bold]simulate[/bold]"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("episodes"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=Console(file=sys.stderr),
        disable=not enabled,
    )
    with progress:
        task = progress.add_task("episodes", total=total)
        yield lambda: progress.advance(task)


def simulate_random(config: SimulationConfig, out_dir: Path | str,
                    progress: bool = True) -> list[Path]:
    """Run the random policy for ``config.episodes`` episodes and write their logs into
    ``out_dir`` (a rich progress bar on stderr when ``progress``).

    Writes ``out_dir/config.json`` and ``out_dir/episode_0000.mcap`` ... (one per episode);
    complete episode files of the same configuration are kept (see the module docstring).
    ``SimulationConfig`` validates the run's arguments when it is built, so bad arguments are
    refused before anything is written.

    Returns:
        The paths of all ``config.episodes`` log files, in episode order.

    Raises:
        ValueError: ``out_dir`` is not a folder, or holds another configuration's run.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"{out_dir} exists and is not a folder")
    run_record = _load_or_create_run_record(config, out_dir)
    paths = []
    with _progress_bar(progress, config.episodes) as advance:
        for index in range(config.episodes):
            path = out_dir / episode_file_name(index)
            episode_config = _episode_config(run_record, config, index)
            partial_path_for(path).unlink(missing_ok=True)  # left by a killed run
            if not _is_complete_episode(path, episode_config, config, index):
                simulate_episode(config, episode_config, index, path)
            paths.append(path)
            advance()
    return paths

