"""The process-noise calibration by open-loop predictions (algorithms/core/calibration.py) on
a linear-Gaussian plant, where the moment-matched predictions are exact: at the true process
noise the normalised errors have mean 1, and the calibration recovers that noise."""

import jax.numpy as jnp
import numpy as np
import pytest

from algorithms.core.calibration import (
    CalibrationConfig,
    Episodes,
    calibrated_process_noise,
    mean_position_errors,
)
from algorithms.core.gp import GPModel

DT = 0.05
A = np.array([[1, 0, DT, 0], [0, 1, 0, DT], [0, 0, 0.98, 0], [0, 0, 0, 0.97]])
B = np.array([[0.0], [0.0], [DT], [2 * DT]])
PAIRS = ((0, 2), (1, 3))
TRUE_S = np.array([0.05, 0.1])
SEPS = np.diag(np.array([0.01, 0.01, 0.3, 0.3]) ** 2)
M0, S0 = np.zeros(4), 0.01 * np.eye(4)


def _linear_model() -> GPModel:
    """A GP whose kernel part vanishes: its moments are the linear map ``[A B]`` exactly."""
    rng = np.random.default_rng(0)
    return GPModel(inputs=jnp.asarray(rng.normal(size=(3, 5))), beta=jnp.zeros((4, 3)),
                   variance_matrix=jnp.zeros((4, 3, 3)), lengthscales=jnp.ones((4, 5)),
                   signal_var=jnp.full(4, 1e-14), noise_var=jnp.full(4, 1e-6),
                   phi=jnp.asarray(np.hstack([A, B])), b=jnp.zeros(4))


def _data(seed: int, trajectories: int = 40, steps: int = 60):
    rng = np.random.default_rng(seed)
    U = rng.uniform(-1, 1, size=(trajectories, steps, 1))
    X = np.zeros((trajectories, steps + 1, 4))
    X[:, 0] = rng.multivariate_normal(M0, S0, size=trajectories)
    for t in range(steps):
        noise = np.zeros((trajectories, 4))
        noise[:, 2:] = rng.normal(size=(trajectories, 2)) * TRUE_S
        X[:, t + 1] = X[:, t] @ A.T + U[:, t] @ B.T + noise
    Z = X + rng.normal(size=X.shape) * np.sqrt(np.diag(SEPS))
    return Episodes(Z, U, M0, S0)


def _true_sw() -> np.ndarray:
    return np.diag([0.0, 0.0, *TRUE_S**2])


def test_the_errors_at_the_true_process_noise_have_mean_one():
    episodes = _data(seed=11)
    errors = mean_position_errors(_linear_model(), SEPS, _true_sw(), episodes, PAIRS,
                                  CalibrationConfig())
    np.testing.assert_allclose(errors, 1.0, atol=0.12)
    overconfident = mean_position_errors(_linear_model(), SEPS, 1e-10 * np.eye(4), episodes,
                                         PAIRS, CalibrationConfig())
    assert np.all(overconfident > 1.5)


def test_calibration_recovers_the_velocities_process_noise():
    episodes = _data(seed=12)
    Sw, added = calibrated_process_noise(_linear_model(), SEPS, 1e-10 * np.eye(4), episodes,
                                         PAIRS)
    np.testing.assert_allclose(added, TRUE_S, rtol=0.15)
    np.testing.assert_allclose(np.sqrt(np.diag(Sw))[2:], added, rtol=1e-3)
    np.testing.assert_allclose(np.diag(Sw)[:2], 1e-10)
    after = mean_position_errors(_linear_model(), SEPS, Sw, episodes, PAIRS,
                                 CalibrationConfig())
    np.testing.assert_allclose(after, 1.0, atol=1e-3)


def test_a_model_noisy_enough_is_left_as_it_is():
    episodes = _data(seed=13)
    noisy = 4.0 * _true_sw() + 1e-10 * np.eye(4)
    Sw, added = calibrated_process_noise(_linear_model(), SEPS, noisy, episodes, PAIRS)
    assert np.all(added == 0.0)
    np.testing.assert_array_equal(Sw, noisy)


def test_lost_frames_are_left_out_and_bad_sizes_refused():
    episodes = _data(seed=14, trajectories=6)
    Z, U = episodes.observations, episodes.actions
    valid = np.ones(Z.shape[:2], bool)
    valid[:, 7] = False
    corrupted = Z.copy()
    corrupted[:, 7] = 1e3  # a lost frame's reading must not count
    config = CalibrationConfig()

    def errors(observations, actions, flags):
        return mean_position_errors(_linear_model(), SEPS, _true_sw(),
                                    Episodes(observations, actions, M0, S0, flags), PAIRS,
                                    config)

    np.testing.assert_allclose(errors(corrupted, U, valid), errors(Z, U, valid), rtol=1e-12)
    with pytest.raises(ValueError, match="too short"):
        errors(Z[:, :8], U[:, :7], None)
    with pytest.raises(ValueError, match="bracket"):
        CalibrationConfig(bracket=(1.0, 0.5))
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="horizon must be an integer"):
            CalibrationConfig(horizon=bad)
