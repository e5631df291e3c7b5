"""Options of the Direct fit: ``DynamicsConfig.restarts`` (extra fresh fits per episode, the
lowest loss kept), ``DynamicsConfig.snr_limit`` (the cap on signal-to-noise ratios) and
``DynamicsConfig.obs_noise`` (a known camera noise, held)."""

from dataclasses import replace

import numpy as np
import pytest

from algorithms.core.direct_config import DirectConfig
from algorithms.dynamics import DynamicsConfig, FitStart, TrajectoryData, learn_dynamics
from algorithms.problem import ControlProblem

SMALL = DynamicsConfig(num_inducing=8, iterations=4, warm_iterations=2, ar_iterations=10,
                       fresh_fits=1)


@pytest.fixture(scope="module")
def data():
    from harness.runs.simulate import random_policy_trajectories

    Z, U, _ = random_policy_trajectories(3, steps=12, noise_factor=3.0, seed=7)
    return Z, U


def test_restarts_keep_the_fit_with_the_lowest_loss_and_the_first_is_the_plain_fit(data):
    Z, U = data
    problem = ControlProblem(horizon=12)
    plain = learn_dynamics(TrajectoryData(Z, U), problem, SMALL, FitStart(seed=3))
    fit = learn_dynamics(TrajectoryData(Z, U), problem, replace(SMALL, restarts=2),
                         FitStart(seed=3))
    losses = fit.report["fit_losses"]
    assert len(losses) == 3
    assert losses[0] == plain.report["final_loss"]  # the first candidate is the plain fit
    assert len(set(losses)) == 3  # the restarts start elsewhere (other AR seeds)
    assert fit.report["chosen_fit"] == int(np.argmin(losses))
    assert fit.report["final_loss"] == min(losses)
    assert "fit_losses" not in plain.report
    assert fit.ensemble == () and fit.models == (fit.dynamics,)
    kept = learn_dynamics(TrajectoryData(Z, U), problem, replace(SMALL, restarts=2, keep="all"),
                          FitStart(seed=3))
    assert kept.report["fit_losses"] == losses  # the same fits, all kept
    order = kept.report["ensemble_fits"]
    assert order[0] == fit.report["chosen_fit"] and sorted(order) == [0, 1, 2]
    assert kept.models[0] is kept.dynamics and len(kept.models) == 3
    for a, b in zip(kept.models[1:], kept.models[2:], strict=False):
        assert not np.array_equal(a.model.beta, b.model.beta)  # distinct fits
    np.testing.assert_array_equal(kept.dynamics.model.beta, fit.dynamics.model.beta)


def test_a_calibrated_fit_adds_velocity_process_noise_only(data):
    """``process_noise="calibrated"``: the same Direct fit (its parameters, for the warm start,
    untouched), with the process noise of the velocities at least the fit's and that of the
    positions the fit's; the model's open-loop predictions then have mean normalised error 1
    where noise was added."""
    from algorithms.core.calibration import (
        CalibrationConfig,
        Episodes,
        calibrated_process_noise,
        mean_position_errors,
    )
    from algorithms.problem import POSITION_VELOCITY_PAIRS

    Z, U = data
    problem = ControlProblem(horizon=12)
    plain = learn_dynamics(TrajectoryData(Z, U), problem, SMALL, FitStart(seed=3))
    fit = learn_dynamics(TrajectoryData(Z, U), problem, replace(SMALL, process_noise="calibrated"),
                         FitStart(seed=3))
    assert fit.report["final_loss"] == plain.report["final_loss"]
    for a, b in zip(np.asarray(fit.direct_params.log_process_noise_std),
                    np.asarray(plain.direct_params.log_process_noise_std), strict=True):
        assert a == b
    learnt = np.diag(np.asarray(plain.dynamics.process_noise_cov))
    calibrated = np.diag(np.asarray(fit.dynamics.process_noise_cov))
    np.testing.assert_array_equal(calibrated[:2], learnt[:2])
    assert np.all(calibrated[2:] >= learnt[2:])
    assert fit.report["calibrated_process_noise_std"] == np.sqrt(calibrated).tolist()
    whole = CalibrationConfig(horizon=Z.shape[1] - 1, stride=Z.shape[1] - 1)
    episodes = Episodes(Z, U, problem.mu0, problem.V0)
    errors = mean_position_errors(fit.dynamics.model, fit.dynamics.obs_noise_cov,
                                  fit.dynamics.process_noise_cov, episodes,
                                  POSITION_VELOCITY_PAIRS, whole)
    raised = calibrated[2:] > learnt[2:]
    np.testing.assert_allclose(errors[raised], 1.0, rtol=1e-2)
    assert np.all(errors[~raised] <= 1.0)
    # the wiring: the fit's dynamics are the calibration of the plain fit's
    expected, _ = calibrated_process_noise(
        plain.dynamics.model, plain.dynamics.obs_noise_cov, plain.dynamics.process_noise_cov,
        episodes, POSITION_VELOCITY_PAIRS,
        CalibrationConfig(horizon=Z.shape[1] - 1, stride=Z.shape[1] - 1, bisections=12))
    np.testing.assert_array_equal(np.asarray(fit.dynamics.process_noise_cov), expected)
    overconfident = replace(plain.dynamics, process_noise_cov=1e-10 * np.eye(4))
    _, added = calibrated_process_noise(
        overconfident.model, overconfident.obs_noise_cov, overconfident.process_noise_cov,
        episodes, POSITION_VELOCITY_PAIRS, whole)
    assert np.any(added > 0)  # without process noise the fit is overconfident (the pole)
    with pytest.raises(ValueError, match="process_noise"):
        DynamicsConfig(process_noise="calibrated", method="fitc", obs_noise="learnt")


def test_a_velocity_floor_raises_the_velocities_process_noise_to_a_fraction_of_the_camera(data):
    """``process_noise="floor:F"``: each velocity's process-noise variance is the fit's or
    ``F^2`` times its camera-noise variance, whichever is larger; the positions' and the Direct
    parameters are the fit's."""
    Z, U = data
    problem = ControlProblem(horizon=12)
    plain = learn_dynamics(TrajectoryData(Z, U), problem, SMALL, FitStart(seed=3))
    fit = learn_dynamics(TrajectoryData(Z, U), problem, replace(SMALL, process_noise="floor:2"),
                         FitStart(seed=3))
    learnt = np.diag(np.asarray(plain.dynamics.process_noise_cov))
    camera = np.diag(np.asarray(plain.dynamics.obs_noise_cov))
    floored = np.diag(np.asarray(fit.dynamics.process_noise_cov))
    np.testing.assert_array_equal(floored[:2], learnt[:2])
    np.testing.assert_array_equal(floored[2:], np.maximum(learnt[2:], 4.0 * camera[2:]))
    assert np.all(floored[2:] > learnt[2:])  # twice the camera noise binds
    np.testing.assert_array_equal(np.asarray(fit.direct_params.log_process_noise_std),
                                  np.asarray(plain.direct_params.log_process_noise_std))
    zero = learn_dynamics(TrajectoryData(Z, U), problem, replace(SMALL, process_noise="floor:0"),
                          FitStart(seed=3))
    np.testing.assert_array_equal(np.asarray(zero.dynamics.process_noise_cov),
                                  np.asarray(plain.dynamics.process_noise_cov))


@pytest.mark.parametrize("spec", ["floor", "floor:-1", "floor:nan", "floor:x", "ceiling:1", ""])
def test_a_bad_process_noise_spec_is_refused(spec):
    with pytest.raises(ValueError, match="process_noise must be"):
        DynamicsConfig(process_noise=spec)


@pytest.mark.parametrize("options", [{"keep": "every"}, {"keep": "all"},
                                     {"keep": "all", "restarts": 1, "method": "fitc"}])
def test_an_ensemble_needs_restarts_of_the_direct_fit(options):
    with pytest.raises(ValueError, match="keep"):
        DynamicsConfig(**options)


def test_a_warm_started_fit_competes_with_fresh_ones(data):
    Z, U = data
    problem = ControlProblem(horizon=12)
    first = learn_dynamics(TrajectoryData(Z[:2], U[:2]), problem, SMALL, FitStart(seed=3))
    warm_only = learn_dynamics(TrajectoryData(Z, U), problem, SMALL,
                               FitStart(first, seed=4, fit_index=1))
    assert warm_only.report["warm_start"] == "continue"
    fit = learn_dynamics(TrajectoryData(Z, U), problem, replace(SMALL, restarts=1),
                         FitStart(first, seed=4, fit_index=1))
    warm_loss, fresh_loss = fit.report["fit_losses"]
    assert warm_loss == warm_only.report["final_loss"]
    fresh = learn_dynamics(TrajectoryData(Z, U), problem, SMALL,
                           FitStart(None, seed=4, fit_index=0))
    assert fresh_loss != fresh.report["final_loss"]  # another seed than the plain fresh fit
    chosen = fit.report["chosen_fit"]
    assert chosen == int(np.argmin([warm_loss, fresh_loss]))
    assert fit.report["warm_start"] == ("continue" if chosen == 0 else "none")


@pytest.mark.parametrize("method", ["direct", "fitc"])
def test_more_pseudo_inputs_than_transitions_use_every_transition(data, method):
    """As pilco-matlab's ``trainGP`` (sparse only once N exceeds the inducing inputs): a run
    configured with more pseudo-inputs than its first data's transitions fits on all of them
    (N = 12 of one 12-step episode), and on more data the configured number."""
    Z, U = data
    problem = ControlProblem(horizon=12)
    config = replace(SMALL, method=method, num_inducing=20)
    few = learn_dynamics(TrajectoryData(Z[:1], U[:1]), problem, config, FitStart(seed=3))
    assert few.dynamics.model.inputs.shape[0] == 12
    more = learn_dynamics(TrajectoryData(Z, U), problem, config, FitStart(seed=3))
    assert more.dynamics.model.inputs.shape[0] == 20


@pytest.mark.parametrize("bad", [-1, 1.5, True])
def test_restarts_must_be_a_non_negative_integer(bad):
    with pytest.raises(ValueError, match="restarts"):
        DynamicsConfig(restarts=bad)


def _pseudo_snr(fit) -> np.ndarray:
    model = fit.dynamics.model
    return np.sqrt(np.asarray(model.signal_var) / np.asarray(model.noise_var))


def test_the_default_is_the_authors_barrier_and_a_lower_cap_holds(data):
    """At the default (2000) the Direct fit runs with the unchanged DirectConfig; with a cap
    of 20 it starts at a third of it and every pseudo signal-to-noise ratio stays near or
    below it, where the default fit goes far above."""
    assert SMALL.direct_barrier() == {}
    assert DynamicsConfig(snr_limit=20).direct_barrier() == {
        "snr_limit": 20.0, "pseudo_noise_ratio": pytest.approx(20 / 3)}
    Z, U = data
    problem = ControlProblem(horizon=12)
    longer = replace(SMALL, iterations=30)
    default = learn_dynamics(TrajectoryData(Z, U), problem, longer, FitStart(seed=3))
    capped = learn_dynamics(TrajectoryData(Z, U), problem, replace(longer, snr_limit=20),
                            FitStart(seed=3))
    assert np.max(_pseudo_snr(default)) > 2 * 20  # starts at 300 and stays high
    assert np.max(_pseudo_snr(capped)) < 20 * 1.1  # the barrier (power 30) is soft
    assert np.isfinite(capped.report["final_loss"])
    assert DirectConfig().snr_limit == 2000.0


@pytest.mark.parametrize("bad", [0, 1, -5, float("nan"), float("inf"), True, "100"])
def test_snr_limit_must_be_a_finite_number_above_one(bad):
    with pytest.raises(ValueError, match="snr_limit"):
        DynamicsConfig(snr_limit=bad)


def test_a_known_camera_noise_is_held_through_fresh_and_warm_fits(data):
    """``obs_noise="known"``: fresh and warm-continued fits keep the given camera noise exactly
    and learn the rest; the learnt default moves it (the negative control)."""
    from harness.simulation.env import observation_noise_std

    Z, U = data
    problem = ControlProblem(horizon=12)
    known = observation_noise_std(3.0)
    config = replace(SMALL, iterations=10, obs_noise="known")
    first = learn_dynamics(TrajectoryData(Z[:2], U[:2]), problem, config, FitStart(seed=3),
                           obs_noise_std=known)
    fit = learn_dynamics(TrajectoryData(Z, U), problem, config,
                         FitStart(first, seed=4, fit_index=1), obs_noise_std=known)
    assert fit.report["warm_start"] == "continue"
    for one in (first, fit):
        np.testing.assert_allclose(one.report["obs_noise_std"], known, rtol=1e-12)
        np.testing.assert_allclose(np.diag(np.asarray(one.dynamics.obs_noise_cov)), known**2,
                                   rtol=1e-12)
        assert np.isfinite(one.report["final_loss"])
    assert not np.allclose(fit.report["process_noise_std"], first.report["process_noise_std"])
    learnt = learn_dynamics(TrajectoryData(Z, U), problem, replace(config, obs_noise="learnt"),
                            FitStart(seed=3), obs_noise_std=known)  # ignored when learnt
    assert np.max(np.abs(np.log(np.asarray(learnt.report["obs_noise_std"]) / known))) > 0.05


def test_a_known_camera_noise_needs_its_values_and_the_direct_method(data):
    from algorithms.core.direct_config import DirectConfig
    from harness.runs.learn import RunConfig

    Z, U = data
    problem = ControlProblem(horizon=12)
    known_config = replace(SMALL, obs_noise="known")
    with pytest.raises(ValueError, match="obs_noise_std"):
        learn_dynamics(TrajectoryData(Z, U), problem, known_config, FitStart(seed=3))
    with pytest.raises(ValueError, match="observed states"):
        learn_dynamics(TrajectoryData(Z, U), problem, known_config, FitStart(seed=3),
                       obs_noise_std=[0.1, 0.1])
    with pytest.raises(ValueError, match="obs_noise"):
        DynamicsConfig(method="fitc", obs_noise="known")
    with pytest.raises(ValueError, match="obs_noise"):
        DynamicsConfig(obs_noise="given")
    for bad in ([0.1, 0.0, 0.1, 0.1], [0.1, float("nan")], []):
        with pytest.raises(ValueError, match="obs_noise_std"):
            DirectConfig(obs_noise_std=bad)
    with pytest.raises(ValueError, match="noise_factor > 0"):
        RunConfig(algorithm="pilco", noise_factor=0.0, dynamics=known_config)


def test_the_fits_leave_the_readings_of_lost_frames_out():
    """``learn_dynamics`` of ``TrajectoryData(frame_valid=...)``, episodes of a camera that
    loses frames: with the camera noise estimated (a fresh, then a warm-continued Direct fit)
    and with the ``"fitc"`` dynamics, the lost frames' held readings replaced by garbage change
    nothing; the noise held is the flagged kinematic estimate and the report counts the lost
    frames."""
    from algorithms.core.noise_estimate import kinematic_noise_std
    from algorithms.problem import POSITION_VELOCITY_PAIRS
    from harness.runs.simulate import SimulationConfig, run_random_episodes

    runs = run_random_episodes(SimulationConfig(episodes=3, noise_factor=3.0, seed=9, steps=12,
                                                camera="dropout:0.3"), range(3))
    Z, U, valid = runs.observation, runs.action, runs.frame_valid
    garbage = Z.copy()
    garbage[~valid] = 50.0 * np.random.default_rng(2).standard_normal(garbage[~valid].shape)
    problem = ControlProblem(horizon=12)

    def facts(fit):
        return {k: v for k, v in fit.report.items() if k not in ("wall_time_s", "init_time_s")}

    estimated = replace(SMALL, obs_noise="estimated")
    reports = []
    for observations in (Z, garbage):
        first = learn_dynamics(TrajectoryData(observations[:2], U[:2], valid[:2]), problem,
                               estimated, FitStart(seed=3))
        fit = learn_dynamics(TrajectoryData(observations, U, valid), problem, estimated,
                             FitStart(first, seed=4, fit_index=1))
        fitc = learn_dynamics(TrajectoryData(observations, U, valid), problem,
                              replace(SMALL, method="fitc"), FitStart(seed=3))
        reports.append([facts(first), facts(fit), facts(fitc)])
    assert reports[1] == reports[0]
    first, fit, fitc = reports[0]
    assert fit["warm_start"] == "continue"
    assert fit["lost_frames"] == fitc["lost_frames"] == np.count_nonzero(~valid) > 0
    assert first["lost_frames"] == np.count_nonzero(~valid[:2])
    np.testing.assert_allclose(fit["obs_noise_std"], kinematic_noise_std(
        Z, problem.dt, POSITION_VELOCITY_PAIRS, valid), rtol=1e-12)
    plain = learn_dynamics(TrajectoryData(garbage, U), problem, replace(SMALL, method="fitc"),
                           FitStart(seed=3))
    assert "lost_frames" not in plain.report
    assert plain.report["final_loss"] != fitc["final_loss"]  # without flags the garbage enters
    with pytest.raises(ValueError, match="bool array"):
        learn_dynamics(TrajectoryData(Z, U, valid[:, 1:]), problem, SMALL)


def test_shared_angle_lengthscales_tie_the_sine_and_cosine_columns(data):
    """``angle_lengthscale="shared"``: the fit's model has one length-scale for the pole
    angle's sine and cosine (kernel columns 3 and 4 of ``[x, xdot, thetadot, sin, cos, u]``),
    in fresh and warm-started fits alike; separate ones (the default) differ."""
    Z, U = data
    problem = ControlProblem(horizon=12)
    shared = replace(SMALL, angle_inputs="periodic", angle_lengthscale="shared")
    assert shared.shared_lengthscales == ((3, 4),)
    assert replace(SMALL, angle_inputs="periodic").shared_lengthscales == ()
    fit = learn_dynamics(TrajectoryData(Z[:2], U[:2]), problem, shared, FitStart(seed=3))
    warm = learn_dynamics(TrajectoryData(Z, U), problem, shared,
                          FitStart(previous=fit, seed=3, fit_index=1))
    assert warm.report["warm_start"] == "continue"
    for one in (fit, warm):
        ell = np.asarray(one.dynamics.model.lengthscales)
        np.testing.assert_array_equal(ell[:, 3], ell[:, 4])
    separate = learn_dynamics(TrajectoryData(Z[:2], U[:2]), problem,
                              replace(SMALL, angle_inputs="periodic"), FitStart(seed=3))
    ell = np.asarray(separate.dynamics.model.lengthscales)
    assert np.all(ell[:, 3] != ell[:, 4])


@pytest.mark.parametrize("options", [{"angle_inputs": "raw"}, {"method": "fitc",
                                                              "angle_inputs": "trig"},
                                     {"angle_inputs": "trig", "angle_lengthscale": "tied"}])
def test_shared_angle_lengthscales_need_trig_inputs_and_the_direct_fit(options):
    with pytest.raises(ValueError, match="angle_lengthscale"):
        DynamicsConfig(**{"angle_lengthscale": "shared", **options})
