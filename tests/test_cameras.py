"""The camera models (``harness.simulation.cameras``) against their definitions, on fresh seeds:
the default is the paper's camera as before; finite differences, frame losses and outliers
have the statistics their equations say; bad specs are refused clearly."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from harness import make_env
from harness.simulation.cameras import FRAME_VALID_KEY, Camera, canonical_camera
from harness.simulation.env import CONTROL_TIMESTEP, TaskConfig, observation_noise_std

DT = CONTROL_TIMESTEP
K = 3.0


def _episodes(camera: str, seed: int, episodes: int = 20, steps: int = 60):
    """Readings, latent states ``(R, T+1, 4)`` and frame flags ``(R, T+1)`` under random
    forces."""
    env = make_env(noise_factor=K, seed=seed, camera=camera, episode_steps=steps)
    rng = np.random.default_rng(seed)
    readings, latents, valid = [], [], []
    for _ in range(episodes):
        step = env.reset()
        z, x = [step.observation], [env.physics.latent_state()]
        for _ in range(steps):
            step = env.step(rng.uniform(-10, 10, size=1))
            z.append(step.observation)
            x.append(env.physics.latent_state())
        readings.append([o["noisy_state"] for o in z])
        valid.append([bool(o.get(FRAME_VALID_KEY, True)) for o in z])
        latents.append(x)
    return np.array(readings), np.array(latents), np.array(valid)


def _seed() -> int:
    return int(np.random.default_rng().integers(2**31))


def test_the_default_camera_is_the_papers_noise_stream_unchanged():
    """``z_t = x_t + s n_t`` with ``n_t`` the task's noise stream (the second child of the
    seed), as before the cameras existed; an explicit ``"gaussian"`` is the same camera."""
    seed = _seed()
    Z, X, valid = _episodes("gaussian", seed, episodes=2, steps=10)
    default, _, _ = _episodes(TaskConfig().camera, seed, episodes=2, steps=10)
    np.testing.assert_array_equal(Z, default)
    noise = np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[1])
    expected = X + observation_noise_std(K) * noise.standard_normal(X.shape)
    np.testing.assert_array_equal(Z, expected)
    assert valid.all()
    assert FRAME_VALID_KEY not in make_env(camera="gaussian").observation_spec()


def test_finite_difference_velocities_have_the_noise_their_definition_gives():
    seed = _seed()
    Z, X, _ = _episodes("finite-difference", seed)
    s_p = observation_noise_std(K)[:2]
    # the definition, exactly: velocities are differences of consecutive noisy positions
    np.testing.assert_allclose(Z[:, 1:, 2:], np.diff(Z[:, :, :2], axis=1) / DT, rtol=1e-12,
                               atol=1e-12)
    position_noise = Z[..., :2] - X[..., :2]
    velocity_noise = Z[:, 1:, 2:] - np.diff(X[:, :, :2], axis=1) / DT  # (R, T, 2)
    n = velocity_noise.shape[0] * velocity_noise.shape[1]
    for i in range(2):
        e_p, e_v = position_noise[:, 1:, i].ravel(), velocity_noise[..., i]
        variance = np.var(e_v)
        expected = 2 * s_p[i] ** 2 / DT**2
        assert abs(variance / expected - 1) < 4 * np.sqrt(2 / n), (i, variance, expected)
        lag_one = stats.pearsonr(e_v[:, 1:].ravel(), e_v[:, :-1].ravel()).statistic
        assert abs(lag_one + 0.5) < 4 / np.sqrt(n), (i, lag_one)
        with_position = stats.pearsonr(e_p, e_v.ravel()).statistic
        assert abs(with_position - np.sqrt(0.5)) < 4 / np.sqrt(n), (i, with_position)
    np.testing.assert_allclose(np.std(position_noise, axis=(0, 1)), s_p, rtol=0.15)


@pytest.mark.parametrize("probability", [0.2, 0.6])
def test_dropout_loses_frames_at_its_rate_and_marks_them(probability):
    seed = _seed()
    Z, X, valid = _episodes(f"dropout:{probability}", seed)
    assert valid[:, 0].all()  # the first frame of an episode always arrives
    lost = ~valid[:, 1:]
    n = lost.size
    assert abs(lost.mean() - probability) < 4 * np.sqrt(probability * (1 - probability) / n)
    for r, t in zip(*np.nonzero(~valid), strict=True):  # a lost frame repeats the last one
        np.testing.assert_array_equal(Z[r, t], Z[r, t - 1])
    delivered = Z[valid] - X[valid]
    assert np.all(np.isfinite(Z)) and not np.any(np.all(Z == 0, axis=-1))
    # 4 standard errors of a sample sd (``sd / sqrt(2 n)``); a fixed 0.1 failed 1 run in 150
    # at P = 0.6, where about 500 frames are delivered (3.3 standard errors)
    np.testing.assert_allclose(np.std(delivered, axis=0), observation_noise_std(K),
                               rtol=4 / np.sqrt(2 * len(delivered)))
    assert make_env(camera=f"dropout:{probability}").observation_spec()[FRAME_VALID_KEY].shape \
        == ()


def test_outliers_make_the_noise_the_stated_scale_mixture():
    probability, scale = 0.1, 8.0
    seed = _seed()
    Z, X, _ = _episodes(f"outliers:{probability}:{scale}", seed)
    standardised = ((Z - X) / observation_noise_std(K)).ravel()
    n = standardised.size
    # the mixture's variance and its tail beyond 4 standard deviations
    variance = (1 - probability) + probability * scale**2
    assert abs(np.var(standardised) / variance - 1) < 0.15
    tail = (1 - probability) * 2 * stats.norm.sf(4) + probability * 2 * stats.norm.sf(4 / scale)
    observed = np.mean(np.abs(standardised) > 4)
    assert abs(observed - tail) < 4 * np.sqrt(tail * (1 - tail) / n), (observed, tail)
    gaussian, _, _ = _episodes("gaussian", seed)
    assert np.mean(np.abs((gaussian - X) / observation_noise_std(K)) > 4) < tail / 5


def test_camera_specs_round_trip_and_bad_ones_are_refused():
    for spec in ("gaussian", "finite-difference", "dropout:0.25", "outliers:0.05:10"):
        assert Camera.parse(spec).spec == spec == canonical_camera(spec)
    assert TaskConfig(camera="dropout:0.20").camera == "dropout:0.2"
    for spec, match in (("dropout:1.5", r"P must lie in \[0, 1\]"),
                        ("dropout:-0.1", r"P must lie in \[0, 1\]"),
                        ("outliers:0.1:0.5", "S must be >= 1"),
                        ("fisheye", "unknown camera 'fisheye'; cameras: gaussian"),
                        ("dropout", "must be written dropout:P"),
                        ("outliers:0.1", "must be written outliers:P:S"),
                        ("dropout:lots", "'lots' is not a number"),
                        ("dropout:nan", "not finite")):
        with pytest.raises(ValueError, match=match):
            Camera.parse(spec)
    with pytest.raises(ValueError, match="unknown camera"):
        make_env(camera="pinhole")


def test_runs_take_the_camera_one_that_loses_frames_included(tmp_path):
    import json

    from harness.cli import main
    from harness.records.logs import read_episode
    from harness.runs.learn import RunConfig
    from harness.runs.simulate import SimulationConfig

    assert RunConfig(algorithm="pilco", camera="outliers:0.10:5").task.camera == \
        "outliers:0.1:5"
    before_cameras = {key: value for key, value in RunConfig(algorithm="pilco").to_record()
                      .items() if key != "camera"}
    assert RunConfig.from_record(before_cameras, episodes=1).camera == "gaussian"
    lossy = RunConfig(algorithm="pilco", camera="dropout:0.20")
    assert lossy.camera == lossy.task.camera == "dropout:0.2"
    assert RunConfig.from_record(lossy.to_record(), episodes=1).camera == "dropout:0.2"
    with pytest.raises(ValueError, match="unknown camera"):
        RunConfig(algorithm="pilco", camera="pinhole")
    assert "camera" not in SimulationConfig(episodes=1, noise_factor=3.0, seed=0).record("")
    out = tmp_path / "fd"
    assert main(["simulate", "--episodes", "1", "--steps", "5", "--camera",
                 "finite-difference", "--out", str(out), "--no-progress"]) == 0
    assert json.loads((out / "config.json").read_text())["camera"] == "finite-difference"
    episode = read_episode(out / "episode_0000.mcap")
    np.testing.assert_allclose(episode.observation[1:, 2:],
                               np.diff(episode.observation[:, :2], axis=0) / DT, atol=1e-9)
    assert main(["run", "--algorithm", "pilco", "--camera", "pinhole", "--out",
                 str(tmp_path / "pinhole"), "--no-progress"]) == 2
    assert not (tmp_path / "pinhole").exists()


def test_a_simulated_camera_that_loses_frames_logs_them_as_lost(tmp_path):
    """``fpilco simulate --camera dropout:P``: every log marks each frame delivered or lost
    (format 3), the same flags as the simulation's, and a lost frame repeats the reading
    before it."""
    from harness.cli import main
    from harness.records.logs import read_episodes
    from harness.runs.simulate import SimulationConfig, run_random_episodes

    out = tmp_path / "lost"
    assert main(["simulate", "--episodes", "3", "--steps", "30", "--camera", "dropout:0.3",
                 "--seed", "4", "--out", str(out), "--no-progress"]) == 0
    episodes = read_episodes(out)
    config = SimulationConfig(episodes=3, noise_factor=3.0, seed=4, steps=30,
                              camera="dropout:0.3")
    for episode in episodes:
        simulated = run_random_episodes(config, [episode.episode_index])
        np.testing.assert_array_equal(episode.frame_valid, simulated.frame_valid[0])
        np.testing.assert_array_equal(episode.observation, simulated.observation[0])
        lost = np.flatnonzero(~episode.frame_valid)
        assert episode.frame_valid[0] and lost.size
        np.testing.assert_array_equal(episode.observation[lost], episode.observation[lost - 1])
    lost_fraction = np.mean([~e.frame_valid[1:] for e in episodes])
    assert 0.15 < lost_fraction < 0.45  # 90 frames that can be lost at P = 0.3: sd 0.05
