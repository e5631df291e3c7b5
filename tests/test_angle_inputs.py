"""A dynamics GP whose kernel sees the sine and cosine of the pole angle (``angle_inputs``).

The kernel inputs ``f(v) = [x without theta, sin theta, cos theta, u]`` of ``v = [x; u]`` are
moment matched exactly (``gTrig``, ``gTrigh``) and checked against Monte Carlo here; the GP at
the resulting Gaussian is exact only when ``f(v)`` is Gaussian, i.e. when the angle is known,
so the moment-matching chain is checked against Monte Carlo with a known angle, and by exact
identities (known action, zero belief covariance, zero mean covariance) and gradient checks
otherwise.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import algorithms.core as core
from algorithms.core.trig import (
    kernel_input_moments,
    kernel_input_moments_hierarchical,
    kernel_inputs,
)
from tests.mc_stats import (
    assert_mc_agrees,
    assert_transform_moments_agree,
    batch_statistics,
    sample_cov,
    sample_gaussian,
)
from tests.problems import D, F, d, random_hyperparameters, random_spd, random_spd_correlated
from tests.test_core_mc import check_gp_moments

ANGLES = (1,)
D_F = D + 1  # kernel inputs of the state: x_c, xdot_c, thetadot, sin, cos
SAMPLES = 200_000


def angle_gp(seed: int, fitc: bool = False) -> core.GPModel:
    """A GP on ``v = [x; u]`` (``d = 5``) whose kernel runs on ``f(v)`` (6 columns), with a
    random linear mean on ``v``; data spread over two turns of the angle."""
    rng = np.random.default_rng(seed)
    V = rng.standard_normal((40, d))
    V[:, 1] = rng.uniform(-2 * np.pi, 2 * np.pi, 40)
    X = np.asarray(kernel_inputs(jnp.asarray(V), D, ANGLES))
    ell, sf2, sn2, phi, b = random_hyperparameters(rng, inputs=d + 1)
    Y = np.sin(X @ rng.standard_normal((d + 1, D))) + 0.1 * rng.standard_normal((40, D))
    if fitc:
        Xu = X[rng.choice(40, 12, replace=False)] + 0.1 * rng.standard_normal((12, d + 1))
        model = core.gp_fitc(X, Y, Xu, ell, sf2, sn2)
    else:
        model = core.gp_exact(X, Y, ell, sf2, sn2)
    return dataclasses.replace(model, phi=jnp.asarray(phi[:, :d]), b=jnp.asarray(b),
                               angle_inputs=ANGLES)


def gaussian_input(seed: int, angle_known: bool = False):
    rng = np.random.default_rng(100 + seed)
    mu = rng.normal(scale=0.5, size=d)
    mu[1] = rng.uniform(-np.pi, np.pi)
    S = random_spd(rng, d, 0.4)
    if angle_known:
        S[1, :] = 0.0
        S[:, 1] = 0.0
    return mu, S


def test_kernel_inputs_layout_and_periodic_prediction():
    v = np.array([0.3, 2.0, -0.4, 1.5, 7.0])
    f = np.asarray(kernel_inputs(jnp.asarray(v), D, ANGLES))
    np.testing.assert_allclose(f, [0.3, -0.4, 1.5, np.sin(2.0), np.cos(2.0), 7.0])
    model = angle_gp(0)
    mean, var = core.gp_predict(model, v[None])
    turned = v + np.array([0.0, 2 * np.pi, 0.0, 0.0, 0.0])
    mean_turned, var_turned = core.gp_predict(model, turned[None])
    # Periodic in theta except for the linear mean's theta column.
    np.testing.assert_allclose(mean_turned - mean, 2 * np.pi * np.asarray(model.phi)[None, :, 1],
                               atol=1e-12)
    np.testing.assert_allclose(var_turned, var, atol=1e-12)
    kernel_part = core.gp_kernel_mean(model, f[None])
    np.testing.assert_allclose(mean, kernel_part + np.asarray(model.phi) @ v + model.b,
                               atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1])
def test_kernel_input_moments_against_monte_carlo(seed):
    mu, S = gaussian_input(seed)
    S[1, 1] += 0.5  # a wide angle distribution
    mu_f, S_f, J = kernel_input_moments(jnp.asarray(mu), jnp.asarray(S), D, ANGLES)
    rng = np.random.default_rng(seed)
    v = sample_gaussian(rng, mu, S, SAMPLES)
    f = np.asarray(kernel_inputs(jnp.asarray(v), D, ANGLES))
    assert_transform_moments_agree("kernel inputs", mu_f, S_f, S @ np.asarray(J), v, f)


@pytest.mark.parametrize("seed", [0, 1])
def test_hierarchical_kernel_input_moments_against_monte_carlo(seed):
    """``g(M) = E[f(B) | M]`` over ``M ~ N(mu, S)``: its mean and covariance, and the mean of
    the exact per-belief ``Cov[f(B) | M]`` (Rao-Blackwellised)."""
    rng = np.random.default_rng(200 + seed)
    mu = rng.normal(scale=0.5, size=d)
    S = random_spd_correlated(rng, d, 0.3)
    V = np.zeros((d, d))
    V[:D, :D] = random_spd_correlated(rng, D, 0.3)
    mu_f, S_f, V_f, J = (np.asarray(a) for a in kernel_input_moments_hierarchical(
        jnp.asarray(mu), jnp.asarray(S), jnp.asarray(V), D, ANGLES))
    M = sample_gaussian(rng, mu, S, SAMPLES)
    per_belief = jax.jit(jax.vmap(lambda m: kernel_input_moments(m, jnp.asarray(V), D, ANGLES)))
    g, cov_given_M, J_given_M = (np.asarray(a) for a in per_belief(jnp.asarray(M)))
    samples = {"g": g, "c": cov_given_M, "M": M, "JV": J_given_M}
    assert_mc_agrees("mu_f", mu_f, *batch_statistics(samples, lambda s: s["g"].mean(0)))
    assert_mc_agrees("S_f", S_f, *batch_statistics(samples, lambda s: sample_cov(s["g"])))
    assert_mc_agrees("V_f", V_f, *batch_statistics(samples, lambda s: s["c"].mean(0)))
    # J is E[df/dv] at N(mu, S + V): S J = Cov[M, g(M)] (Stein, as E_M E[df/dv | M]).
    assert_mc_agrees("S J", S @ J, *batch_statistics(samples, lambda s: sample_cov(s["M"], s["g"])))
    assert np.allclose(V_f[-F:], 0.0) and np.allclose(V_f[:, -F:], 0.0)  # known action stays


@pytest.mark.parametrize("fitc", [False, True])
@pytest.mark.parametrize("seed", [0, 1])
def test_gp_moments_with_a_known_angle_against_monte_carlo(seed, fitc):
    """With the angle known the kernel inputs are Gaussian and the moments exact."""
    model = angle_gp(seed, fitc)
    mu, S = gaussian_input(seed, angle_known=True)
    check_gp_moments(f"angle inputs seed={seed} fitc={fitc}", model, mu, S, seed)


def test_monte_carlo_sees_kernel_inputs_out_of_order(monkeypatch):
    """The MC check above fails when the moments' kernel inputs are laid out differently from
    the points' (sin and cos swapped): the test can fail."""
    import algorithms.core.moments as moments

    def swapped(mu, S, state_dim, angle_inputs):
        mean, cov, J = kernel_input_moments(mu, S, state_dim, angle_inputs)
        order = np.array([0, 1, 2, 4, 3, 5])
        return mean[order], cov[np.ix_(order, order)], J[:, order]

    model = angle_gp(0)
    mu, S = gaussian_input(0, angle_known=True)
    monkeypatch.setattr(moments, "kernel_input_moments", swapped)
    with pytest.raises(AssertionError, match="differs from MC"):
        check_gp_moments("sin and cos swapped", model, mu, S, 0)


@pytest.mark.parametrize("seed", [0, 1])
def test_known_action_equals_the_zero_action_block(seed):
    model = angle_gp(seed)
    mu, S = gaussian_input(seed)
    m, V, u = mu[:D], S[:D, :D], mu[D:]
    block = np.zeros((d, d))
    block[:D, :D] = V
    M1, S1, C1 = core.gp_moments_known_action(model, m, V, u)
    M2, S2, C2 = core.gp_moments(model, mu, block)
    np.testing.assert_allclose(M1, M2, atol=1e-11)
    np.testing.assert_allclose(S1, S2, atol=1e-11)
    np.testing.assert_allclose(C1, np.asarray(C2)[:D], atol=1e-10)


@pytest.mark.parametrize("seed", [0, 1])
def test_hierarchical_identities(seed):
    """``V = 0``: ``Sigma^m + Vbar`` is the standard covariance at ``N(mu, S)`` and ``Vbar`` the
    diagonal expected GP variance (the standard covariance of the model with ``G = 0`` less
    ``s^2``). ``S = 0``: one belief, ``Sigma^m = 0`` and ``Vbar`` the standard covariance at
    ``N(mu, V)``."""
    model = angle_gp(seed)
    mu, S = gaussian_input(seed)
    rng = np.random.default_rng(300 + seed)
    V = np.zeros((d, d))
    V[:D, :D] = random_spd_correlated(rng, D, 0.3)
    M, Sig, Vbar, C = (np.asarray(a) for a in core.gp_moments_hierarchical(
        model, mu, S, np.zeros((d, d))))
    M0, S0, C0 = core.gp_moments(model, mu, S)
    mean_only = dataclasses.replace(model, variance_matrix=jnp.zeros_like(model.variance_matrix))
    _, S_mean, _ = core.gp_moments(mean_only, mu, S)
    np.testing.assert_allclose(M, M0, atol=1e-10)
    np.testing.assert_allclose(C, C0, atol=1e-10)
    np.testing.assert_allclose(Sig + Vbar, S0, atol=1e-10)
    np.testing.assert_allclose(Sig, np.asarray(S_mean) - np.diag(model.signal_var), atol=1e-10)
    np.testing.assert_allclose(Vbar, np.diag(np.diag(Vbar)), atol=1e-10)
    M, Sig, Vbar, _ = core.gp_moments_hierarchical(model, mu, np.zeros((d, d)), V)
    M0, S0, _ = core.gp_moments(model, mu, V)
    np.testing.assert_allclose(M, M0, atol=1e-10)
    np.testing.assert_allclose(Sig, 0.0, atol=1e-10)
    np.testing.assert_allclose(Vbar, S0, atol=1e-10)


def test_hierarchical_with_a_known_angle_against_monte_carlo():
    """The hierarchical step is exact when the angle is known in every belief: ``mu^m``,
    ``Sigma^m`` and ``Vbar`` against the per-belief standard moments at sampled means
    (Rao-Blackwellised)."""
    model = angle_gp(2)
    mu, S = gaussian_input(2, angle_known=True)
    rng = np.random.default_rng(400)
    V = np.zeros((d, d))
    V[:D, :D] = random_spd_correlated(rng, D, 0.3)
    V[1, :] = 0.0
    V[:, 1] = 0.0
    mu_m, Sig_m, Vbar, _ = (np.asarray(a) for a in core.gp_moments_hierarchical(model, mu, S, V))
    M = sample_gaussian(rng, mu, S, SAMPLES // 4)
    per_belief = jax.jit(jax.vmap(lambda m: core.gp_moments(model, m, jnp.asarray(V))[:2]))
    means, covs = (np.asarray(a) for a in per_belief(jnp.asarray(M)))
    samples = {"m": means, "c": covs}
    assert_mc_agrees("mu^m", mu_m, *batch_statistics(samples, lambda s: s["m"].mean(0)))
    assert_mc_agrees("Sigma^m", Sig_m, *batch_statistics(samples, lambda s: sample_cov(s["m"])))
    assert_mc_agrees("Vbar", Vbar, *batch_statistics(samples, lambda s: s["c"].mean(0)))


def _sym(B):
    return 0.5 * (B + B.T)


def _flat(outputs):
    return jnp.concatenate([jnp.ravel(o) for o in outputs])


def test_gradients_with_angle_inputs():
    model = angle_gp(3)
    mu, S = gaussian_input(3)
    V = np.zeros((d, d))
    V[:D, :D] = random_spd(np.random.default_rng(5), D, 0.2)
    tolerances = dict(order=1, modes=["rev"], atol=1e-6, rtol=1e-6, eps=1e-6)
    check_grads(jax.jit(lambda m, B: _flat(core.gp_moments(model, m, _sym(B)))), (mu, S),
                **tolerances)
    check_grads(jax.jit(lambda m, B, C: _flat(core.gp_moments_hierarchical(
        model, m, _sym(B), _sym(C)))), (mu, S, V), **tolerances)
    check_grads(jax.jit(lambda m, B: _flat(core.gp_moments_known_action(
        model, m, _sym(B), jnp.asarray(mu[D:])))), (mu[:D], S[:D, :D]), **tolerances)

    def of_parameters(lengthscales, inputs, beta):
        changed = dataclasses.replace(model, lengthscales=lengthscales, inputs=inputs, beta=beta)
        return _flat(core.gp_moments(changed, mu, S))

    check_grads(jax.jit(of_parameters), (model.lengthscales, model.inputs, model.beta),
                **tolerances)


def _small_cartpole_data(episodes: int = 3, steps: int = 12, seed: int = 5):
    from harness.runs.simulate import random_policy_trajectories

    Z, U, _ = random_policy_trajectories(episodes, steps=steps, noise_factor=3.0, seed=seed)
    return Z, U


def test_direct_training_with_angle_inputs_and_its_warm_starts():
    """The Direct method learns a model whose kernel sees sin and cos of theta: its objective at
    the result is the compiled one's, its warm starts (continue, refresh) run, and a warm start
    across angle conventions is refused."""
    from algorithms.core.direct_config import DirectConfig
    from algorithms.core.direct_coordinates import direct_loss_and_gradient
    from algorithms.core.direct_init import DirectStart, DirectWarmStart
    from algorithms.core.direct_params import DirectData
    from algorithms.core.direct_train import train_direct
    from algorithms.core.train import GPTrainConfig

    Z, U = _small_cartpole_data()
    ar = GPTrainConfig(kind="fitc", num_inducing=8, restarts=1, max_iterations=20)
    config = DirectConfig(max_iterations=6, ar_config=ar, angle_inputs=ANGLES)
    m0, S0 = np.array([0.0, np.pi, 0.0, 0.0]), 0.04 * np.eye(4)
    result = train_direct(Z, U, config, m0=m0, S0=S0, start=DirectStart(seed=1))
    assert result.model.angle_inputs == ANGLES and result.ar_model.angle_inputs == ANGLES
    assert result.pseudo_inputs.shape == (8, d + 1)
    assert result.model.phi.shape == (D, d)
    assert result.final_loss < result.loss_history[0]
    data = DirectData(Z, U, m0, S0)
    loss, _ = direct_loss_and_gradient(result.params, result.pseudo_inputs, data, config)
    assert float(loss) == pytest.approx(result.final_loss, rel=1e-9)
    # The raw-angle objective of the same parameters cannot even be formed (other shapes).
    with pytest.raises((TypeError, ValueError)):
        direct_loss_and_gradient(result.params, result.pseudo_inputs, data,
                                 DirectConfig(max_iterations=6, ar_config=ar))
    for refresh in (False, True):
        warm = DirectWarmStart(result.params, result.model, refresh_pseudo_inputs=refresh)
        again = train_direct(Z, U, config, m0=m0, S0=S0,
                             start=DirectStart(seed=2, warm_start=warm))
        assert again.model.angle_inputs == ANGLES
        assert np.isfinite(again.final_loss)
        if not refresh:
            # The warm start begins near where the earlier fit ended (its pseudo-targets are
            # that model's smoothed predictions at the pseudo-inputs), far below a fresh start.
            gap = abs(again.loss_history[0] - result.final_loss)
            assert gap < 0.05 * abs(result.loss_history[0] - result.final_loss)
    with pytest.raises(ValueError, match="angle inputs"):
        train_direct(Z, U, DirectConfig(max_iterations=2, ar_config=ar), m0=m0, S0=S0,
                     start=DirectStart(warm_start=DirectWarmStart(result.params, result.model,
                                                                  False)))


@pytest.mark.parametrize("method", ["direct", "fitc"])
def test_learnt_dynamics_with_trig_angle_inputs_round_trip_a_checkpoint(tmp_path, method):
    from algorithms.checkpoint import CheckpointContent, load_checkpoint, write_checkpoint
    from algorithms.dynamics import DynamicsConfig, TrajectoryData, learn_dynamics
    from algorithms.policy import PolicyConfig, initial_policy_params
    from algorithms.problem import ControlProblem

    Z, U = _small_cartpole_data()
    problem = ControlProblem(horizon=12)
    config = DynamicsConfig(method=method, num_inducing=8, iterations=3, ar_iterations=10,
                            angle_inputs="trig")
    fit = learn_dynamics(TrajectoryData(Z, U), problem, config)
    assert fit.dynamics.model.angle_inputs == ANGLES
    params = initial_policy_params(problem, PolicyConfig(num_basis=5), 0)
    path = write_checkpoint(tmp_path / "c.npz", CheckpointContent(
        episode=1, method="pilco", controller="raw", problem=problem, policy_params=params,
        dynamics=fit.dynamics, direct_params=fit.direct_params))
    loaded = load_checkpoint(path).dynamics.model
    assert loaded.angle_inputs == ANGLES
    v = jnp.asarray(np.concatenate([Z[0, :4], U[0, :4]], axis=1))
    np.testing.assert_array_equal(np.asarray(core.gp_predict(loaded, v)[0]),
                                  np.asarray(core.gp_predict(fit.dynamics.model, v)[0]))
    with pytest.raises(ValueError, match="angle_inputs"):
        DynamicsConfig(angle_inputs="sine")


def _turned(v: np.ndarray, turns: int) -> np.ndarray:
    out = np.array(v)
    out[:, ANGLES[0]] += 2 * np.pi * turns
    return out


def test_periodic_angle_inputs_learn_a_model_periodic_in_the_angle():
    """``angle_inputs="periodic"``: the Direct fit (fresh, then warm-continued) keeps the linear
    mean's angle column at the prior's while the other columns are learnt, so the model's
    prediction one turn on is its prediction plus the turn in the angle alone. With ``"trig"``
    (the negative control) the angle column is learnt and the prediction is not periodic."""
    from algorithms.dynamics import DynamicsConfig, FitStart, TrajectoryData, learn_dynamics
    from algorithms.problem import ControlProblem

    Z, U = _small_cartpole_data()
    problem = ControlProblem(horizon=12)
    prior_column = problem.euler_mean()[:, ANGLES[0]]
    v = np.concatenate([Z[0, :6], U[0, :6]], axis=1)
    shift = np.zeros(D)
    shift[ANGLES[0]] = 2 * np.pi
    deviations = {}
    for angle_inputs in ("periodic", "trig"):
        config = DynamicsConfig(num_inducing=8, iterations=15, warm_iterations=5,
                                ar_iterations=10, fresh_fits=1, angle_inputs=angle_inputs)
        first = learn_dynamics(TrajectoryData(Z[:2], U[:2]), problem, config, FitStart(seed=1))
        fit = learn_dynamics(TrajectoryData(Z, U), problem, config,
                             FitStart(first, seed=2, fit_index=1))
        assert fit.report["warm_start"] == "continue"
        for model in (first.dynamics.model, fit.dynamics.model):
            phi = np.asarray(model.phi)
            others = np.delete(phi, ANGLES[0], axis=1)
            assert np.max(np.abs(others - np.delete(problem.euler_mean(), ANGLES[0], axis=1))
                          ) > 1e-4  # the rest of the linear mean is learnt
            deviation = np.max(np.abs(phi[:, ANGLES[0]] - prior_column))
            mean, var = (np.asarray(a) for a in core.gp_predict(model, jnp.asarray(v)))
            for turns in (1, -2):
                mean_t, var_t = (np.asarray(a) for a in
                                 core.gp_predict(model, jnp.asarray(_turned(v, turns))))
                gap = np.max(np.abs(mean_t - (mean + turns * shift)))
                deviations.setdefault(angle_inputs, []).append((deviation, gap))
                if angle_inputs == "periodic":
                    assert deviation == 0.0
                    np.testing.assert_allclose(mean_t, mean + turns * shift, rtol=0, atol=1e-9)
                    np.testing.assert_allclose(var_t, var, rtol=1e-9, atol=1e-12)
    assert all(deviation > 1e-4 and gap > 1e-3 for deviation, gap in deviations["trig"])


def test_held_mean_columns_must_lie_inside_the_inputs():
    from algorithms.core.direct_config import DirectConfig
    from algorithms.core.direct_train import train_direct
    from algorithms.core.train import GPTrainConfig

    Z, U = _small_cartpole_data(episodes=2, steps=8)
    ar = GPTrainConfig(kind="fitc", num_inducing=6, max_iterations=5)
    with pytest.raises(ValueError, match="held_mean_columns"):
        DirectConfig(held_mean_columns=(-1,))
    with pytest.raises(ValueError, match="held_mean_columns"):
        train_direct(Z, U, DirectConfig(max_iterations=1, ar_config=ar, held_mean_columns=(9,)),
                     m0=np.zeros(D), S0=np.eye(D))
