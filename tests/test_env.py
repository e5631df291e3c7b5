"""The noisy cartpole environment: episode length, noise, seeding, reward and input checks."""

from __future__ import annotations

import math

import dm_env
import numpy as np
import pytest

from harness.bench.env import bench_env
from harness.simulation.env import (
    OBSERVATION_KEY,
    NoisyCartpoleTask,
    TaskConfig,
    cartpole_cost_np,
    make_env,
    observation_noise_std,
)
from harness.simulation.episodes import make_environments, step_time_ns

PAPER_NOISE_STD = np.array([0.03, 0.03, 0.9, 0.9])  # k = 3, dt = 1/30 (paper section 5)
STANDARD_ERRORS = 5.0  # bound on estimates: 5 standard errors (two-sided p ~ 6e-7 each)


def run_episodes(env, actions: np.ndarray, episodes: int = 1) -> dict[str, np.ndarray]:
    """Observations, latent states, rewards and times of ``episodes`` episodes.

    Returns ``observation``/``latent`` ``(E, T + 1, 4)``, ``reward`` ``(E, T)``, ``time`` (E, T+1).
    """
    observations, latents, rewards, times = [], [], [], []
    for _ in range(episodes):
        step = env.reset()
        episode_obs, episode_latent, episode_time = [step.observation[OBSERVATION_KEY]], [], []
        episode_latent.append(env.physics.latent_state())
        episode_time.append(env.physics.time())
        episode_reward = []
        for action in actions:
            step = env.step(np.array([action]))
            episode_obs.append(step.observation[OBSERVATION_KEY])
            episode_latent.append(env.physics.latent_state())
            episode_time.append(env.physics.time())
            episode_reward.append(step.reward)
        observations.append(episode_obs)
        latents.append(episode_latent)
        rewards.append(episode_reward)
        times.append(episode_time)
    return {
        "observation": np.array(observations),
        "latent": np.array(latents),
        "reward": np.array(rewards),
        "time": np.array(times),
    }


def fixed_actions(seed: int = 11, steps: int = 60) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-10.0, 10.0, steps)


def assert_std_matches(samples: np.ndarray, expected_std: np.ndarray) -> None:
    """Sample mean 0 and std ``expected_std`` of ``samples`` (n, 4), within 5 standard errors.

    Standard error of a Gaussian sample std: ``sigma / sqrt(2 (n - 1))``; of the mean:
    ``sigma / sqrt(n)``.
    """
    count = len(samples)
    measured_std = samples.std(axis=0, ddof=1)
    std_error = expected_std / math.sqrt(2 * (count - 1))
    assert np.all(np.abs(measured_std - expected_std) < STANDARD_ERRORS * std_error), (
        measured_std,
        expected_std,
    )
    mean_error = expected_std / math.sqrt(count)
    assert np.all(np.abs(samples.mean(axis=0)) < STANDARD_ERRORS * mean_error), samples.mean(0)


def test_episode_has_exactly_60_steps_after_a_reset_at_time_zero() -> None:
    env = make_env()
    for _ in range(3):  # the environment resets itself after LAST
        step = env.reset()
        assert step.step_type == dm_env.StepType.FIRST
        assert env.physics.time() == 0.0
        assert env.task.steps_taken == 0
        count = 0
        while not step.last():
            step = env.step(np.array([1.0]))
            count += 1
            assert step.step_type in (dm_env.StepType.MID, dm_env.StepType.LAST)
        assert count == 60
        assert step.discount == 1.0  # a time limit, not a failure
        assert env.physics.time() == pytest.approx(2.0, abs=1e-12)
    assert env.step(np.array([0.0])).first()


@pytest.mark.parametrize("episode_steps", [1, 7, 125])
def test_episode_steps_override_is_exact(episode_steps: int) -> None:
    # dm_control's float time limit would give 126 steps for 125 ((125/30) / (10/300) > 125).
    env = make_env(episode_steps=episode_steps)
    step, count = env.reset(), 0
    while not step.last():
        step, count = env.step(0.0), count + 1
    assert count == episode_steps


def test_first_observation_is_the_initial_state() -> None:
    env = make_env(noise_factor=0.0, seed=5)
    step = env.reset()
    np.testing.assert_array_equal(step.observation[OBSERVATION_KEY], env.physics.latent_state())
    assert step.reward is None


def test_observation_holds_only_the_noisy_state() -> None:
    env = make_env()
    observation = env.reset().observation
    assert list(observation) == [OBSERVATION_KEY]
    assert observation[OBSERVATION_KEY].shape == (4,)
    assert observation[OBSERVATION_KEY].dtype == np.float64
    spec = env.observation_spec()[OBSERVATION_KEY]
    assert list(env.observation_spec()) == [OBSERVATION_KEY]
    spec.validate(observation[OBSERVATION_KEY])


def test_noise_std_and_covariance_are_the_papers() -> None:
    np.testing.assert_allclose(observation_noise_std(3.0), PAPER_NOISE_STD, rtol=1e-14)
    np.testing.assert_allclose(observation_noise_std(1.0, dt=0.1), [0.01, 0.01, 0.1, 0.1])
    np.testing.assert_array_equal(observation_noise_std(0.0), np.zeros(4))
    task = make_env(noise_factor=3.0).task
    np.testing.assert_allclose(task.observation_noise_std, PAPER_NOISE_STD, rtol=1e-14)
    np.testing.assert_allclose(task.observation_noise_cov, np.diag(PAPER_NOISE_STD**2), rtol=1e-14)


def test_measured_noise_at_a_fixed_state_matches_sigma_eps() -> None:
    env = make_env(noise_factor=3.0, seed=1)
    env.reset()
    state = env.physics.latent_state()
    residuals = np.array(
        [env.task.get_observation(env.physics)[OBSERVATION_KEY] - state for _ in range(20000)]
    )
    assert_std_matches(residuals, PAPER_NOISE_STD)
    # Independent components: every correlation within 5 standard errors (1 / sqrt(n)) of 0.
    correlation = np.corrcoef(residuals, rowvar=False)
    off_diagonal = correlation[~np.eye(4, dtype=bool)]
    assert np.all(np.abs(off_diagonal) < STANDARD_ERRORS / math.sqrt(len(residuals)))


@pytest.mark.parametrize("noise_factor", [1.0, 3.0])
def test_measured_noise_along_episodes_matches_sigma_eps(noise_factor: float) -> None:
    env = make_env(noise_factor=noise_factor, seed=2)
    data = run_episodes(env, fixed_actions(), episodes=40)
    residuals = (data["observation"] - data["latent"]).reshape(-1, 4)
    assert_std_matches(residuals, observation_noise_std(noise_factor))


def test_no_noise_gives_the_latent_state() -> None:
    data = run_episodes(make_env(noise_factor=0.0, seed=3), fixed_actions())
    np.testing.assert_array_equal(data["observation"], data["latent"])


def test_initial_states_follow_the_papers_distribution() -> None:
    env = make_env(seed=4)
    initial_states = []
    for _ in range(4000):
        env.reset()
        initial_states.append(env.physics.latent_state())
    initial_states = np.array(initial_states)
    assert_std_matches(initial_states - np.array([0.0, math.pi, 0.0, 0.0]), np.full(4, 0.2))


def test_initial_std_override_is_per_component() -> None:
    env = make_env(seed=4, initial_std=(0.0, 0.1, 0.0, 0.3), initial_mean=(1.0, 0.0, 0.0, 0.0))
    initial_states = []
    for _ in range(2000):
        env.reset()
        initial_states.append(env.physics.latent_state())
    initial_states = np.array(initial_states)
    np.testing.assert_array_equal(initial_states[:, [0, 2]], [[1.0, 0.0]] * 2000)
    assert_std_matches(initial_states[:, [1, 3]], np.array([0.1, 0.3]))


def test_same_seed_same_data_and_different_seeds_differ() -> None:
    actions = fixed_actions()
    first = run_episodes(make_env(seed=7), actions, episodes=3)
    again = run_episodes(make_env(seed=7), actions, episodes=3)
    other = run_episodes(make_env(seed=8), actions, episodes=3)
    for key in ("observation", "latent", "reward", "time"):
        np.testing.assert_array_equal(first[key], again[key])
    assert not np.any(first["latent"][:, 0] == other["latent"][:, 0])
    assert not np.any(first["observation"] == other["observation"])


def test_seed_sequence_seeds_are_reproducible_and_not_mutated() -> None:
    actions = fixed_actions(steps=10)
    seed = np.random.SeedSequence(1234)
    first = run_episodes(make_env(seed=seed), actions, episodes=2)
    again = run_episodes(make_env(seed=seed), actions, episodes=2)  # same object, reused
    assert seed.n_children_spawned == 0
    np.testing.assert_array_equal(first["observation"], again["observation"])
    as_int = run_episodes(make_env(seed=1234), actions, episodes=2)
    np.testing.assert_array_equal(first["observation"], as_int["observation"])
    child = np.random.SeedSequence(1234).spawn(1)[0]
    spawned = run_episodes(make_env(seed=child), actions, episodes=2)
    assert not np.any(spawned["latent"][:, 0] == first["latent"][:, 0])


def test_noise_factor_never_changes_the_latent_trajectory() -> None:
    actions = fixed_actions()
    runs = {
        k: run_episodes(make_env(noise_factor=k, seed=9), actions, episodes=3) for k in (0, 1, 3)
    }
    for k in (1, 3):
        np.testing.assert_array_equal(runs[k]["latent"], runs[0]["latent"])
        np.testing.assert_array_equal(runs[k]["reward"], runs[0]["reward"])
    # Same standard normals, scaled by k: the k = 3 noise is exactly three times the k = 1 noise.
    noise_1 = runs[1]["observation"] - runs[1]["latent"]
    noise_3 = runs[3]["observation"] - runs[3]["latent"]
    np.testing.assert_allclose(noise_3, 3.0 * noise_1, rtol=1e-9, atol=1e-12)


def test_observation_spec_consumes_no_noise() -> None:
    actions = fixed_actions(steps=20)
    plain = run_episodes(make_env(seed=10), actions)
    env = make_env(seed=10)
    for _ in range(5):
        env.observation_spec()
    observations = [env.reset().observation[OBSERVATION_KEY]]
    env.observation_spec()
    env.action_spec()
    for action in actions:
        observations.append(env.step(np.array([action])).observation[OBSERVATION_KEY])
        env.observation_spec()
    np.testing.assert_array_equal(np.array(observations), plain["observation"][0])


def test_reward_is_one_minus_the_cost_of_the_latent_state() -> None:
    data = run_episodes(make_env(seed=12), fixed_actions(), episodes=2)
    expected = 1.0 - cartpole_cost_np(data["latent"][:, 1:])
    np.testing.assert_array_equal(data["reward"], expected)
    assert np.all((data["reward"] >= 0.0) & (data["reward"] <= 1.0))


def test_costs_of_all_states_are_c_x0_then_one_minus_the_rewards() -> None:
    """The project's timeline: T + 1 costs c(x_0) .. c(x_T); the reset has no reward and the
    step reaching x_t rewards 1 - c(x_t)."""
    data = run_episodes(make_env(seed=12, episode_steps=20), fixed_actions(steps=20))
    costs = cartpole_cost_np(data["latent"][0])
    assert costs.shape == (21,) and data["reward"].shape == (1, 20)
    np.testing.assert_allclose(1.0 - data["reward"][0], costs[1:], rtol=0, atol=1e-15)
    assert not np.allclose(1.0 - data["reward"][0], costs[:-1], rtol=0, atol=1e-6)


def test_environments_made_together_match_make_env() -> None:
    """make_environments shares one compiled model; each environment is still make_env's for
    its seed, and they do not disturb each other when stepped in turn."""
    task = TaskConfig(noise_factor=3.0, episode_steps=15)
    seeds = [np.random.SeedSequence(21), 5]
    environments = make_environments(task, seeds)
    assert environments[0].physics.model.ptr is environments[1].physics.model.ptr
    actions = fixed_actions(steps=15)
    together = [[env.reset().observation[OBSERVATION_KEY]] for env in environments]
    for action in actions:
        for env, observations in zip(environments, together, strict=True):
            observations.append(env.step(np.array([action])).observation[OBSERVATION_KEY])
    for seed, observations in zip(seeds, together, strict=True):
        alone = run_episodes(make_env(noise_factor=3.0, seed=seed, episode_steps=15), actions)
        np.testing.assert_array_equal(np.array(observations), alone["observation"][0])


def test_step_times_are_the_control_period_in_nanoseconds() -> None:
    assert [step_time_ns(t) for t in (0, 1, 2, 3, 60)] == [
        0, 33_333_333, 66_666_667, 100_000_000, 2_000_000_000]
    env = make_env()
    env.reset()
    for t in range(1, 4):
        env.step(0.0)
        assert step_time_ns(t) == round(env.physics.time() * 1e9)


def test_cost_values() -> None:
    l, sigma_c = 0.2, 0.25
    assert cartpole_cost_np(np.array([0.0, 0.0, 5.0, -3.0])) == 0.0  # tip at the goal
    hanging = cartpole_cost_np(np.array([0.0, math.pi, 0.0, 0.0]))
    assert hanging == pytest.approx(1.0 - math.exp(-((2 * l) ** 2) / (2 * sigma_c**2)), rel=1e-14)
    shifted = cartpole_cost_np(np.array([0.3, 0.0, 0.0, 0.0]))  # d = 0.3 along the rail
    assert shifted == pytest.approx(1.0 - math.exp(-(0.3**2) / (2 * sigma_c**2)), rel=1e-14)
    states = np.random.default_rng(0).normal(size=(3, 5, 4))
    costs = cartpole_cost_np(states, l=0.3, sigma_c=0.5)
    assert costs.shape == (3, 5)
    np.testing.assert_allclose(costs[1, 2], cartpole_cost_np(states[1, 2], l=0.3, sigma_c=0.5))
    with pytest.raises(ValueError, match=r"\(\.\.\., 4\)"):
        cartpole_cost_np(np.zeros(3))


def test_scalar_and_vector_actions_are_accepted() -> None:
    scalar = make_env(seed=13)
    vector = make_env(seed=13)
    scalar.reset()
    vector.reset()
    for action in (2.5, np.float32(-1.0), 4):
        np.testing.assert_array_equal(
            scalar.step(action).observation[OBSERVATION_KEY],
            vector.step(np.array([float(action)])).observation[OBSERVATION_KEY],
        )
    scalar.step(np.array(3.0))
    scalar.step([3.0])


@pytest.mark.parametrize(
    ("action", "message"),
    [
        (np.array([np.nan]), "finite"),
        (np.array([np.inf]), "finite"),
        (-np.inf, "finite"),
        (np.array([1.0, 2.0]), "shape"),
        (np.zeros((1, 1)), "shape"),
        (np.zeros(0), "shape"),
        ("push", "action"),
        (None, "action"),
    ],
)
def test_bad_actions_raise(action: object, message: str) -> None:
    env = make_env()
    env.reset()
    with pytest.raises(ValueError, match=message):
        env.step(action)


@pytest.mark.parametrize("noise_factor", [-1.0, -1e-9, math.nan, math.inf, -math.inf, "3"])
def test_bad_noise_factor_raises(noise_factor: object) -> None:
    with pytest.raises(ValueError, match="noise_factor"):
        make_env(noise_factor=noise_factor)
    with pytest.raises(ValueError, match="noise_factor"):
        observation_noise_std(noise_factor)


def test_unknown_override_names_itself_and_the_valid_ones() -> None:
    with pytest.raises(ValueError, match="pole_lenght") as error:
        make_env(pole_lenght=0.3)
    for valid in ("episode_steps", "initial_std", "pole_length", "cost_width", "force_limit"):
        assert valid in str(error.value)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ({"initial_std": -0.1}, "initial_std"),
        ({"initial_std": math.nan}, "initial_std"),
        ({"initial_std": (0.2, 0.2)}, "initial_std"),
        ({"initial_std": (0.2, -0.2, 0.2, 0.2)}, "initial_std"),
        ({"initial_mean": (0.0, math.pi, 0.0)}, "initial_mean"),
        ({"initial_mean": (0.0, math.inf, 0.0, 0.0)}, "initial_mean"),
        ({"episode_steps": 0}, "episode_steps"),
        ({"episode_steps": 2.5}, "episode_steps"),
        ({"episode_steps": True}, "episode_steps"),
        ({"pole_length": 0.0}, "pole_length"),
        ({"cost_width": -1.0}, "cost_width"),
        ({"force_limit": math.inf}, "force_limit"),
    ],
)
def test_bad_overrides_raise(override: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        make_env(**override)


@pytest.mark.parametrize("seed", [-1, 1.5, "0", True, None])
def test_bad_seed_raises(seed: object) -> None:
    with pytest.raises(ValueError, match="seed"):
        make_env(seed=seed)


def test_bad_latent_state_raises() -> None:
    env = make_env()
    env.reset()
    with pytest.raises(ValueError, match="shape"):
        env.physics.set_latent_state(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        env.physics.set_latent_state(np.array([0.0, np.nan, 0.0, 0.0]))


def test_task_config_is_frozen_and_defaults_are_the_papers() -> None:
    config = TaskConfig()
    assert (config.noise_factor, config.episode_steps) == (3.0, 60)
    assert config.initial_mean == (0.0, math.pi, 0.0, 0.0)
    np.testing.assert_array_equal(config.initial_std_vector, np.full(4, 0.2))
    assert (config.pole_length, config.cost_width, config.force_limit) == (0.2, 0.25, 10.0)
    with pytest.raises(AttributeError):
        config.noise_factor = 1.0  # type: ignore[misc]
    assert isinstance(make_env().task, NoisyCartpoleTask)


def test_bench_env_reports_plain_positive_numbers() -> None:
    figures = bench_env(steps=150)
    assert figures["steps_measured"] == 150
    for key in ("mujoco_control_steps_per_s", "dm_control_env_steps_per_s"):
        assert type(figures[key]) is float and figures[key] > 0.0
