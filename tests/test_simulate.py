"""``simulate_random``: logs on disk, reproducibility, resuming, and the ``fpilco simulate`` CLI."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from fpilco_models import model_path

from harness.cli import main
from harness.records.episode import Episode
from harness.records.logs import partial_path_for, read_episode, read_episodes
from harness.runs.simulate import SimulationConfig, simulate_random
from harness.simulation.env import (
    OBSERVATION_KEY,
    cartpole_cost_np,
    make_env,
    observation_noise_std,
)

STEPS = 60  # control steps T per episode: T + 1 states, T actions
ARRAY_FIELDS = ("time_ns", "latent_state", "observation", "action", "cost")


def run(out_dir: Path, episodes: int = 3, noise_factor: float = 3.0, seed: int = 0,
        steps: int = STEPS) -> list[Path]:
    config = SimulationConfig(episodes=episodes, noise_factor=noise_factor, seed=seed,
                              steps=steps)
    return simulate_random(config, out_dir, progress=False)


def run_and_read(out_dir: Path, **arguments: float) -> list[Episode]:
    return [read_episode(path) for path in run(out_dir, **arguments)]


def assert_same_data(first: Episode, second: Episode) -> None:
    for name in ARRAY_FIELDS:
        np.testing.assert_array_equal(getattr(first, name), getattr(second, name), err_msg=name)


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, bytes]]:
    """Three episodes of seed 0 and the bytes of each file (tests copy, never modify, this)."""
    out_dir = tmp_path_factory.mktemp("reference")
    paths = run(out_dir)
    return out_dir, {path.name: path.read_bytes() for path in paths}


def test_writes_one_log_per_episode_and_the_config(
    reference_run: tuple[Path, dict[str, bytes]],
) -> None:
    out_dir, _ = reference_run
    names = sorted(path.name for path in out_dir.iterdir())
    assert names == ["config.json", "episode_0000.mcap", "episode_0001.mcap", "episode_0002.mcap"]

    config = json.loads((out_dir / "config.json").read_text())
    assert (config["seed"], config["noise_factor"], config["steps"], config["episodes"]) == (
        0, 3.0, STEPS, 3)
    assert {"fpilco", "mujoco", "dm-control"} <= set(config["versions"])
    assert config["created"]
    assert [seed["spawn_key"] for seed in config["episode_seeds"]] == [[0], [1], [2]]

    episodes = read_episodes(out_dir)
    assert [episode.episode_index for episode in episodes] == [0, 1, 2]
    for episode in episodes:
        assert (episode.num_steps, episode.num_states) == (STEPS, STEPS + 1)
        assert episode.time_ns.tolist() == [round(t * 1e9 / 30) for t in range(STEPS + 1)]
        assert episode.latent_state.shape == episode.observation.shape == (STEPS + 1, 4)
        assert episode.cost.shape == (STEPS + 1,)
        assert episode.action.shape == (STEPS, 1)
        assert episode.mjcf == model_path().read_text()
        assert json.loads(episode.metadata["seed"]) == 0
        np.testing.assert_array_equal(episode.cost, cartpole_cost_np(episode.latent_state))
        assert not episode.has_belief


def test_actions_are_a_new_uniform_force_each_step(
    reference_run: tuple[Path, dict[str, bytes]],
) -> None:
    actions = np.concatenate([episode.action[:, 0] for episode in read_episodes(reference_run[0])])
    assert np.all(np.abs(actions) <= 10.0)
    assert len(np.unique(actions)) == len(actions)
    # 180 draws of U[-10, 10]: both halves are used and the mean is near 0 (sd of mean 0.43 N).
    assert actions.min() < -8.0 and actions.max() > 8.0
    assert abs(actions.mean()) < 5 * 10.0 / np.sqrt(3 * len(actions))


def test_initial_states_and_noise_follow_the_paper(
    reference_run: tuple[Path, dict[str, bytes]],
) -> None:
    episodes = read_episodes(reference_run[0])
    initial = np.array([episode.latent_state[0] for episode in episodes])
    # x_0 ~ N([0, pi, 0, 0], 0.2^2 I): every component within 5 standard deviations.
    assert np.all(np.abs(initial - [0.0, np.pi, 0.0, 0.0]) < 5 * 0.2)
    residuals = np.concatenate([e.observation - e.latent_state for e in episodes])
    standardized = residuals / observation_noise_std(3.0)
    # 183 standard normal draws per component: sample sd within 5 standard errors of 1.
    standard_error = 1.0 / np.sqrt(2 * len(standardized))
    np.testing.assert_array_less(np.abs(standardized.std(axis=0) - 1.0), 5 * standard_error)


def test_same_seed_same_data_and_other_seed_other_data(
    tmp_path: Path, reference_run: tuple[Path, dict[str, bytes]]
) -> None:
    reference = read_episodes(reference_run[0])
    for first, second in zip(reference, run_and_read(tmp_path / "again"), strict=True):
        assert_same_data(first, second)
    other = run_and_read(tmp_path / "other", seed=1)
    for first, second in zip(reference, other, strict=True):
        assert not np.array_equal(first.latent_state, second.latent_state)
        assert not np.array_equal(first.action, second.action)


def test_an_episode_does_not_depend_on_how_many_ran(
    tmp_path: Path, reference_run: tuple[Path, dict[str, bytes]]
) -> None:
    reference = read_episodes(reference_run[0])
    single = run_and_read(tmp_path / "one", episodes=1)
    assert_same_data(single[0], reference[0])


def test_noise_does_not_change_the_latent_trajectory(
    tmp_path: Path, reference_run: tuple[Path, dict[str, bytes]]
) -> None:
    noisy = read_episodes(reference_run[0])
    clean = run_and_read(tmp_path / "clean", noise_factor=0.0)
    for noisy_episode, clean_episode in zip(noisy, clean, strict=True):
        np.testing.assert_array_equal(noisy_episode.latent_state, clean_episode.latent_state)
        np.testing.assert_array_equal(noisy_episode.action, clean_episode.action)
        np.testing.assert_array_equal(noisy_episode.cost, clean_episode.cost)
        np.testing.assert_array_equal(clean_episode.observation, clean_episode.latent_state)
        assert not np.array_equal(noisy_episode.observation, noisy_episode.latent_state)


def test_logged_costs_are_the_cost_of_x0_then_one_minus_the_env_rewards(
    reference_run: tuple[Path, dict[str, bytes]],
) -> None:
    """One timeline: cost[t] = c(x_t) for t = 0 .. T; the env's reward at the step reaching x_t
    is 1 - c(x_t). The env is rebuilt from the episode's seed and stepped with the logged
    actions, so its states, observations and rewards are those of the run."""
    config = SimulationConfig(episodes=3, noise_factor=3.0, seed=0, steps=STEPS)
    for episode in read_episodes(reference_run[0]):
        environment_seed, _ = config.episode_seed(episode.episode_index).spawn(2)
        env = make_env(noise_factor=3.0, seed=environment_seed, episode_steps=STEPS)
        timestep = env.reset()
        assert timestep.reward is None  # the reset reaches x_0 without a reward
        latent = [env.physics.latent_state()]
        observed = [timestep.observation[OBSERVATION_KEY]]
        rewards = []
        for action in episode.action:
            timestep = env.step(action)
            latent.append(env.physics.latent_state())
            observed.append(timestep.observation[OBSERVATION_KEY])
            rewards.append(timestep.reward)
        assert timestep.last() and len(rewards) == STEPS
        np.testing.assert_array_equal(np.array(latent), episode.latent_state)
        np.testing.assert_array_equal(np.array(observed), episode.observation)

        assert episode.cost[0] == cartpole_cost_np(episode.latent_state[0])
        np.testing.assert_allclose(episode.cost[1:], 1.0 - np.array(rewards), rtol=0, atol=1e-15)
        assert np.ptp(episode.cost) > 1e-3  # costs vary, so a shift by one step would show


def copy_run(reference_run: tuple[Path, dict[str, bytes]], out_dir: Path) -> None:
    source, contents = reference_run
    out_dir.mkdir()
    (out_dir / "config.json").write_bytes((source / "config.json").read_bytes())
    for name, content in contents.items():
        (out_dir / name).write_bytes(content)


def test_resume_recreates_a_deleted_episode_identically_and_keeps_the_others(
    tmp_path: Path, reference_run: tuple[Path, dict[str, bytes]]
) -> None:
    _, contents = reference_run
    out_dir = tmp_path / "resumed"
    copy_run(reference_run, out_dir)
    os.utime(out_dir / "episode_0000.mcap", ns=(1, 1))
    (out_dir / "episode_0001.mcap").unlink()
    partial_path_for(out_dir / "episode_0002.mcap").write_bytes(b"left by a killed run")

    paths = run(out_dir)

    assert [path.name for path in paths] == sorted(contents)
    assert {path.name: path.read_bytes() for path in paths} == contents
    assert (out_dir / "episode_0000.mcap").stat().st_mtime_ns == 1  # kept, not rewritten
    assert sorted(path.name for path in out_dir.iterdir()) == ["config.json", *sorted(contents)]


@pytest.mark.parametrize("damage", ["truncate", "empty", "flip_byte"])
def test_a_damaged_episode_is_simulated_again(
    tmp_path: Path, reference_run: tuple[Path, dict[str, bytes]], damage: str
) -> None:
    _, contents = reference_run
    out_dir = tmp_path / "damaged"
    copy_run(reference_run, out_dir)
    target = out_dir / "episode_0002.mcap"
    original = contents[target.name]
    if damage == "truncate":
        target.write_bytes(original[: len(original) // 2])
    elif damage == "empty":
        target.write_bytes(b"")
    else:
        corrupted = bytearray(original)
        corrupted[len(corrupted) // 3] ^= 0xFF
        target.write_bytes(bytes(corrupted))

    run(out_dir)

    assert target.read_bytes() == original
    assert_same_data(read_episode(target), read_episodes(reference_run[0])[2])


@pytest.mark.parametrize(
    "changes",
    [{"seed": 1}, {"noise_factor": 1.0}, {"steps": 30}, {"episodes": 4}],
)
def test_a_folder_of_another_configuration_is_refused(
    tmp_path: Path, reference_run: tuple[Path, dict[str, bytes]], changes: dict
) -> None:
    out_dir = tmp_path / "taken"
    copy_run(reference_run, out_dir)
    before = {path.name: path.read_bytes() for path in out_dir.iterdir()}
    with pytest.raises(ValueError, match="another configuration"):
        run(out_dir, **changes)
    assert {path.name: path.read_bytes() for path in out_dir.iterdir()} == before


def test_an_unreadable_config_is_refused(tmp_path: Path) -> None:
    (tmp_path / "config.json").write_text("{ not json")
    with pytest.raises(ValueError, match="not a readable fpilco run configuration"):
        run(tmp_path, episodes=1)


def test_a_log_of_another_run_is_refused(
    tmp_path: Path, reference_run: tuple[Path, dict[str, bytes]]
) -> None:
    other = run(tmp_path / "other", episodes=1, seed=5)
    out_dir = tmp_path / "mixed"
    copy_run(reference_run, out_dir)
    (out_dir / "episode_0000.mcap").write_bytes(other[0].read_bytes())
    with pytest.raises(ValueError, match="another run"):
        run(out_dir)


@pytest.mark.parametrize(
    "arguments",
    [
        {"episodes": 0},
        {"episodes": 1.5},
        {"noise_factor": -1.0},
        {"noise_factor": float("nan")},
        {"noise_factor": float("inf")},
        {"steps": 0},
        {"seed": -1},
    ],
)
def test_bad_arguments_are_refused_before_anything_is_written(
    tmp_path: Path, arguments: dict
) -> None:
    out_dir = tmp_path / "never"
    with pytest.raises(ValueError):
        run(out_dir, **{"episodes": 1, **arguments})
    assert not out_dir.exists()


def test_short_episodes_and_the_progress_bar(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    paths = simulate_random(SimulationConfig(episodes=2, noise_factor=3.0, seed=0, steps=5),
                            tmp_path, progress=True)
    assert [read_episode(path).num_steps for path in paths] == [5, 5]
    assert "simulate" in capsys.readouterr().err


def test_cli_simulate_writes_logs(tmp_path: Path, capsys: pytest.CaptureFixture,
                                  reference_run: tuple[Path, dict[str, bytes]]) -> None:
    out_dir = tmp_path / "cli"
    arguments = ["simulate", "--episodes", "2", "--noise", "3", "--seed", "0", "--out",
                 str(out_dir), "--no-progress"]
    assert main(arguments) == 0
    assert "wrote 2 episode log(s)" in capsys.readouterr().out
    episodes = read_episodes(out_dir)
    assert [episode.num_steps for episode in episodes] == [STEPS, STEPS]
    assert_same_data(episodes[1], read_episodes(reference_run[0])[1])

    assert main([*arguments[:6], "1", *arguments[7:]]) == 2
    assert "another configuration" in capsys.readouterr().err
