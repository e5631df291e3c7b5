"""Tests of GP hyperparameter training (algorithms.core.train): full GP, FITC and PILCO's
difference targets as a linear mean."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import algorithms.core  # noqa: F401  (float64)
from algorithms.core import train as train_module
from algorithms.core.gp import exact_nlml, fitc_nlml, gp_predict, se_kernel
from algorithms.core.train import GPTrainConfig, TrainReport, train_gp

# Hyperparameters of the two-output GP the synthetic data are drawn from (inputs on [0, 5]^2).
TRUE_ELL = np.array([[0.8, 1.5], [1.6, 0.7]])
TRUE_SF = np.array([1.0, 2.0])
TRUE_SN = np.array([0.1, 0.3])


def draw_gp_data(seed: int, N: int = 300) -> tuple[np.ndarray, np.ndarray]:
    """``X (N, 2)`` uniform on ``[0, 5]^2`` and noisy ``Y (N, 2)`` drawn from the GP prior above."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(0.0, 5.0, size=(N, 2))
    Y = np.empty((N, 2))
    for a in range(2):
        K = np.asarray(se_kernel(X, X, TRUE_ELL[a], TRUE_SF[a] ** 2)) + TRUE_SN[a] ** 2 * np.eye(N)
        Y[:, a] = np.linalg.cholesky(K) @ rng.standard_normal(N)
    return X, Y


def cartpole_transitions(seed: int, episodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Random-action cartpole data: inputs ``[z_t, u_t] (T, 5)``, targets ``z_{t+1} - z_t (T, 4)``.

    ``episodes`` x 60 steps of uniform +-10 N forces, noisy observations (noise factor 3), as the
    Direct method's initialisation uses them.
    """
    from harness import make_env

    env = make_env(noise_factor=3.0, seed=seed)
    rng = np.random.default_rng([seed, 1])
    inputs, targets = [], []
    for _ in range(episodes):
        z = env.reset().observation["noisy_state"]
        step = None
        while step is None or not step.last():
            u = rng.uniform(-10.0, 10.0)
            step = env.step(np.array([u]))
            z_next = step.observation["noisy_state"]
            inputs.append(np.r_[z, u])
            targets.append(z_next - z)
            z = z_next
    return np.array(inputs), np.array(targets)


def assert_report_consistent(report: TrainReport, restarts: int) -> None:
    assert len(report.restart_objectives) == restarts
    assert not report.restart_failed[report.best_restart]
    assert report.objective == min(
        v for v, failed in zip(report.restart_objectives, report.restart_failed, strict=True)
        if not failed
    )
    assert report.objective >= report.nlml - 1e-9  # the curb penalty is non-negative
    assert np.isclose(report.nlml, sum(report.nlml_per_output))
    assert report.wall_time_s > 0.0


@pytest.mark.parametrize("seed", [0, 1])
def test_exact_training_recovers_known_hyperparameters(seed):
    # Over seeds 0..5 of this data the largest errors were 15.6 % (length-scales) and 10.4 %
    # (noise std): the finite-sample spread of the ML estimate with N = 300. The tolerances of
    # 25 % and 15 % leave that margin. (The signal std is weakly identified, up to 28 % off, and
    # is only checked loosely.)
    X, Y = draw_gp_data(seed)
    model, report = train_gp(X, Y, GPTrainConfig(kind="exact", restarts=3), seed=seed)
    assert_report_consistent(report, 3)
    np.testing.assert_allclose(np.asarray(model.lengthscales), TRUE_ELL, rtol=0.25)
    np.testing.assert_allclose(np.sqrt(np.asarray(model.noise_var)), TRUE_SN, rtol=0.15)
    np.testing.assert_allclose(np.sqrt(np.asarray(model.signal_var)), TRUE_SF, rtol=0.5)
    # The reported nlml is gp.exact_nlml at the learnt values.
    reference = exact_nlml(X, Y, model.lengthscales, model.signal_var, model.noise_var)
    np.testing.assert_allclose(report.nlml_per_output, np.asarray(reference), rtol=1e-10)
    # Every restart found the same optimum (the likelihood is unimodal enough here).
    assert np.ptp(report.restart_objectives) < 1e-4
    assert all(report.restart_converged)


def test_fitc_training_is_close_to_exact():
    # FITC with M = 50 learnt inducing inputs on 300 points in 2-d. FITC can reach a
    # lower nlml than the full GP (its input-dependent noise diag(K - Q) absorbs part of the
    # noise: seeds 0..2 gave 16-35 nats lower), so "close" is asserted as not more than 1 nat per
    # 100 points worse, and predictive means within 15 % of the exact mean's spread (seeds 0..2:
    # 1.4 %-9.4 %).
    X, Y = draw_gp_data(seed=0)
    exact, exact_report = train_gp(X, Y, GPTrainConfig(kind="exact", restarts=1), seed=0)
    config = GPTrainConfig(kind="fitc", num_inducing=50, restarts=1)
    fitc, fitc_report = train_gp(X, Y, config, seed=0)
    assert_report_consistent(fitc_report, 1)
    assert fitc.inputs.shape == (50, 2)
    assert fitc_report.nlml <= exact_report.nlml + 0.01 * X.shape[0]
    # The inducing inputs moved (they were learnt) and the reported nlml is gp.fitc_nlml there.
    unmoved = [np.any(np.all(row == X, axis=1)) for row in np.asarray(fitc.inputs)]
    assert sum(unmoved) == 0
    reference = fitc_nlml(X, Y, fitc.inputs, fitc.lengthscales, fitc.signal_var, fitc.noise_var)
    np.testing.assert_allclose(fitc_report.nlml_per_output, np.asarray(reference), rtol=1e-10)

    X_test = np.random.default_rng(99).uniform(0.0, 5.0, size=(400, 2))
    mean_exact, _ = gp_predict(exact, X_test)
    mean_fitc, _ = gp_predict(fitc, X_test)
    rms = np.sqrt(np.mean((np.asarray(mean_fitc) - np.asarray(mean_exact)) ** 2, axis=0))
    assert np.all(rms < 0.15 * np.std(np.asarray(mean_exact), axis=0))


def test_fitc_on_cartpole_transitions_beats_zero_change():
    # The paper's FITC setting: 11 episodes x 60 steps = 660 points, d = 5, E = 4, M = 50.
    X, Y = cartpole_transitions(seed=0, episodes=11)
    X_test, Y_test = cartpole_transitions(seed=1, episodes=3)
    assert X.shape == (660, 5) and Y.shape == (660, 4)
    config = GPTrainConfig(kind="fitc", num_inducing=50, restarts=1, max_iterations=150)
    model, report = train_gp(X, Y, config, seed=0)
    assert_report_consistent(report, 1)
    assert np.isfinite(report.nlml)
    noise_std = np.sqrt(np.asarray(model.noise_var))
    assert np.all(noise_std > np.asarray(report.noise_floor))
    mean, var = gp_predict(model, X_test)
    assert np.all(np.isfinite(np.asarray(mean))) and np.all(np.asarray(var) > 0.0)
    mse = np.mean((np.asarray(mean) - Y_test) ** 2, axis=0)
    mse_zero_change = np.mean(Y_test**2, axis=0)
    assert np.all(mse < mse_zero_change), (mse, mse_zero_change)


@pytest.mark.parametrize("noise_floor_rel", [1e-3, 1e-6])
def test_noise_free_targets_are_held_by_the_floor_or_the_curb(noise_floor_rel):
    # Deterministic targets drive the noise down until the hard floor (relative floor 1e-3) or the
    # soft SNR curb (relative floor 1e-6) stops it; no Cholesky fails, no trial point is NaN.
    X = np.linspace(0.0, 6.0, 80)[:, None]
    Y = np.column_stack([np.sin(X[:, 0]), 3.0 * np.cos(2.0 * X[:, 0])])
    config = GPTrainConfig(kind="exact", restarts=2, noise_floor_rel=noise_floor_rel)
    model, report = train_gp(X, Y, config, seed=3)
    assert_report_consistent(report, 2)
    assert not any(report.restart_failed) and not any(report.nonfinite_evaluations)
    noise_std = np.sqrt(np.asarray(model.noise_var))
    floor = np.asarray(report.noise_floor)
    np.testing.assert_allclose(floor, np.maximum(1e-6, noise_floor_rel * Y.std(axis=0)))
    assert np.all(noise_std >= floor * (1.0 - 1e-12))
    if noise_floor_rel == 1e-3:
        np.testing.assert_allclose(noise_std, floor, rtol=1e-6)  # at the bound
    # At s_f / s_n = 2 snr_max the curb costs (1 + ln 2 / ln 500)^30 = 24 nats per output and
    # grows as the 30th power, so 80 noise-free points cannot push the SNR there (seen: 680-900).
    snr = np.sqrt(np.asarray(model.signal_var)) / noise_std
    assert np.all(snr < 2.0 * config.snr_max)


def test_difference_targets_equal_linear_mean_on_absolute_targets():
    # A zero-mean GP on x_{t+1} - x_t is the GP on x_{t+1} with phi = [I, 0], b = 0: the same
    # residuals, so the same beta and predictions.
    rng = np.random.default_rng(5)
    X = rng.normal(size=(60, 3))  # [x (2), u (1)]
    delta = np.column_stack([np.sin(X[:, 0]) + 0.3 * X[:, 2], np.cos(X[:, 1])])
    delta += 0.05 * rng.normal(size=delta.shape)
    config = GPTrainConfig(kind="exact", restarts=1, max_iterations=100)
    diff_model, diff_report = train_gp(X, delta, config, seed=1)
    phi = np.hstack([np.eye(2), np.zeros((2, 1))])
    abs_model, abs_report = train_gp(X, delta + X[:, :2], config, phi=phi, seed=1)
    assert abs_report.nlml == pytest.approx(diff_report.nlml, rel=1e-9)
    np.testing.assert_allclose(
        np.asarray(abs_model.lengthscales), np.asarray(diff_model.lengthscales), rtol=1e-6
    )
    np.testing.assert_allclose(np.asarray(abs_model.beta), np.asarray(diff_model.beta), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(abs_model.phi), phi)


def test_linear_mean_is_learnt_by_least_squares():
    rng = np.random.default_rng(6)
    X = rng.uniform(-2.0, 2.0, size=(120, 2))
    slope = np.array([[1.5, -0.5]])
    Y = X @ slope.T + 0.7 + 0.1 * np.sin(3.0 * X[:, :1]) + 0.02 * rng.normal(size=(120, 1))
    config = GPTrainConfig(kind="exact", restarts=1, max_iterations=100, learn_mean="linear")
    model, _ = train_gp(X, Y, config)
    np.testing.assert_allclose(np.asarray(model.phi), slope, atol=0.05)
    np.testing.assert_allclose(np.asarray(model.b), [0.7], atol=0.05)
    with pytest.raises(ValueError, match="learn_mean"):
        train_gp(X, Y, config, phi=slope)


def test_compiled_once_per_shape_and_reproducible():
    # A shape used nowhere else: the first training compiles once for all its restarts, a
    # second training on new data of the same shape compiles nothing.
    rng = np.random.default_rng(7)
    X = rng.normal(size=(37, 3))
    Y = np.sin(X[:, :1]) + 0.1 * rng.normal(size=(37, 1))
    compiled = train_module._VALUE_AND_GRAD
    config = GPTrainConfig(kind="fitc", num_inducing=7, restarts=3, max_iterations=30)
    before = compiled._cache_size()
    _, first = train_gp(X, Y, config, seed=11)
    assert compiled._cache_size() == before + 1
    _, again = train_gp(X, Y, config, seed=11)
    _, other_data = train_gp(X, np.cos(X[:, :1]), config, seed=11)
    assert compiled._cache_size() == before + 1
    assert other_data.restart_objectives != first.restart_objectives
    assert again.restart_objectives == first.restart_objectives
    _, other_seed = train_gp(X, Y, config, seed=12)
    assert other_seed.restart_objectives != first.restart_objectives


def _nan_on_calls(original, bad_calls):
    """A value-and-grad that returns NaN on the listed (0-based) calls, else ``original``."""
    counter = {"calls": 0}

    def wrapped(*args):
        call = counter["calls"]
        counter["calls"] += 1
        (value, nlml), grads = original(*args)
        if bad_calls is None or call in bad_calls:
            return (value * np.nan, nlml), grads
        return (value, nlml), grads

    return wrapped


def test_failed_restart_is_skipped_and_all_failed_raises(monkeypatch):
    X, Y = draw_gp_data(seed=2, N=40)
    original = train_module._VALUE_AND_GRAD
    config = GPTrainConfig(kind="exact", restarts=2, max_iterations=50)

    monkeypatch.setattr(train_module, "_VALUE_AND_GRAD", _nan_on_calls(original, {0}))
    _, report = train_gp(X, Y, config, seed=0)
    assert report.restart_failed == (True, False)
    assert report.best_restart == 1
    assert np.isnan(report.restart_objectives[0]) and np.isfinite(report.nlml)

    # NaN at trial points inside a run: the line search backtracks and the restart survives.
    monkeypatch.setattr(train_module, "_VALUE_AND_GRAD", _nan_on_calls(original, {2, 3}))
    _, report = train_gp(X, Y, config, seed=0)
    assert not report.restart_failed[0] and report.nonfinite_evaluations[0] == 2

    monkeypatch.setattr(train_module, "_VALUE_AND_GRAD", _nan_on_calls(original, None))
    with pytest.raises(RuntimeError, match="every restart"):
        train_gp(X, Y, config, seed=0)


@pytest.mark.parametrize(
    ("X", "Y", "config", "match"),
    [
        (np.full((10, 2), np.nan), np.zeros((10, 1)), GPTrainConfig(), "NaN or inf"),
        (np.zeros((10, 2)), np.full((10, 1), np.inf), GPTrainConfig(), "NaN or inf"),
        (np.ones((10, 2)), np.ones((9, 1)), GPTrainConfig(), "same number of rows"),
        (np.ones((3, 3)), np.ones((3, 1)), GPTrainConfig(), "at least d \\+ 1"),
        (np.ones(10), np.ones((10, 1)), GPTrainConfig(), "2-D"),
        (np.ones((10, 2)), np.ones(10), GPTrainConfig(), "2-D"),
        (
            np.random.default_rng(0).normal(size=(10, 2)),
            np.ones((10, 1)),
            GPTrainConfig(kind="fitc", num_inducing=11),
            "exceeds",
        ),
        (np.ones((10, 2)), np.ones((10, 1)), GPTrainConfig(kind="fitc", num_inducing=5), "distin"),
        (np.ones((10, 2)), np.ones((10, 1)), "exact", "GPTrainConfig"),
    ],
)
def test_bad_data_raises(X, Y, config, match):
    with pytest.raises(ValueError, match=match):
        train_gp(X, Y, config)


def test_bad_phi_raises():
    X, Y = np.random.default_rng(0).normal(size=(10, 2)), np.ones((10, 1))
    with pytest.raises(ValueError, match="phi must be"):
        train_gp(X, Y, phi=np.ones((2, 2)))
    with pytest.raises(ValueError, match="finite"):
        train_gp(X, Y, phi=np.full((1, 2), np.nan))


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("kind", "vfe"),
        ("learn_mean", "quadratic"),
        ("num_inducing", 0),
        ("restarts", 0),
        ("restarts", 2.0),
        ("max_iterations", True),
        ("noise_floor_std", 0.0),
        ("noise_floor_rel", -1e-3),
        ("snr_max", 1.0),
        ("ell_max_ratio", float("inf")),
        ("perturbation_std", float("nan")),
        ("optimise_inducing", 1),
    ],
)
def test_bad_config_raises(field, value):
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(GPTrainConfig(), **{field: value})
