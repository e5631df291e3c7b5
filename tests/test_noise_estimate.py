"""The kinematic camera-noise estimate (``algorithms.core.noise_estimate``) and the Direct fit
that holds it (``DynamicsConfig(obs_noise="estimated")``).

Checked against its definition on fresh random inputs: the likelihood against scipy's dense
multivariate normal, the estimate against known noise levels on exact kinematics and on the
simulated cartpole, with a naive estimator as the negative control.
"""

from dataclasses import replace

import numpy as np
import pytest
import scipy.optimize
import scipy.stats

from algorithms.core.noise_estimate import (
    kinematic_noise_std,
    residual_nll,
    trapezoid_residuals,
    variance_floors,
)
from algorithms.dynamics import DynamicsConfig, FitStart, TrajectoryData, learn_dynamics
from algorithms.problem import CONTROL_TIMESTEP, POSITION_VELOCITY_PAIRS, ControlProblem
from harness.simulation.env import observation_noise_std

DT = CONTROL_TIMESTEP


def _constant_acceleration_paths(rng, R, T, dt):
    """``(R, T+1, 2)`` exact position/velocity paths with a new acceleration each step (the
    trapezoid residual of the latent path is then exactly zero)."""
    a = rng.uniform(-15, 15, size=(R, T))
    v0 = rng.normal(size=(R, 1))
    v = np.concatenate([v0, v0 + np.cumsum(a * dt, axis=1)], axis=1)
    p = np.concatenate([np.zeros((R, 1)),
                        np.cumsum(0.5 * dt * (v[:, 1:] + v[:, :-1]), axis=1)], axis=1)
    return np.stack([p, v], axis=2)


def _residual_cov(log_std: np.ndarray, T: int) -> np.ndarray:
    """``(T, T)`` covariance of ``T`` consecutive trapezoid residuals of one trajectory for the
    camera noise ``exp(log_std) = [s_p, s_v]``, written out from its MA(1) definition: lag 0
    ``2 s_p^2 + dt^2 s_v^2 / 2``, lag 1 ``-s_p^2 + dt^2 s_v^2 / 4``, 0 beyond."""
    sp2, sv2 = np.exp(2 * np.asarray(log_std))
    g0, g1 = 2 * sp2 + 0.5 * DT**2 * sv2, -sp2 + 0.25 * DT**2 * sv2
    return np.diag(np.full(T, g0)) + np.diag(np.full(T - 1, g1), 1) \
        + np.diag(np.full(T - 1, g1), -1)


def test_residual_likelihood_equals_the_dense_gaussian_up_to_a_constant():
    rng = np.random.default_rng()
    T, R = 9, 3
    r = rng.normal(size=(R, T)) * 0.05
    for _ in range(3):
        log_std = np.log(rng.uniform([0.005, 0.1], [0.1, 2.0]))
        C = _residual_cov(log_std, T)
        dense = -scipy.stats.multivariate_normal(np.zeros(T), C).logpdf(r).sum()
        constant = 0.5 * R * T * np.log(2 * np.pi)
        assert residual_nll(log_std, r, DT) + constant == pytest.approx(dense, rel=1e-10)


def test_recovers_known_noise_on_exact_kinematics_and_a_naive_estimate_does_not():
    """Fresh noise levels on paths whose latent trapezoid residual is zero: the estimate is
    within 4 standard errors; a variance estimate that ignores the residuals' correlation in
    time is not."""
    rng = np.random.default_rng()
    R, T = 40, 60
    for _ in range(2):
        position_std = rng.uniform(0.01, 0.05)  # a camera's ratio: velocity ~ position / dt
        truth = np.array([position_std, position_std / DT * rng.uniform(0.7, 1.4)])
        X = _constant_acceleration_paths(rng, R, T, DT)
        Z = X + truth * rng.normal(size=X.shape)
        est = kinematic_noise_std(Z, DT, [(0, 1)])
        # Spread of the ML estimate at n = 2400 residuals over these levels (30 draws each):
        # at most 2.2 % (position) and 3.5 % (velocity); the tolerances are 4 of them.
        assert abs(est[0] / truth[0] - 1) < 0.09 and abs(est[1] / truth[1] - 1) < 0.14, \
            (est, truth)
        # Negative control: without the lag-one moment, E[r^2] put on the velocity alone.
        r = trapezoid_residuals(Z, DT, 0, 1)
        naive = np.sqrt(np.mean(r * r) / (0.5 * DT**2))
        assert abs(naive / truth[1] - 1) > 0.3


@pytest.mark.parametrize("noise_factor", [1.0, 3.0])
def test_recovers_the_cartpole_camera_noise_from_random_episodes(noise_factor):
    from harness.runs.simulate import random_policy_trajectories

    seed = int(np.random.default_rng().integers(2**31))
    Z, _, X = random_policy_trajectories(12, steps=60, noise_factor=noise_factor, seed=seed)
    truth = observation_noise_std(noise_factor)
    est = kinematic_noise_std(Z, DT, POSITION_VELOCITY_PAIRS)
    # Spread (sd) of est / truth over 12 episodes, measured over 300 seeds at k = 3 and 200 at
    # k = 1 (alike): 3.5, 3.7, 5.7 and 5.7 %; the tolerances are 4 of them. (An earlier
    # calibration on 12 seeds put the angle's at 2.2 %, and its 0.09 failed 1 seed in 60.)
    error = np.abs(est / truth - 1)
    assert np.all(error < [0.14, 0.15, 0.23, 0.23]), (seed, est, truth)
    # The dynamics alone: the random actions' jerk leaves a trapezoid error that reads as noise,
    # over 300 seeds median 9.7e-5, 5.8e-4, 0.013 and 0.078 rad/s, largest 2.6e-4, 1.5e-3, 0.019
    # and 0.108; the bounds are 1.4 x those largest (the spread is skewed right). The earlier
    # bound, 0.1 x the k = 3 noise (0.09 rad/s for thetadot), was the 87th percentile and failed
    # 13 % of runs. In quadrature the thetadot part biases the k = 1 estimate by about 3 %.
    latent = kinematic_noise_std(X, DT, POSITION_VELOCITY_PAIRS)
    assert np.all(latent < [3.6e-4, 2.1e-3, 0.027, 0.151]), (seed, latent)


def test_an_estimate_never_falls_below_its_floor_on_very_little_data():
    """One 15-step episode (a case found in a test run): the likelihood's maximum for the
    thetadot noise lies at about 7e-8 rad/s, which a Direct fit holding it takes for a
    noise-free sensor (its SNR barrier starts at 1e162); the estimate stops at the floor, and a
    fit from it starts at an ordinary loss."""
    from harness.runs.simulate import random_policy_trajectories

    Z, U, _ = random_policy_trajectories(1, steps=15, noise_factor=3.0, seed=3)
    est = kinematic_noise_std(Z, DT, POSITION_VELOCITY_PAIRS)
    floor = np.sqrt(variance_floors(trapezoid_residuals(Z, DT, 1, 3), DT)[1])
    assert est[3] == floor  # clipped: the unconstrained maximum is far below it
    unconstrained = scipy.optimize.minimize(
        residual_nll, np.log([est[1], floor]), args=(trapezoid_residuals(Z, DT, 1, 3), DT),
        method="Nelder-Mead").x
    assert np.exp(unconstrained[1]) < 1e-2 * floor
    for position, velocity in POSITION_VELOCITY_PAIRS:
        floors = np.sqrt(variance_floors(trapezoid_residuals(Z, DT, position, velocity), DT))
        assert est[position] >= floors[0] and est[velocity] >= floors[1]
    config = DynamicsConfig(num_inducing=10, iterations=2, ar_iterations=10,
                            obs_noise="estimated", snr_limit=100.0, angle_inputs="periodic")
    fit = learn_dynamics(TrajectoryData(Z, U), ControlProblem(horizon=15), config)
    assert np.isfinite(fit.report["initial_loss"]) and fit.report["initial_loss"] < 1e6


def test_residuals_do_not_span_two_trajectories():
    Z = np.zeros((2, 4, 2))
    Z[1, :, 0] += 100.0  # a jump of position between the trajectories, none within one
    assert np.all(trapezoid_residuals(Z, DT, 0, 1) == 0.0)


def test_bad_input_gets_a_clear_error():
    Z = np.zeros((2, 5, 4))
    with pytest.raises(ValueError, match="each of the 4 state variables once"):
        kinematic_noise_std(Z, DT, [(0, 2)])
    with pytest.raises(ValueError, match="T >= 2"):
        kinematic_noise_std(np.zeros((2, 2, 4)), DT, POSITION_VELOCITY_PAIRS)
    with pytest.raises(ValueError, match="dt"):
        kinematic_noise_std(Z, 0.0, POSITION_VELOCITY_PAIRS)
    Z[0, 1, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        kinematic_noise_std(Z, DT, POSITION_VELOCITY_PAIRS)


def test_the_direct_fit_holds_the_estimate_of_all_data_so_far():
    from harness.runs.simulate import random_policy_trajectories

    Z, U, _ = random_policy_trajectories(3, steps=12, noise_factor=3.0, seed=7)
    problem = ControlProblem(horizon=12)
    config = DynamicsConfig(num_inducing=8, iterations=10, warm_iterations=2, ar_iterations=10,
                            fresh_fits=1, obs_noise="estimated")
    first = learn_dynamics(TrajectoryData(Z[:2], U[:2]), problem, config, FitStart(seed=3))
    fit = learn_dynamics(TrajectoryData(Z, U), problem, config,
                         FitStart(first, seed=4, fit_index=1))
    for one, data in ((first, Z[:2]), (fit, Z)):
        expected = kinematic_noise_std(data, problem.dt, POSITION_VELOCITY_PAIRS)
        np.testing.assert_allclose(one.report["obs_noise_std"], expected, rtol=1e-12)
        assert one.report["obs_noise"] == "estimated"
    learnt = learn_dynamics(TrajectoryData(Z, U), problem, replace(config, obs_noise="learnt"),
                            FitStart(seed=3))
    assert not np.allclose(learnt.report["obs_noise_std"], fit.report["obs_noise_std"],
                           rtol=0.05)  # negative control: the learnt fit moves it
    with pytest.raises(ValueError, match="obs_noise must be one of"):
        DynamicsConfig(obs_noise="guessed")
    with pytest.raises(ValueError, match="do not learn one"):
        DynamicsConfig(method="fitc", obs_noise="estimated")


def _dropout_episodes(seed: int, probability: float = 0.3, episodes: int = 12):
    """Random-force episodes at k = 3 through the ``dropout:P`` camera: Z ``(R, 61, 4)``, the
    flags ``(R, 61)``, the latent states."""
    from harness.runs.simulate import SimulationConfig, run_random_episodes

    config = SimulationConfig(episodes=episodes, noise_factor=3.0, seed=seed, steps=60,
                              camera=f"dropout:{probability}")
    runs = run_random_episodes(config, range(episodes))
    return runs.observation, runs.frame_valid, runs.latent_state


def test_the_likelihood_of_the_delivered_residuals_is_their_dense_gaussian_marginal():
    """Residuals of delivered frames only: the banded likelihood of the kept series equals the
    dense Gaussian marginal of the kept entries of each row (the submatrix of the full
    tridiagonal covariance), and all-delivered flags give the plain likelihood."""
    from algorithms.core.noise_estimate import delivered_residuals

    rng = np.random.default_rng()
    R, T = 3, 12
    Z = rng.normal(size=(R, T + 1, 2)) * [0.03, 0.9]
    valid = rng.random((R, T + 1)) > 0.3
    valid[:, :4] = True  # at least one run of kept residuals
    r_full = trapezoid_residuals(Z, DT, 0, 1)
    r, linked = delivered_residuals(Z, DT, 0, 1, valid)
    kept = valid[:, 1:] & valid[:, :-1]
    np.testing.assert_array_equal(r, r_full[kept])
    for _ in range(3):
        log_std = np.log(rng.uniform([0.005, 0.1], [0.1, 2.0]))
        C = _residual_cov(log_std, T)
        dense = -sum(scipy.stats.multivariate_normal(np.zeros(k.sum()), C[np.ix_(k, k)])
                     .logpdf(row[k]) for row, k in zip(r_full, kept, strict=True))
        constant = 0.5 * r.size * np.log(2 * np.pi)
        assert residual_nll(log_std, r, DT, linked) + constant == pytest.approx(dense, rel=1e-10)
        every = delivered_residuals(Z, DT, 0, 1, np.ones_like(valid))
        assert residual_nll(log_std, *every[:1], DT, every[1]) == pytest.approx(
            residual_nll(log_std, r_full, DT), rel=1e-12)


def test_recovers_the_cartpole_camera_noise_through_a_camera_that_loses_frames():
    """k = 3, each frame lost with probability 0.3 (the camera holds the last reading): with
    the flags the estimate recovers the camera noise and does not depend on the readings at
    lost frames; all-delivered flags give the estimate without flags. Negative control: the
    estimate that takes the held readings for frames is far off."""
    seed = int(np.random.default_rng().integers(2**31))
    Z, valid, _ = _dropout_episodes(seed)
    truth = observation_noise_std(3.0)
    est = kinematic_noise_std(Z, DT, POSITION_VELOCITY_PAIRS, valid)
    # Spread (sd) of est / truth over 12 episodes at P = 0.3, measured over 300 seeds: 5.9,
    # 6.0, 11.6 and 10.7 % (the velocities' twice that without losses: only about 0.7^3 of the
    # lag-one pairs, which tell the velocity noise from the position noise, remain); the
    # tolerances are 4 of them, as without lost frames (largest error seen: 0.44, cart velocity).
    error = np.abs(est / truth - 1)
    assert np.all(error < [0.24, 0.24, 0.47, 0.43]), (seed, est, truth)
    garbage = Z.copy()
    garbage[~valid] = np.random.default_rng(seed).normal(size=garbage[~valid].shape) * 100.0
    np.testing.assert_array_equal(
        kinematic_noise_std(garbage, DT, POSITION_VELOCITY_PAIRS, valid), est)
    # The all-delivered series has the plain likelihood up to the order of summation; the
    # optimiser then ends within its tolerance (xatol 1e-6 in log std) of the plain estimate.
    plain = kinematic_noise_std(Z, DT, POSITION_VELOCITY_PAIRS)
    np.testing.assert_allclose(
        kinematic_noise_std(Z, DT, POSITION_VELOCITY_PAIRS, np.ones_like(valid)), plain,
        rtol=1e-5)
    # Without flags, over 100 seeds: the angle's noise 3.5 times the truth on average, the
    # largest error of an estimate never below 1.5.
    assert np.max(np.abs(plain / truth - 1)) > 1.0, (seed, plain, truth)


def test_flags_that_do_not_fit_get_a_clear_error():
    Z = np.zeros((2, 5, 4))
    with pytest.raises(ValueError, match="bool array"):
        kinematic_noise_std(Z, DT, POSITION_VELOCITY_PAIRS, np.ones((2, 4), bool))
    with pytest.raises(ValueError, match="bool array"):
        kinematic_noise_std(Z, DT, POSITION_VELOCITY_PAIRS, np.ones((2, 5)))
    alternate = np.ones((2, 5), bool)
    alternate[:, 2] = False  # no three delivered frames in a row
    with pytest.raises(ValueError, match="no 3 consecutive delivered frames"):
        kinematic_noise_std(Z, DT, POSITION_VELOCITY_PAIRS, alternate)
