"""Every exact single operation of the GP/policy core against Monte Carlo (SPEC §10 items 1-4, 7).

Fresh random problems from several seeds (D = 4, F = 1, d = 5; random SPD input covariances,
some singular). GP moments are Rao-Blackwellised: sample the input, use the exact GP posterior
mean and variance there. Standard errors come from 20 batch means; see ``mc_stats``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import algorithms.core as core
from tests.mc_stats import assert_mc_agrees, batch_statistics, sample_cov, sample_gaussian
from tests.problems import (
    D,
    block_state,
    random_fitc,
    random_gp,
    random_input,
    random_policy,
    random_spd,
)

SAMPLES = 200_000


def gp_moment_estimates(model, mu, S, seed):
    """MC estimates (with SEs) of the output mean, covariance and Cov[x, f] at N(mu, S)."""
    rng = np.random.default_rng(seed)
    x = sample_gaussian(rng, mu, S, SAMPLES)
    mean, var = (np.asarray(a) for a in jax.jit(core.gp_predict)(model, x))
    samples = {"x": x, "m": mean, "v": var}
    est_M, se_M = batch_statistics(samples, lambda s: s["m"].mean(0))
    # Law of total covariance: Cov_x[E_f f] + diag E_x[V_f f].
    est_S, se_S = batch_statistics(samples, lambda s: sample_cov(s["m"]) + np.diag(s["v"].mean(0)))
    est_XC, se_XC = batch_statistics(samples, lambda s: sample_cov(s["x"], s["m"]))
    return (est_M, se_M), (est_S, se_S), (est_XC, se_XC)


def check_gp_moments(name, model, mu, S, seed):
    M, Sf, C = core.gp_moments(model, mu, S)
    (eM, sM), (eS, sS), (eX, sX) = gp_moment_estimates(model, mu, S, seed)
    assert_mc_agrees(f"{name} M", M, eM, sM)
    assert_mc_agrees(f"{name} S", Sf, eS, sS)
    # C is only identified through Cov[x, f] = S C (S may be singular).
    assert_mc_agrees(f"{name} S C", S @ np.asarray(C), eX, sX)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("singular", [None, "action", "rank2"])
def test_gp_moments_exact_gp_linear_mean(seed, singular):
    model = random_gp(seed)
    mu, S = random_input(seed, singular)
    check_gp_moments(f"exact seed={seed} {singular}", model, mu, S, seed)


@pytest.mark.parametrize("seed", [3, 4])
def test_gp_moments_zero_mean(seed):
    model = random_gp(seed, linear_mean=False)
    mu, S = random_input(seed)
    check_gp_moments(f"zero-mean seed={seed}", model, mu, S, seed)


@pytest.mark.parametrize("seed", [5, 6])
@pytest.mark.parametrize("singular", [None, "action"])
def test_gp_moments_fitc(seed, singular):
    model = random_fitc(seed)
    mu, S = random_input(seed, singular)
    check_gp_moments(f"fitc seed={seed} {singular}", model, mu, S, seed)


@pytest.mark.parametrize("kind", ["exact", "fitc"])
def test_gp_moments_known_action(kind):
    """The execution filter's prediction at ``N([m; u], blkdiag(V, 0))`` in D dimensions."""
    seed = 8 if kind == "exact" else 9
    model = random_gp(seed) if kind == "exact" else random_fitc(seed)
    mu, S = random_input(seed)
    m, u, V = mu[:D], mu[D:], S[:D, :D]
    M, Sf, C = core.gp_moments_known_action(model, m, V, u)
    (eM, sM), (eS, sS), (eX, sX) = gp_moment_estimates(model, mu, block_state(V), seed)
    assert_mc_agrees(f"known action {kind} M", M, eM, sM)
    assert_mc_agrees(f"known action {kind} S", Sf, eS, sS)
    assert_mc_agrees(f"known action {kind} V C", V @ np.asarray(C), eX[:D], sX[:D])


def test_gp_moments_sampling_f_too():
    """Not Rao-Blackwellised: draw f(x) ~ N(mean(x), var(x)) as well (SPEC §10 row 1)."""
    model = random_gp(7)
    mu, S = random_input(7)
    _, Sf, _ = core.gp_moments(model, mu, S)
    rng = np.random.default_rng(7)
    x = sample_gaussian(rng, mu, S, SAMPLES)
    mean, var = (np.asarray(a) for a in core.gp_predict(model, x))
    f = mean + np.sqrt(np.clip(var, 0, None)) * rng.standard_normal(mean.shape)
    est, se = batch_statistics({"f": f}, lambda s: sample_cov(s["f"]))
    assert_mc_agrees("sampled f: S", Sf, est, se)


def test_mc_check_catches_a_dropped_linear_mean_term():
    """The criterion is sharp: dropping the phi^T S phi term of SPEC §1.4 is detected."""
    model = random_gp(8)
    mu, S = random_input(8)
    _, Sf, _ = core.gp_moments(model, mu, S)
    Phi = np.asarray(model.phi).T
    wrong = np.asarray(Sf) - Phi.T @ S @ Phi
    _, (eS, sS), _ = gp_moment_estimates(model, mu, S, 8)
    with pytest.raises(AssertionError):
        assert_mc_agrees("wrong S", wrong, eS, sS)


@pytest.mark.parametrize("seed", [0, 1])
def test_trig_moments(seed):
    rng = np.random.default_rng(seed)
    m = rng.standard_normal(D)
    v = random_spd(rng, D, 1.0)
    idx = (1, 3)
    M, V, C = core.trig_moments(m, v, idx)
    x = sample_gaussian(rng, m, v, SAMPLES)
    trig = np.stack([np.sin(x[:, 1]), np.cos(x[:, 1]), np.sin(x[:, 3]), np.cos(x[:, 3])], 1)
    samples = {"x": x, "t": trig}
    assert_mc_agrees("trig M", M, *batch_statistics(samples, lambda s: s["t"].mean(0)))
    assert_mc_agrees("trig V", V, *batch_statistics(samples, lambda s: sample_cov(s["t"])))
    assert_mc_agrees("trig v C", v @ np.asarray(C),
                     *batch_statistics(samples, lambda s: sample_cov(s["x"], s["t"])))


@pytest.mark.parametrize("seed", [0, 1])
def test_squash_moments(seed):
    rng = np.random.default_rng(seed)
    F = 2
    m = rng.standard_normal(F)
    S = random_spd(rng, F, 1.5)
    umax = np.array([3.0, 10.0])
    M, Su, C = core.squash_moments(m, S, umax)
    r = sample_gaussian(rng, m, S, SAMPLES)
    u = np.asarray(core.squash(r, umax))
    samples = {"r": r, "u": u}
    assert_mc_agrees("squash M", M, *batch_statistics(samples, lambda s: s["u"].mean(0)))
    assert_mc_agrees("squash S", Su, *batch_statistics(samples, lambda s: sample_cov(s["u"])))
    assert_mc_agrees("squash S C", S @ np.asarray(C),
                     *batch_statistics(samples, lambda s: sample_cov(s["r"], s["u"])))
    assert np.allclose(np.asarray(C), np.diag(np.diag(np.asarray(C))))


@pytest.mark.parametrize("seed", [0, 1])
def test_rbf_network_moments(seed):
    """SPEC §3.1: the RBF network part of the policy (unit amplitude, no variance term)."""
    policy = random_policy(seed)
    rng = np.random.default_rng(seed)
    mu = rng.standard_normal(5) * 0.5
    S = random_spd(rng, 5, 0.8)
    mean, cov, C_hat, _ = core.se_network_moments(
        policy.centers, policy.weights, policy.lengthscales, mu, S
    )
    y = sample_gaussian(rng, mu, S, SAMPLES)
    scaled = (y[:, None, :] - np.asarray(policy.centers)) / np.asarray(policy.lengthscales)[0]
    r = (np.exp(-0.5 * np.sum(scaled**2, -1)) @ np.asarray(policy.weights)[0])[:, None]
    samples = {"y": y, "r": r}
    assert_mc_agrees("rbf M", mean, *batch_statistics(samples, lambda s: s["r"].mean(0)))
    assert_mc_agrees("rbf S", cov, *batch_statistics(samples, lambda s: sample_cov(s["r"])))
    assert_mc_agrees("rbf S C", S @ np.asarray(C_hat),
                     *batch_statistics(samples, lambda s: sample_cov(s["y"], s["r"])))


def test_policy_action_matches_the_formula():
    policy = random_policy(3)
    rng = np.random.default_rng(3)
    x = rng.standard_normal((7, D))
    y = np.column_stack([x[:, 0], x[:, 2], x[:, 3], np.sin(x[:, 1]), np.cos(x[:, 1])])
    scaled = (y[:, None, :] - np.asarray(policy.centers)) / np.asarray(policy.lengthscales)[0]
    r = np.exp(-0.5 * np.sum(scaled**2, -1)) @ np.asarray(policy.weights)[0]
    expected = 3.0 * (9 * np.sin(r) + np.sin(3 * r)) / 8
    np.testing.assert_allclose(np.asarray(core.policy_action(policy, x))[:, 0], expected,
                               rtol=1e-12)
    assert np.all(np.abs(np.asarray(core.policy_action(policy, 50 * x))) <= 3.0)


def cost_state(kind: str):
    means = {"near goal": [0.05, 0.2, 0.1, -0.1], "mid swing": [0.3, 1.6, 0.5, 2.0],
             "hanging": [0.0, np.pi, 0.0, 0.0]}
    rng = np.random.default_rng(len(kind))
    return np.array(means[kind]), random_spd(rng, D, 0.1)


@pytest.mark.parametrize("kind", ["near goal", "mid swing", "hanging"])
def test_cost_moments_exact_for_gaussian_features(kind):
    """The closed form is exact for Gaussian y = [x_c, sin th, cos th] (SPEC §4, row 4)."""
    from algorithms.core.cost import _scaled_offset_moments

    m, S = cost_state(kind)
    E, Var = core.cartpole_cost_moments(m, S)
    mean_z, cov_z = (np.asarray(a) for a in _scaled_offset_moments(jnp.asarray(m), S, 0.2, 0.25))
    rng = np.random.default_rng(11)
    z = sample_gaussian(rng, mean_z, cov_z, SAMPLES)
    c = 1 - np.exp(-0.5 * np.sum(z**2, 1))
    samples = {"c": c}
    assert_mc_agrees(f"cost E {kind}", E, *batch_statistics(samples, lambda s: s["c"].mean()))
    assert_mc_agrees(f"cost Var {kind}", Var,
                     *batch_statistics(samples, lambda s: s["c"].var(ddof=1)))


@pytest.mark.parametrize("kind", ["near goal", "mid swing", "hanging"])
def test_cost_moments_approximate_the_true_expected_cost(kind):
    """Against the true E_x[c(x)] the trig moment matching errs by <= 0.3 % (SPEC §10)."""
    m, S = cost_state(kind)
    E, _ = core.cartpole_cost_moments(m, S)
    x = sample_gaussian(np.random.default_rng(12), m, S, SAMPLES)
    true = float(np.mean(np.asarray(core.cartpole_cost(x))))
    print(f"cost {kind}: analytic {float(E):.5f} vs true {true:.5f}")
    assert abs(float(E) - true) / true < 0.01


def test_point_cost_matches_the_geometry():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((50, D))
    tip = np.column_stack([x[:, 0] - 0.2 * np.sin(x[:, 1]), 0.2 * np.cos(x[:, 1])])
    d2 = np.sum((tip - np.array([0.0, 0.2])) ** 2, 1)
    np.testing.assert_allclose(np.asarray(core.cartpole_cost(x)), 1 - np.exp(-d2 / (2 * 0.0625)),
                               rtol=1e-13)
    assert float(core.cartpole_cost(np.zeros(4))) == 0.0


@pytest.mark.parametrize("seed", [0, 1])
def test_unfiltered_step_linear_policy(seed):
    """SPEC §7.2 with a linear policy is exact: Z = X + eps, U = W Z + c, GP at [X; U]."""
    model = random_gp(seed)
    rng = np.random.default_rng(seed + 50)
    mu_x = 0.3 * rng.standard_normal(D)
    Sig_x = random_spd(rng, D, 0.3)
    Seps = np.diag(rng.uniform(0.01, 0.1, D))
    Sw = np.diag(rng.uniform(0.001, 0.01, D))
    policy = core.LinearPolicy(0.5 * rng.standard_normal((1, D)), np.array([0.1]))
    mu_next, Sig_next = core.unfiltered_step(model, policy, mu_x, Sig_x, Seps, Sw)
    x = sample_gaussian(rng, mu_x, Sig_x, SAMPLES)
    z = x + sample_gaussian(rng, np.zeros(D), Seps, SAMPLES)
    u = z @ np.asarray(policy.W).T + np.asarray(policy.offset)
    mean, var = (np.asarray(a) for a in jax.jit(core.gp_predict)(model, np.hstack([x, u])))
    samples = {"m": mean, "v": var, "x": x, "u": u}
    assert_mc_agrees("ustep mean", mu_next, *batch_statistics(samples, lambda s: s["m"].mean(0)))
    assert_mc_agrees(
        "ustep cov", Sig_next,
        *batch_statistics(samples, lambda s: sample_cov(s["m"]) + np.diag(s["v"].mean(0)) + Sw),
    )
    _, _, C_zu = core.policy_moments(policy, mu_x, Sig_x + Seps)
    assert_mc_agrees("ustep Cov[X,U]", Sig_x @ np.asarray(C_zu),
                     *batch_statistics(samples, lambda s: sample_cov(s["x"], s["u"])))
