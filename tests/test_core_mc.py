"""Every exact single operation of the GP/policy core against Monte Carlo.

GP moment matching at a Gaussian input, the policy's trig augmentation, RBF network and sine
squashing, the saturating cartpole cost and the unfiltered (PILCO) prediction step.

Fresh random problems from several seeds (D = 4, F = 1, d = 5; random SPD input covariances,
some singular). GP moments are Rao-Blackwellised: sample the input, use the exact GP posterior
mean and variance there. Standard errors come from 20 batch means; see ``mc_stats``.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

import algorithms.core as core
from tests.mc_stats import (
    assert_mc_agrees,
    assert_transform_moments_agree,
    batch_statistics,
    sample_cov,
    sample_gaussian,
)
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
    """Not Rao-Blackwellised: draw f(x) ~ N(mean(x), var(x)) as well."""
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
    """The criterion is sharp: dropping the linear mean's ``phi^T S phi`` covariance term is
    detected."""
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
    assert_transform_moments_agree("trig", M, V, v @ np.asarray(C), x, trig)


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
    """The RBF network part of the policy (unit amplitude, no variance term)."""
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


POLE, WIDTH = 0.2, 0.25  # the paper's cost: l = 0.2 m, sigma_c = 0.25 m
COST_SAMPLES = 1_000_000  # numpy only, cheap


def cost_state(kind: str):
    means = {"near goal": [0.05, 0.2, 0.1, -0.1], "mid swing": [0.3, 1.6, 0.5, 2.0],
             "hanging": [0.0, np.pi, 0.0, 0.0]}
    rng = np.random.default_rng(len(kind))
    return np.array(means[kind]), random_spd(rng, D, 0.1)


def cost_of_features(y: np.ndarray) -> np.ndarray:
    """The cost's definition ``c = 1 - exp(-d^2 / (2 sigma_c^2))`` with ``d^2 = (x_c - l sin th)^2
    + (l - l cos th)^2``, written on ``y = [x_c, sin th, cos th]`` (``(n, 3)``)."""
    d2 = (y[:, 0] - POLE * y[:, 1]) ** 2 + (POLE - POLE * y[:, 2]) ** 2
    return 1.0 - np.exp(-d2 / (2 * WIDTH**2))


def trig_feature_moments(m: np.ndarray, S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact mean and covariance of ``y = [x_c, sin th, cos th]`` at ``x ~ N(m, S)``, from the
    textbook Gaussian expectations ``E e^{i k th} = e^{i k m_th - k^2 v / 2}`` and Stein's lemma
    ``Cov[x_c, g(th)] = S_{x_c th} E g'(th)``."""
    m_th, v = m[1], S[1, 1]
    e_sin, e_cos = np.exp(-v / 2) * np.sin(m_th), np.exp(-v / 2) * np.cos(m_th)
    e2 = np.exp(-2 * v)
    var_sin = 0.5 * (1 - e2 * np.cos(2 * m_th)) - e_sin**2
    var_cos = 0.5 * (1 + e2 * np.cos(2 * m_th)) - e_cos**2
    cov_sc = 0.5 * e2 * np.sin(2 * m_th) - e_sin * e_cos
    c_xs, c_xc = S[0, 1] * e_cos, -S[0, 1] * e_sin
    mean = np.array([m[0], e_sin, e_cos])
    cov = np.array([[S[0, 0], c_xs, c_xc], [c_xs, var_sin, cov_sc], [c_xc, cov_sc, var_cos]])
    return mean, cov


@pytest.mark.parametrize("kind", ["near goal", "mid swing", "hanging"])
def test_cost_moments_exact_for_gaussian_features(kind):
    """The closed form is exact for a Gaussian ``y = [x_c, sin th, cos th]``.

    ``y`` is drawn from the Gaussian with the exact moments of the trig features of ``x ~ N(m,
    S)`` and the cost is evaluated from its definition (not Rao-Blackwellised; standard errors
    from 20 batch means, ``ddof = 1`` per batch for the variance). The closed form's
    ``Cov[x_c, sin th]`` and ``Cov[x_c, cos th]`` come from ``S_{x_c th}`` alone: the negative
    control zeroes it (and nothing else) and must be rejected (here by 9-31 standard errors).
    """
    m, S = cost_state(kind)
    E, Var = core.cartpole_cost_moments(m, S)
    mean_y, cov_y = trig_feature_moments(m, S)
    rng = np.random.default_rng(11)
    samples = {"c": cost_of_features(sample_gaussian(rng, mean_y, cov_y, COST_SAMPLES))}
    est_E, se_E = batch_statistics(samples, lambda s: s["c"].mean())
    est_V, se_V = batch_statistics(samples, lambda s: s["c"].var(ddof=1))
    assert_mc_agrees(f"cost E {kind}", E, est_E, se_E)
    assert_mc_agrees(f"cost Var {kind}", Var, est_V, se_V)
    S_no_cross = S.copy()
    S_no_cross[0, 1] = S_no_cross[1, 0] = 0.0  # S_{x_c th} enters only through Cov[x_c, trig]
    E_wrong, Var_wrong = core.cartpole_cost_moments(m, S_no_cross)
    with pytest.raises(AssertionError):
        assert_mc_agrees(f"WRONG cost E {kind} (no Cov[x_c, trig])", E_wrong, est_E, se_E)
    with pytest.raises(AssertionError):
        assert_mc_agrees(f"WRONG cost Var {kind} (no Cov[x_c, trig])", Var_wrong, est_V, se_V)


MIXTURE = (0.25, 0.1, 0.6)  # a scale mixture of widths (m)


@pytest.mark.parametrize("kind", ["near goal", "mid swing"])
def test_cost_mixture_moments_exact_for_gaussian_features(kind):
    """The scale mixture ``1 - (1/n) sum_i exp(-d^2 / (2 sigma_i^2))`` (a tuple ``sigma_c``):
    its closed-form mean and variance against the mixture evaluated from its definition at a
    Gaussian ``y = [x_c, sin th, cos th]``, as above. Negative control: a variance summed
    from the widths' own variances, leaving out the cross terms ``Cov[e_i, e_j]``, is rejected.
    The point cost of the mixture is the mean of the widths' point costs."""
    m, S = cost_state(kind)
    E, Var = core.cartpole_cost_moments(m, S, POLE, MIXTURE)
    mean_y, cov_y = trig_feature_moments(m, S)
    y = sample_gaussian(np.random.default_rng(12), mean_y, cov_y, COST_SAMPLES)
    d2 = (y[:, 0] - POLE * y[:, 1]) ** 2 + (POLE - POLE * y[:, 2]) ** 2
    samples = {"c": 1.0 - np.mean([np.exp(-d2 / (2 * w**2)) for w in MIXTURE], axis=0)}
    est_E, se_E = batch_statistics(samples, lambda s: s["c"].mean())
    est_V, se_V = batch_statistics(samples, lambda s: s["c"].var(ddof=1))
    assert_mc_agrees(f"mixture cost E {kind}", E, est_E, se_E)
    assert_mc_agrees(f"mixture cost Var {kind}", Var, est_V, se_V)
    singles = [core.cartpole_cost_moments(m, S, POLE, w) for w in MIXTURE]
    var_without_cross_terms = sum(v for _, v in singles) / len(MIXTURE) ** 2
    with pytest.raises(AssertionError):
        assert_mc_agrees(f"WRONG mixture Var {kind} (no cross terms)", var_without_cross_terms,
                         est_V, se_V)
    x = np.array([[0.05, 0.2, 0.1, -0.1], [0.3, 2.5, 0.0, 1.0]])
    np.testing.assert_allclose(core.cartpole_cost(x, POLE, MIXTURE),
                               np.mean([core.cartpole_cost(x, POLE, w) for w in MIXTURE], axis=0),
                               rtol=1e-12, atol=1e-15)  # 1 - mean(e) against mean(1 - e)
    one = core.cartpole_cost_moments(m, S, POLE, (WIDTH,))
    np.testing.assert_allclose(one, core.cartpole_cost_moments(m, S, POLE, WIDTH), rtol=1e-12)


def true_expected_cost(m: np.ndarray, S: np.ndarray, nodes: int = 100) -> float:
    """``E_x[c(x)]`` at ``x ~ N(m, S)`` to rounding error, from the cost's definition.

    Given ``th``, ``x_c`` is Gaussian, ``N(m_c + S_ct / S_tt (th - m_t), S_cc - S_ct^2 / S_tt)``,
    and ``E[exp(-(x_c - a)^2 / (2 sigma_c^2)) | th]`` has a closed form; the remaining
    one-dimensional integral over ``th`` is Gauss-Hermite quadrature (smooth integrand: 100
    nodes agree with 60 to 1e-16).
    """
    t, w = np.polynomial.hermite_e.hermegauss(nodes)  # weight exp(-t^2 / 2)
    th = m[1] + np.sqrt(S[1, 1]) * t
    cond_mean = m[0] + S[0, 1] / S[1, 1] * (th - m[1])
    cond_var = S[0, 0] - S[0, 1] ** 2 / S[1, 1]
    s2 = WIDTH**2 + cond_var
    g = (np.sqrt(WIDTH**2 / s2) * np.exp(-((cond_mean - POLE * np.sin(th)) ** 2) / (2 * s2))
         * np.exp(-((POLE - POLE * np.cos(th)) ** 2) / (2 * WIDTH**2)))
    return float(1.0 - np.sum(w * g) / np.sqrt(2 * np.pi))


@pytest.mark.parametrize("kind", ["near goal", "mid swing", "hanging"])
def test_cost_moments_approximate_the_true_expected_cost(kind):
    """Against the true ``E_x[c(x)]`` the trig moment matching errs by <= 0.3 %.

    The true value is computed to rounding error (:func:`true_expected_cost`), itself checked
    against a plain Monte Carlo of ``core.cartpole_cost``. Measured relative errors of the
    closed form: 9e-6 (near goal), 3.9e-4 (mid swing), 3.7e-5 (hanging).
    """
    m, S = cost_state(kind)
    E, _ = core.cartpole_cost_moments(m, S)
    true = true_expected_cost(m, S)
    assert abs(true - true_expected_cost(m, S, nodes=60)) < 1e-14
    x = sample_gaussian(np.random.default_rng(12), m, S, COST_SAMPLES)
    point = {"c": np.asarray(core.cartpole_cost(x))}
    assert_mc_agrees(f"true E[c] {kind} (quadrature vs MC)", true,
                     *batch_statistics(point, lambda s: s["c"].mean()))
    rel = abs(float(E) - true) / true
    print(f"cost {kind}: analytic {float(E):.6f} vs true {true:.6f}, rel err {rel:.1e}")
    assert rel < 3e-3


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
    """Unfiltered (PILCO) prediction with a linear policy is exact: Z = X + eps, U = W Z + c,
    GP at [X; U]."""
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
