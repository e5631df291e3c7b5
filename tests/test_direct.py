"""The Direct method's training (docs/direct-method.md): exactness in the linear-Gaussian limit,
gradients, input validation, and learning the camera noise and the dynamics of the noisy
cartpole."""

from __future__ import annotations

import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax
from jax.flatten_util import ravel_pytree

import algorithms.core  # noqa: F401  (float64)
from algorithms.core.belief import filter_predict, filter_update
from algorithms.core.direct_config import DirectConfig
from algorithms.core.direct_coordinates import (
    _loss_and_gradient,
    _split_coordinates,
    _training_coordinates,
    coordinate_scales,
    direct_loss_and_gradient,
)
from algorithms.core.direct_init import DirectStart, default_prior
from algorithms.core.direct_params import (
    DirectData,
    DirectLossSettings,
    DirectParams,
    direct_loss,
    direct_model,
    noise_covariances,
    snr_barrier,
)
from algorithms.core.direct_train import train_direct
from algorithms.core.gp import gp_predict
from algorithms.core.noise_estimate import kinematic_noise_std
from algorithms.core.train import GPTrainConfig
from algorithms.problem import CONTROL_TIMESTEP, POSITION_VELOCITY_PAIRS


def _linear_gaussian_nll(A, B, c, Sw, Seps, m0, S0, Z, U, valid=None) -> float:
    """Exact ``-log N(z_{1:T}; mu_z, C_z)`` of ``x_{t+1} = A x_t + B u_t + c + w``, ``z = x + eps``,
    ``x_1 ~ N(m0, S0)``, from the dense joint covariance (numpy, independent of the core);
    ``valid (T,)``: the marginal likelihood of the delivered frames only."""
    T, D = Z.shape
    means = [m0]
    for t in range(T - 1):
        means.append(A @ means[-1] + B @ U[t] + c)
    cov = np.zeros((T * D, T * D))
    cov[:D, :D] = S0
    for t in range(T - 1):
        rows = slice((t + 1) * D, (t + 2) * D)
        for s in range(t + 1):
            block = A @ cov[t * D : (t + 1) * D, s * D : (s + 1) * D]
            cov[rows, s * D : (s + 1) * D] = block
            cov[s * D : (s + 1) * D, rows] = block.T
        cov[rows, rows] = A @ cov[t * D : (t + 1) * D, t * D : (t + 1) * D] @ A.T + Sw
    cov_z = cov + np.kron(np.eye(T), Seps)
    resid = (Z - np.asarray(means)).ravel()
    if valid is not None:
        kept = np.repeat(np.asarray(valid, bool), D)
        cov_z, resid = cov_z[np.ix_(kept, kept)], resid[kept]
    _, logdet = np.linalg.slogdet(cov_z)
    return 0.5 * (resid.size * np.log(2 * np.pi) + logdet
                  + resid @ np.linalg.solve(cov_z, resid))


def _random_params(rng, D, F, N, *, signal_std, beta_scale, phi, b):
    d = D + F
    return DirectParams(
        beta=jnp.asarray(beta_scale * rng.standard_normal((D, N))),
        log_lengthscales=jnp.asarray(np.log(rng.uniform(0.8, 2.0, (D, d)))),
        log_signal_std=jnp.asarray(np.log(signal_std) * np.ones(D)),
        log_pseudo_noise_std=jnp.asarray(np.log(signal_std / 300.0) * np.ones(D)),
        phi=jnp.asarray(phi),
        b=jnp.asarray(b),
        log_obs_noise_std=jnp.asarray(np.log(rng.uniform(0.05, 0.3, D))),
        log_process_noise_std=jnp.asarray(np.log(rng.uniform(0.05, 0.3, D))),
    )


def _random_model_params(rng, D, F, N):
    """Random nonlinear :class:`DirectParams` (difference-form mean plus a little) and
    pseudo-inputs ``(N, D + F)``."""
    phi = np.hstack([np.eye(D), 0.1 * rng.standard_normal((D, F))])
    params = _random_params(
        rng, D, F, N, signal_std=0.7, beta_scale=0.5, phi=phi, b=0.1 * rng.standard_normal(D)
    )
    return params, jnp.asarray(rng.standard_normal((N, D + F)))


def test_linear_limit_equals_exact_kalman_likelihood():
    """beta = 0, s -> 1e-8: f(x, u) = A x + B u + c exactly and the moment-matched filter is an
    exact Kalman filter, so the loss equals the dense Gaussian likelihood of the linear-Gaussian
    state-space model."""
    rng = np.random.default_rng(3)
    D, F, N, T, R = 3, 1, 6, 9, 2
    A = 0.9 * np.linalg.qr(rng.standard_normal((D, D)))[0]
    B = rng.standard_normal((D, F))
    c = 0.1 * rng.standard_normal(D)
    params = _random_params(
        rng, D, F, N, signal_std=1e-8, beta_scale=0.0, phi=np.hstack([A, B]), b=c
    )
    Sw = np.diag(np.exp(2 * np.asarray(params.log_process_noise_std)))
    Seps = np.diag(np.exp(2 * np.asarray(params.log_obs_noise_std)))
    m0 = rng.standard_normal(D)
    L0 = rng.standard_normal((D, D))
    S0 = 0.1 * L0 @ L0.T + 0.05 * np.eye(D)
    U = rng.uniform(-1.0, 1.0, (R, T - 1, F))
    Z = rng.standard_normal((R, T, D))
    pseudo_inputs = jnp.asarray(rng.standard_normal((N, D + F)))

    loss = float(jax.jit(direct_loss)(params, pseudo_inputs, DirectData(Z, U, m0, S0)))
    exact = sum(_linear_gaussian_nll(A, B, c, Sw, Seps, m0, S0, Z[r], U[r]) for r in range(R))
    print(f"\nlinear limit: direct loss {loss:.15g}, exact Kalman {exact:.15g}, "
          f"relative difference {abs(loss - exact) / abs(exact):.2e}")
    assert float(snr_barrier(params)) < 1e-20  # (300 / 2000)^30 per pseudo-noise
    assert loss == pytest.approx(exact, rel=1e-10)


def test_lost_frames_give_the_exact_likelihood_of_the_delivered_ones():
    """``direct_nll(valid=...)`` in the linear-Gaussian limit: the filter predicts through a
    lost frame, so the result is the dense marginal likelihood of the delivered frames (the
    first frame lost too), the lost frames' terms are 0, and all-delivered flags give the
    plain likelihood bit for bit. Negative control: the likelihood that treats the held
    readings of the lost frames as observations differs."""
    from algorithms.core.direct import direct_nll, direct_nll_batch

    rng = np.random.default_rng(8)
    D, F, N, T = 3, 1, 6, 12
    A = 0.9 * np.linalg.qr(rng.standard_normal((D, D)))[0]
    B, c = rng.standard_normal((D, F)), 0.1 * rng.standard_normal(D)
    params = _random_params(rng, D, F, N, signal_std=1e-8, beta_scale=0.0,
                            phi=np.hstack([A, B]), b=c)
    model = direct_model(params, jnp.asarray(rng.standard_normal((N, D + F))))
    Seps, Sw = (np.asarray(a) for a in noise_covariances(params))
    m0, S0 = rng.standard_normal(D), 0.2 * np.eye(D)
    U = rng.uniform(-1.0, 1.0, (2, T - 1, F))
    Z = rng.standard_normal((2, T, D))
    valid = np.ones((2, T), bool)
    valid[0, [0, 4, 5, 9]] = False
    valid[1, [11]] = False
    for r in range(2):
        nll, terms = direct_nll(model, Z[r], U[r], m0, S0, Sw, Seps, valid[r])
        exact = _linear_gaussian_nll(A, B, c, Sw, Seps, m0, S0, Z[r], U[r], valid[r])
        assert float(nll) == pytest.approx(exact, rel=1e-10)
        np.testing.assert_array_equal(np.asarray(terms)[~valid[r]], 0.0)
        held = _linear_gaussian_nll(A, B, c, Sw, Seps, m0, S0, Z[r], U[r])
        assert abs(float(nll) - held) > 1.0
    batch = direct_nll_batch(model, Z, U, m0, S0, Sw, Seps, valid=valid)
    assert float(batch) == pytest.approx(sum(
        _linear_gaussian_nll(A, B, c, Sw, Seps, m0, S0, Z[r], U[r], valid[r]) for r in range(2)),
        rel=1e-10)
    plain = direct_nll(model, Z[0], U[0], m0, S0, Sw, Seps)[1]
    np.testing.assert_array_equal(
        direct_nll(model, Z[0], U[0], m0, S0, Sw, Seps, np.ones(T, bool))[1], plain)


def test_the_objective_with_flags_is_the_likelihood_of_the_delivered_frames():
    """``direct_loss_and_gradient`` with the flags ``DirectData.valid``, the training's compiled
    objective: in the linear-Gaussian limit it is the dense marginal likelihood of the
    delivered frames (the flags reach it); all-delivered flags give the objective without
    flags, value and gradient, to rounding (a different compiled graph, so not bit for bit)."""
    rng = np.random.default_rng(12)
    D, F, N, T, R = 3, 1, 6, 10, 2
    A = 0.9 * np.linalg.qr(rng.standard_normal((D, D)))[0]
    B, c = rng.standard_normal((D, F)), 0.1 * rng.standard_normal(D)
    params = _random_params(rng, D, F, N, signal_std=1e-8, beta_scale=0.0,
                            phi=np.hstack([A, B]), b=c)
    pseudo_inputs = jnp.asarray(rng.standard_normal((N, D + F)))
    Seps, Sw = (np.asarray(a) for a in noise_covariances(params))
    m0, S0 = rng.standard_normal(D), 0.2 * np.eye(D)
    U = rng.uniform(-1.0, 1.0, (R, T - 1, F))
    Z = rng.standard_normal((R, T, D))
    valid = np.ones((R, T), bool)
    valid[0, [3, 4, 8]] = False
    valid[1, [1, 9]] = False
    loss, _ = direct_loss_and_gradient(params, pseudo_inputs,
                                       DirectData(Z, U, m0, S0, valid=valid))
    exact = sum(_linear_gaussian_nll(A, B, c, Sw, Seps, m0, S0, Z[r], U[r], valid[r])
                for r in range(R))
    assert float(loss) == pytest.approx(exact, rel=1e-10)

    params, pseudo_inputs = _random_model_params(rng, D, F, N)
    plain_loss, plain_grad = direct_loss_and_gradient(params, pseudo_inputs,
                                                      DirectData(Z, U, m0, S0))
    every, every_grad = direct_loss_and_gradient(
        params, pseudo_inputs, DirectData(Z, U, m0, S0, valid=np.ones((R, T), bool)))
    assert float(every) == pytest.approx(float(plain_loss), rel=1e-12)
    for name, grad in plain_grad.items():
        np.testing.assert_allclose(every_grad[name], grad, rtol=1e-10, atol=1e-12, err_msg=name)


def _lossy_episodes(episodes: int, steps: int, seed: int, probability: float = 0.3):
    """Random-force episodes at k = 3 through the ``dropout:P`` camera (a lost frame holds the
    last reading): Z ``(R, T+1, 4)``, U ``(R, T, 1)``, the flags ``(R, T+1)``."""
    from harness.runs.simulate import SimulationConfig, run_random_episodes

    config = SimulationConfig(episodes=episodes, noise_factor=3.0, seed=seed, steps=steps,
                              camera=f"dropout:{probability}")
    runs = run_random_episodes(config, range(episodes))
    return runs.observation, runs.action, runs.frame_valid


def test_training_ignores_the_readings_of_lost_frames():
    """``train_direct(valid=...)`` on episodes of a camera that loses frames: the lost frames'
    held readings replaced by garbage give the same training bit for bit (the AR GP, the
    coordinates' units and the objective never see them; one padding trajectory included),
    and the same objective and gradient at its result. Negative control: without flags the
    garbage enters the loss."""
    from dataclasses import fields

    Z, U, valid = _lossy_episodes(3, 12, seed=6)
    assert 3 < np.count_nonzero(~valid) < valid.size / 2
    garbage = Z.copy()
    garbage[~valid] = 50.0 * np.random.default_rng(1).standard_normal(garbage[~valid].shape)
    config = DirectConfig(
        max_iterations=4,
        ar_config=GPTrainConfig(kind="fitc", num_inducing=8, restarts=1, max_iterations=20),
    )
    prior = {"m0": PRIOR_MEAN, "S0": PRIOR_COV}
    start = DirectStart(seed=3, pad_to=4)
    held = train_direct(Z, U, config, valid=valid, start=start, **prior)
    other = train_direct(garbage, U, config, valid=valid, start=start, **prior)
    assert held.final_loss < held.loss_history[0]
    np.testing.assert_array_equal(other.loss_history, held.loss_history)
    np.testing.assert_array_equal(other.pseudo_inputs, held.pseudo_inputs)
    for field in fields(DirectParams):
        np.testing.assert_array_equal(getattr(other.params, field.name),
                                      getattr(held.params, field.name), err_msg=field.name)
    results = [direct_loss_and_gradient(held.params, held.pseudo_inputs,
                                        DirectData(data, U, held.m0, held.S0, valid=valid),
                                        config) for data in (Z, garbage)]
    assert float(results[0][0]) == pytest.approx(held.final_loss, rel=1e-9)
    assert float(results[1][0]) == float(results[0][0])
    for name, grad in results[0][1].items():
        np.testing.assert_array_equal(results[1][1][name], grad, err_msg=name)
    unflagged = direct_loss_and_gradient(held.params, held.pseudo_inputs,
                                         DirectData(garbage, U, held.m0, held.S0), config)[0]
    assert float(unflagged) > float(results[0][0]) + 1e3
    with pytest.raises(ValueError, match="bool array"):
        train_direct(Z, U, config, valid=valid[:, 1:], **prior)
    alternate = np.ones_like(valid)
    alternate[:, 1::2] = False
    with pytest.raises(ValueError, match="no 2 consecutive delivered frames"):
        train_direct(Z, U, config, valid=alternate, **prior)


def test_direct_loss_gradient_matches_finite_differences():
    rng = np.random.default_rng(4)
    D, F, N, T, R = 2, 1, 7, 6, 2
    params, pseudo_inputs = _random_model_params(rng, D, F, N)
    Z = jnp.asarray(rng.standard_normal((R, T, D)))
    U = jnp.asarray(rng.uniform(-1.0, 1.0, (R, T - 1, F)))
    m0, S0 = jnp.zeros(D), jnp.eye(D)
    flat, unravel = ravel_pytree(params)

    def loss(x):
        return direct_loss(unravel(x), pseudo_inputs, DirectData(Z, U, m0, S0))

    value_and_grad = jax.jit(jax.value_and_grad(loss))  # one compilation serves every point
    value, grad = value_and_grad(flat)
    assert np.isfinite(float(value)) and np.all(np.isfinite(np.asarray(grad)))
    step = 1e-6
    for _ in range(2):
        direction = jnp.asarray(rng.standard_normal(flat.shape))
        direction = direction / jnp.linalg.norm(direction)
        plus = float(value_and_grad(flat + step * direction)[0])
        minus = float(value_and_grad(flat - step * direction)[0])
        numeric = (plus - minus) / (2 * step)
        analytic = float(grad @ direction)
        assert analytic == pytest.approx(numeric, rel=1e-6, abs=1e-8)


def test_coordinate_units_change_the_coordinates_not_the_objective():
    """The optimiser's coordinates in units of ``coordinate_scales`` (the objective unchanged):
    same loss, gradient times the units, parameters recovered exactly."""
    rng = np.random.default_rng(8)
    D, F, N, T, R = 2, 1, 6, 7, 2
    params, pseudo_inputs = _random_model_params(rng, D, F, N)
    Z = 3.0 + rng.standard_normal((R, T, D))  # inputs off zero: rms != std
    U = rng.uniform(-1.0, 1.0, (R, T - 1, F))
    data = DirectData(Z, U, np.zeros(D), np.eye(D)).as_arrays()
    config = DirectConfig()
    scales = coordinate_scales(params, Z, U, config)
    noise = np.sqrt(np.exp(2 * np.asarray(params.log_obs_noise_std))
                    + np.exp(2 * np.asarray(params.log_process_noise_std)))
    rms = np.sqrt(np.mean(np.concatenate([Z[:, :-1], U], axis=2).reshape(-1, D + F) ** 2, axis=0))
    np.testing.assert_allclose(scales["phi"], noise[:, None] / rms[None, :], rtol=1e-12)
    np.testing.assert_allclose(scales["pseudo_residuals"][:, 3], noise, rtol=1e-12)
    np.testing.assert_array_equal(scales["log_obs_noise_std"], np.ones(D))

    plain_free, plain_fixed = _training_coordinates(params, pseudo_inputs, config)
    free, fixed = _training_coordinates(params, pseudo_inputs, config, scales)
    np.testing.assert_allclose(free["phi"] * scales["phi"], plain_free["phi"], rtol=1e-12)
    recovered, _ = _split_coordinates(free, fixed)
    np.testing.assert_allclose(recovered.beta, params.beta, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(recovered.phi, params.phi, rtol=1e-14)
    settings = DirectLossSettings()
    plain_value, plain_grad = _loss_and_gradient(plain_free, plain_fixed, data, settings=settings)
    value, grad = _loss_and_gradient(free, fixed, data, settings=settings)
    assert float(value) == pytest.approx(float(plain_value), rel=1e-10)
    for name in grad:
        np.testing.assert_allclose(grad[name], plain_grad[name] * scales[name], rtol=1e-7,
                                   atol=1e-9, err_msg=name)
    with pytest.raises(ValueError, match="scales"):
        _training_coordinates(params, pseudo_inputs, config, {"phi": scales["phi"]})


def test_shared_lengthscales_are_one_parameter_per_pair():
    """``DirectConfig.shared_lengthscales``: a pair of kernel columns starts at the mean of its
    two log length-scales and moves as one; the objective there is the plain objective of the
    tied parameters and the pair's gradient is the sum of the two columns' (chain rule), the
    second coordinate having none."""
    rng = np.random.default_rng(11)
    D, F, N, T, R = 2, 1, 6, 7, 2
    params, pseudo_inputs = _random_model_params(rng, D, F, N)
    Z = rng.standard_normal((R, T, D))
    U = rng.uniform(-1.0, 1.0, (R, T - 1, F))
    data = DirectData(Z, U, np.zeros(D), np.eye(D)).as_arrays()
    config = DirectConfig(shared_lengthscales=((0, 2),))
    free, fixed = _training_coordinates(params, pseudo_inputs, config)
    tied, _ = _split_coordinates(free, fixed)
    log_ell = np.asarray(params.log_lengthscales)
    mean = 0.5 * (log_ell[:, 0] + log_ell[:, 2])
    np.testing.assert_array_equal(np.asarray(tied.log_lengthscales)[:, 0], mean)
    np.testing.assert_array_equal(np.asarray(tied.log_lengthscales)[:, 2], mean)
    np.testing.assert_array_equal(np.asarray(tied.log_lengthscales)[:, 1], log_ell[:, 1])
    settings = DirectLossSettings()
    value, grad = _loss_and_gradient(free, fixed, data, settings=settings)
    # the same point in the coordinates without sharing (its length-scales already tied)
    plain_free, plain_fixed = _training_coordinates(tied, pseudo_inputs, DirectConfig())
    plain_value, plain_grad = _loss_and_gradient(plain_free, plain_fixed, data,
                                                 settings=settings)
    assert float(value) == pytest.approx(float(plain_value), rel=1e-10)
    g, g_plain = np.asarray(grad["log_lengthscales"]), np.asarray(plain_grad["log_lengthscales"])
    np.testing.assert_array_equal(g[:, 2], 0.0)
    np.testing.assert_allclose(g[:, 0], g_plain[:, 0] + g_plain[:, 2], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(g[:, 1], g_plain[:, 1], rtol=1e-6, atol=1e-9)
    with pytest.raises(ValueError, match="outside"):
        _training_coordinates(params, pseudo_inputs, DirectConfig(shared_lengthscales=((0, 3),)))


@pytest.mark.parametrize("pairs", [((0, 0),), ((0, 1), (1, 2)), ((-1, 0),)])
def test_shared_lengthscales_must_be_disjoint_pairs(pairs):
    with pytest.raises(ValueError, match="shared_lengthscales"):
        DirectConfig(shared_lengthscales=pairs)


def test_direct_model_noise_var_is_the_pseudo_noise():
    """``noise_var`` of a Direct model is the GP's own noise on its pseudo-targets,
    ``sigma_bar^2``; the process and observation noise are ``noise_covariances``."""
    rng = np.random.default_rng(9)
    params, pseudo_inputs = _random_model_params(rng, 2, 1, 5)
    model = direct_model(params, pseudo_inputs)
    np.testing.assert_allclose(model.noise_var, np.exp(2 * np.asarray(params.log_pseudo_noise_std)),
                               rtol=1e-14)
    Seps, Sw = noise_covariances(params)
    np.testing.assert_allclose(np.diag(Sw), np.exp(2 * np.asarray(params.log_process_noise_std)),
                               rtol=1e-14)
    np.testing.assert_allclose(np.diag(Seps), np.exp(2 * np.asarray(params.log_obs_noise_std)),
                               rtol=1e-14)


def test_train_direct_rejects_bad_inputs():
    rng = np.random.default_rng(5)
    Z = rng.standard_normal((2, 10, 4))
    U = rng.standard_normal((2, 9, 1))
    with pytest.raises(ValueError, match="U must be"):
        train_direct(Z, U[:, :8])
    with pytest.raises(ValueError, match="Z must be"):
        train_direct(Z[0], U[0])
    bad = Z.copy()
    bad[1, 3, 2] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        train_direct(bad, U)
    with pytest.raises(ValueError, match="m0 and S0"):
        train_direct(Z, U, m0=np.zeros(4))
    with pytest.raises(ValueError, match="m0 must be"):
        train_direct(Z, U, m0=np.zeros(3), S0=np.eye(3))
    with pytest.raises(ValueError, match="max_iterations"):
        DirectConfig(max_iterations=-1)


def test_train_direct_is_deterministic_and_reuses_its_compilation():
    """One seed determines a training (the AR GP initialisation included); a second training on
    data of the same shapes reuses the compiled objective."""
    from harness.runs.simulate import random_policy_trajectories

    Z, U, _ = random_policy_trajectories(3, steps=12, noise_factor=3.0, seed=5)
    config = DirectConfig(
        max_iterations=6,
        ar_config=GPTrainConfig(kind="fitc", num_inducing=8, restarts=1, max_iterations=20),
    )
    with pytest.warns(UserWarning, match="without a prior on x_1"):
        first = train_direct(Z, U, config, start=DirectStart(seed=3))
    compiled = _loss_and_gradient._cache_size()
    m0, S0 = default_prior(Z)
    np.testing.assert_array_equal(first.m0, m0)
    np.testing.assert_array_equal(first.S0, S0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning once the prior is given
        again = train_direct(Z, U, config, m0=m0, S0=S0, start=DirectStart(seed=3))
        other = train_direct(Z, U, config, m0=m0, S0=S0, start=DirectStart(seed=4))
    print(f"\nfirst training {first.wall_time_s:.1f} s, the same again {again.wall_time_s:.2f} s")
    loss, gradient = direct_loss_and_gradient(
        first.params, first.pseudo_inputs, DirectData(Z, U, first.m0, first.S0), config
    )
    assert _loss_and_gradient._cache_size() == compiled
    assert float(loss) == pytest.approx(first.final_loss, rel=1e-9)
    assert set(gradient) >= {"pseudo_residuals", "log_obs_noise_std"}
    np.testing.assert_array_equal(again.loss_history, first.loss_history)
    for name in ("beta", "log_lengthscales", "log_obs_noise_std", "log_process_noise_std"):
        np.testing.assert_array_equal(getattr(again.params, name), getattr(first.params, name))
    assert first.final_loss < first.loss_history[0]
    assert not np.array_equal(other.pseudo_inputs, first.pseudo_inputs)


# Noisy cartpole (paper §5): k = 3, Sigma_eps^(1/2) = k diag(0.01, 0.01, 0.3, 0.3).
NOISE_FACTOR = 3.0
TRUE_OBS_STD = NOISE_FACTOR * np.array([0.01, 0.01, 0.3, 0.3])
# The known initial-state distribution of the task, the prior on x_1 (docs/direct-method.md).
PRIOR_MEAN = np.array([0.0, np.pi, 0.0, 0.0])
PRIOR_COV = 0.2**2 * np.eye(4)


def _random_action_episodes(episodes: int, seed: int):
    """Episodes of uniform random forces in [-10, 10] N (the harness's random policy, k = 3):
    Z, X ``(R, 61, 4)``, U ``(R, 60, 1)``."""
    from harness.runs.simulate import random_policy_trajectories

    Z, U, X = random_policy_trajectories(episodes, steps=60, noise_factor=NOISE_FACTOR, seed=seed)
    return Z, X, U


def _filtered_one_step_predictions(model, Seps, Sw, Z, U):
    """``m_{t+1|t}`` ``(R, T-1, D)`` of the execution filter (paper eqs. 2-4) over observed
    episodes."""

    def one_episode(z, u):
        def step(carry, inputs):
            m_post, V_post = filter_update(*carry, inputs[0], Seps)
            m_next, V_next = filter_predict(model, m_post, V_post, inputs[1], Sw)
            return (m_next, V_next), m_next

        return lax.scan(step, (jnp.asarray(PRIOR_MEAN), jnp.asarray(PRIOR_COV)), (z[:-1], u))[1]

    return np.asarray(jax.jit(jax.vmap(one_episode))(jnp.asarray(Z), jnp.asarray(U)))


@pytest.mark.slow
def test_direct_learns_cartpole_noise_and_filters_better_than_ar_gp():
    """On 660 random-force transitions the Direct fit filters held-out episodes better than
    the AR GP and learns the camera noise of x_c, theta and thetadot within 30 %.

    The cart velocity's noise is not asserted: the Direct objective on these data is lowest
    with it at 0.43-0.52 (true 0.9; loss -692.1, and a fit started at the kinematic estimate
    0.93 ends at 0.52 with -689.8), and which of its optima L-BFGS reaches depends on the
    CPU's rounding (0.9 on the AVX-512 Xeon of earlier sessions, 0.43 on an AVX2 EPYC). That
    is why the learners can take the noise from the kinematic estimate instead, asserted
    here for all four on the same data (``docs/direct-method.md``)."""
    Z, _, U = _random_action_episodes(11, seed=0)  # 11 x 60 = 660 transitions
    Zh, Xh, Uh = _random_action_episodes(3, seed=1)  # held out: other seeds
    start = time.perf_counter()
    result = train_direct(Z, U, DirectConfig(), m0=PRIOR_MEAN, S0=PRIOR_COV)
    elapsed = time.perf_counter() - start

    errors_direct = _filtered_one_step_predictions(result.model, result.Seps, result.Sw, Zh, Uh)
    errors_direct = errors_direct - Xh[:, 1:]
    ar_inputs = np.concatenate([Zh[:, :-1], Uh], axis=2).reshape(-1, 5)
    ar_mean = np.asarray(gp_predict(result.ar_model, ar_inputs)[0])
    errors_ar = ar_mean.reshape(Xh[:, 1:].shape) - Xh[:, 1:]
    spread = Xh[:, 1:].reshape(-1, 4).std(axis=0)
    rmse_direct = np.sqrt(np.mean(errors_direct.reshape(-1, 4) ** 2, axis=0))
    rmse_ar = np.sqrt(np.mean(errors_ar.reshape(-1, 4) ** 2, axis=0))
    score_direct = float(np.sum(rmse_direct / spread))
    score_ar = float(np.sum(rmse_ar / spread))
    print(
        f"\nDirect training on {Z.shape[0]}x{U.shape[1]} transitions: {elapsed:.1f} s "
        f"(init {result.init_time_s:.1f} s, {result.iterations} L-BFGS iterations, "
        f"loss {result.loss_history[0]:.2f} -> {result.final_loss:.2f}, {result.message})\n"
        f"obs noise std learnt {np.array2string(result.obs_noise_std, precision=4)} "
        f"true {TRUE_OBS_STD}\n"
        f"process noise std learnt {np.array2string(result.process_noise_std, precision=4)}\n"
        f"held-out one-step RMSE, Direct filter {np.array2string(rmse_direct, precision=4)} "
        f"(sum of RMSE/spread {score_direct:.4f})\n"
        f"held-out one-step RMSE, AR GP on z     {np.array2string(rmse_ar, precision=4)} "
        f"(sum of RMSE/spread {score_ar:.4f})"
    )
    identifiable = [0, 1, 3]
    np.testing.assert_allclose(result.obs_noise_std[identifiable],
                               np.asarray(TRUE_OBS_STD)[identifiable], rtol=0.3)
    estimate = kinematic_noise_std(Z, CONTROL_TIMESTEP, POSITION_VELOCITY_PAIRS)
    np.testing.assert_allclose(estimate, TRUE_OBS_STD, rtol=0.3)
    assert score_direct < score_ar
