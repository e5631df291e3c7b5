"""Deterministic identities of the belief computations of filtered prediction.

The formulas are those of McAllister & Rasmussen (2017), "Data-Efficient Reinforcement Learning
in Continuous State-Action Gaussian-POMDPs" (Filtered PILCO): the filter update of execution
(eqs. 2-4), the update of a distribution over beliefs (eq. 7) and the GP prediction at a
hierarchically uncertain input ``B | M ~ N(M, V)``, ``M ~ N(mu, S)`` (eqs. 5-10). These are
algebraic facts, so they hold to rounding error (tolerance 1e-12 relative to the size of the
quantity).

What each identity can catch in the hierarchical GP step. Its covariance of the belief mean is
``Sigma^m = s_a^2 s_b^2 [beta_a^T Qhat^{ab} beta_b - ...]`` with ``Qhat^{ab}_ij = c_a c_b
Q_ij(Lambda_a + V, Lambda_b + V; mu, S)`` and the prefactors ``c_a = |Lambda_a^{-1} V +
I|^{-1/2}``; the expected belief covariance is ``Vbar = s_a^2 s_b^2 beta_a^T (Qtilde^{ab} -
Qhat^{ab}) beta_b + ...``, ``Qtilde`` taken with the standard widths at ``S + V``.

* Identity 1 (law of total variance: ``mu^m``, ``Sigma^m + Vbar`` and ``C`` equal standard
  moment matching at ``N(mu, S + V)``) does NOT test ``Qhat``: ``Qhat`` cancels in
  ``Sigma^m + Vbar``, so a wrong ``Qhat`` (missing prefactors, wrong widths) leaves it intact.
  It checks the mean, ``C`` and the total only.
* Identity 2 (``V = 0``) has ``c_a = 1`` and ``Lambda_a + V = Lambda_a``: it checks the split
  into ``Cov[posterior mean]`` and the expected variance, not the prefactors.
* Identity 3 (``S = 0``: ``Sigma^m = 0`` and ``Vbar`` equal to the execution formula at
  ``N(mu, V)``) does test ``Qhat``: at ``S = 0``, ``Qhat^{ab}_ij = c_a c_b k_ai k_bj`` must
  equal ``qhat_ai qhat_bj``, which holds only with the prefactors and the widths
  ``Lambda + V``.
* :func:`test_belief_mean_covariance_is_the_covariance_of_the_per_belief_mean` checks
  ``Sigma^m`` and ``Vbar`` at a general ``S`` against an independent route (the standard moment
  code applied to the per-belief prediction, an RBF network), which also catches a missing
  ``c_a c_b``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import algorithms.core as core
import tests.mc_stats as mc
from tests.problems import D, F, block_state, d, random_prior_gp, random_spd_correlated

SEEDS = (0, 1, 2)
RTOL = 1e-12


def assert_close(actual, expected, what: str, rtol: float = RTOL, scale: float | None = None):
    """``||actual - expected||_max <= rtol * max(||expected||_max, scale, tiny)``."""
    actual = np.asarray(actual, dtype=np.float64)
    expected = np.asarray(expected, dtype=np.float64)
    assert actual.shape == expected.shape, f"{what}: shape {actual.shape} vs {expected.shape}"
    ref = max(float(np.max(np.abs(expected))) if expected.size else 0.0, scale or 0.0, 1e-300)
    err = float(np.max(np.abs(actual - expected))) if expected.size else 0.0
    assert err <= rtol * ref, f"{what}: max abs error {err:.3e} > {rtol:.0e} * {ref:.3e}"


def hierarchical_problem(seed: int, full_V: bool = False):
    """``(mu, S, V)`` of a hierarchical input: ``S`` full SPD, ``V`` with a zero action block
    (or a full SPD ``V`` when ``full_V``)."""
    rng = np.random.default_rng(1000 + seed)
    mu = rng.normal(scale=0.5, size=d)
    S = random_spd_correlated(rng, d, 0.3)
    if full_V:
        V = random_spd_correlated(rng, d, 0.2)
    else:
        V = block_state(random_spd_correlated(rng, D, 0.2))
    return mu, S, V


MODELS = [(seed, fitc) for seed in SEEDS for fitc in (False, True)]


@pytest.fixture(scope="module")
def models():
    return {key: random_prior_gp(key[0], fitc=key[1]) for key in MODELS}


@pytest.mark.parametrize("full_V", [False, True])
@pytest.mark.parametrize("key", MODELS)
def test_identity1_total_variance(models, key, full_V):
    """Identity 1 (law of total variance): ``mu^m``, ``Sigma^m + Vbar`` and ``C`` equal
    standard moment matching at ``N(mu, S + V)``.

    ``Qhat`` (and so its ``c_a c_b`` prefactors) cancels in ``Sigma^m + Vbar``: this test
    cannot see them; identity 3 and the per-belief-mean test below can."""
    model = models[key]
    mu, S, V = hierarchical_problem(key[0], full_V)
    mu_m, Sig_m, Vbar, C = mc.gp_moments_hierarchical(model, mu, S, V)
    M_std, S_std, C_std = mc.gp_moments(model, mu, S + V)
    assert_close(mu_m, M_std, "mu^m")
    assert_close(np.asarray(Sig_m) + np.asarray(Vbar), S_std, "Sigma^m + Vbar")
    assert_close(C, C_std, "C")
    # Sanity: the split is non-trivial (both parts carry a sizeable share of the total).
    assert np.trace(Sig_m) > 0.05 * np.trace(S_std) and np.trace(Vbar) > 0.05 * np.trace(S_std)


@pytest.mark.parametrize("key", MODELS)
def test_identity2_zero_belief_covariance(models, key):
    """Identity 2, ``V = 0``: ``Vbar`` is the diagonal expected GP variance, ``Sigma^m`` the
    covariance of the posterior mean, and ``Sigma^m + Vbar`` the standard covariance.

    The reference split comes from the standard formula applied to the same model with
    ``G = 0`` (a deterministic RBF network: its covariance is ``Cov[mean] + diag(s^2)``).
    """
    model = models[key]
    mu, S, _ = hierarchical_problem(key[0])
    mu_m, Sig_m, Vbar, C = mc.gp_moments_hierarchical(model, mu, S, np.zeros((d, d)))
    M_std, S_std, C_std = mc.gp_moments(model, mu, S)
    mean_only = dataclasses.replace(model, variance_matrix=np.zeros_like(model.variance_matrix))
    _, S_mean, _ = mc.gp_moments(mean_only, mu, S)
    sf2 = np.asarray(model.signal_var)
    scale = float(np.max(np.abs(S_std)))
    assert_close(mu_m, M_std, "mu^m")
    assert_close(C, C_std, "C")
    assert_close(np.asarray(Sig_m) + np.asarray(Vbar), S_std, "Sigma^m + Vbar")
    assert_close(Sig_m, np.asarray(S_mean) - np.diag(sf2), "Sigma^m = Cov[posterior mean]",
                 scale=scale)
    expected_var = np.asarray(S_std) - np.asarray(S_mean) + np.diag(sf2)
    assert_close(Vbar, np.diag(np.diag(expected_var)), "Vbar = diag E[var]", scale=scale)
    assert np.all(np.diag(Vbar) > 0)


@pytest.mark.parametrize("key", MODELS)
def test_identity3_zero_mean_covariance(models, key):
    """Identity 3, ``S = 0``: ``Sigma^m = 0`` and ``Vbar`` (and ``mu^m``, ``C``) equal the
    execution formula ``gp_moments`` at ``N(mu, V)`` (the paper's eqs. 2-4 prediction).

    At ``S = 0`` the belief mean is fixed, so ``Sigma^m = 0`` needs ``c_a c_b Q(Lambda_a + V,
    Lambda_b + V; mu, 0) = qhat_a qhat_b^T``: without the prefactors ``c_a c_b`` (or with the
    widths ``Lambda`` instead of ``Lambda + V``) this fails."""
    model = models[key]
    mu, _, V = hierarchical_problem(key[0])
    mu_m, Sig_m, Vbar, C = mc.gp_moments_hierarchical(model, mu, np.zeros((d, d)), V)
    M_exec, V_exec, C_exec = mc.gp_moments(model, mu, V)
    assert_close(Sig_m, np.zeros_like(V_exec), "Sigma^m", scale=float(np.max(np.abs(V_exec))))
    assert_close(Vbar, V_exec, "Vbar")
    assert_close(mu_m, M_exec, "mu^m")
    assert_close(C, C_exec, "C")


def diagonal_belief_covariance(seed: int) -> np.ndarray:
    """A diagonal ``V`` with a zero action entry (a belief covariance as in the prediction)."""
    rng = np.random.default_rng(1500 + seed)
    return np.diag(np.concatenate([rng.uniform(0.1, 0.5, D), np.zeros(F)]))


@pytest.mark.parametrize("key", MODELS)
def test_belief_mean_covariance_is_the_covariance_of_the_per_belief_mean(models, key):
    """``Sigma^m = Cov_M[h(M)]`` and ``Vbar = Cov_B[f] - Sigma^m`` at a full ``S``, computed by an
    independent route (diagonal ``V`` with a zero action entry).

    The per-belief prediction ``h(M)``, the mean that the execution formula gives at
    ``N(M, V)``, is an RBF network: for diagonal ``V`` its widths are ``ell_a^2 + v`` and its
    weights ``s_a^2 c_a beta_a`` with ``c_a = prod_k (ell_ak^2 / (ell_ak^2 + v_k))^{1/2}``, plus
    the linear mean. The test first checks this network against ``gp_moments(model, M, V)`` at
    random ``M``, then takes ``Cov_M[h]`` of the network at ``M ~ N(mu, S)`` from the standard
    (diagonal-width) moment code, and ``Vbar`` from the law of total covariance with the
    standard moments at ``N(mu, S + V)``. ``gp_moments_hierarchical`` computes ``Sigma^m`` with
    full-matrix widths ``Lambda + V`` and the prefactors: a missing ``c_a c_b`` changes its
    ``Sigma^m`` and ``Vbar`` (on these problems by 3-94 % of the largest entry of the total
    covariance).
    """
    model = models[key]
    mu, S, _ = hierarchical_problem(key[0])
    V = diagonal_belief_covariance(key[0])
    v = np.diag(V)
    ell2 = np.asarray(model.lengthscales) ** 2  # (E, d)
    sf2 = np.asarray(model.signal_var)
    X, beta = np.asarray(model.inputs), np.asarray(model.beta)
    phi, b = np.asarray(model.phi), np.asarray(model.b)
    c = np.sqrt(np.prod(ell2 / (ell2 + v), axis=1))  # (E,)
    assert np.all(c < 0.95)  # the prefactors are far from 1 (the test can see them)
    weights = (sf2 * c)[:, None] * beta  # (E, N)
    widths = ell2 + v  # (E, d)

    def h(M):
        sq = np.sum((X[None, :, :] - M) ** 2 / widths[:, None, :], axis=-1)  # (E, N)
        return phi @ M + b + np.sum(weights * np.exp(-0.5 * sq), axis=1)

    rng = np.random.default_rng(1600 + key[0])
    for M in rng.multivariate_normal(mu, S, size=3):
        assert_close(h(M), mc.gp_moments(model, M, V)[0], "h(M) = execution-formula mean")
    mean_net, cov_net, C_net, _ = core.se_network_moments(X, weights, np.sqrt(widths), mu, S)
    C_net, Phi = np.asarray(C_net), phi.T
    cross = C_net.T @ S @ Phi
    Sig_ref = np.asarray(cov_net) + cross + cross.T + Phi.T @ S @ Phi
    _, S_total, _ = mc.gp_moments(model, mu, S + V)
    Vbar_ref = np.asarray(S_total) - Sig_ref
    mu_m, Sig_m, Vbar, _ = mc.gp_moments_hierarchical(model, mu, S, V)
    scale = float(np.max(np.abs(S_total)))
    assert_close(mu_m, phi @ mu + b + np.asarray(mean_net), "mu^m = E[h(M)]")
    assert_close(Sig_m, Sig_ref, "Sigma^m = Cov[h(M)]", scale=scale)
    assert_close(Vbar, Vbar_ref, "Vbar = Cov[f] - Cov[h(M)]", scale=scale)
    assert np.trace(Sig_ref) > 0.05 * np.trace(S_total) and np.trace(Vbar_ref) > 0.05 * np.trace(
        S_total)


def update_problem(seed: int, zero_sigma: bool = False):
    """``(mu_m, Sig_m, Vbar, Seps)`` at ``t|t-1``."""
    rng = np.random.default_rng(2000 + seed)
    mu_m = rng.normal(size=D)
    Sig_m = np.zeros((D, D)) if zero_sigma else random_spd_correlated(rng, D, 0.3)
    Vbar = random_spd_correlated(rng, D, 0.2)
    Seps = random_spd_correlated(rng, D, 0.1)
    return mu_m, Sig_m, Vbar, Seps


@pytest.mark.parametrize("zero_sigma", [False, True])
@pytest.mark.parametrize("seed", SEEDS)
def test_belief_update_forms(seed, zero_sigma):
    """The update of a distribution over beliefs (paper eq. 7): the 4-term ``Sigma^m_{t|t}``
    equals the simplified form, ``Vbar_{t|t} = W_m Vbar``, ``mu^m`` is unchanged and the latent
    marginal ``Sigma^m + Vbar`` is conserved."""
    mu_m, Sig_m, Vbar, Seps = update_problem(seed, zero_sigma)
    mu_u, Sig_u, V_u = (np.asarray(a) for a in mc.belief_update(mu_m, Sig_m, Vbar, Seps))
    inv = np.linalg.inv(Vbar + Seps)
    W_m, W_z = Seps @ inv, Vbar @ inv
    Sig_z = Sig_m + Vbar + Seps
    four_term = (W_m @ Sig_m @ W_m.T + W_m @ Sig_m @ W_z.T + W_z @ Sig_m @ W_m.T
                 + W_z @ Sig_z @ W_z.T)
    assert_close(W_m + W_z, np.eye(D), "W_m + W_z = I")
    assert_close(Sig_u, four_term, "Sigma^m_{t|t} 4-term")
    assert_close(V_u, W_m @ Vbar, "Vbar_{t|t} = W_m Vbar")
    assert_close(mu_u, mu_m, "mu^m unchanged", rtol=0.0, scale=1.0)
    assert_close(Sig_u + V_u, Sig_m + Vbar, "marginal conserved")
    assert_close(Sig_u, Sig_u.T, "Sigma^m_{t|t} symmetric", rtol=0.0, scale=1.0)
    assert_close(V_u, V_u.T, "Vbar_{t|t} symmetric", rtol=0.0, scale=1.0)
    joint = np.asarray(core.belief_observation_joint(Sig_m, Vbar, Seps))
    expected = np.block([[Sig_m, Sig_m], [Sig_m, Sig_z]])
    assert_close(joint, expected, "[M; Z] joint covariance")


@pytest.mark.parametrize("seed", SEEDS)
def test_filter_update_precision_form(seed):
    """Execution filter update (paper eqs. 2-4): ``V_{t|t} = (V^{-1} + Seps^{-1})^{-1}`` and
    ``m_{t|t} = V_{t|t}(V^{-1} m + Seps^{-1} z)``."""
    rng = np.random.default_rng(3000 + seed)
    m, z = rng.normal(size=D), rng.normal(size=D)
    V, Seps = random_spd_correlated(rng, D, 0.2), random_spd_correlated(rng, D, 0.1)
    m_post, V_post = (np.asarray(a) for a in core.filter_update(m, V, z, Seps))
    V_prec = np.linalg.inv(np.linalg.inv(V) + np.linalg.inv(Seps))
    m_prec = V_prec @ (np.linalg.solve(V, m) + np.linalg.solve(Seps, z))
    assert_close(V_post, V_prec, "V_{t|t}", rtol=1e-11)
    assert_close(m_post, m_prec, "m_{t|t}", rtol=1e-11)


def linear_policy(seed: int) -> core.LinearPolicy:
    rng = np.random.default_rng(4000 + seed)
    return core.LinearPolicy(rng.normal(scale=0.6, size=(F, D)), rng.normal(scale=0.3, size=F))


@pytest.mark.parametrize("key", MODELS)
def test_filtered_step_parts_consistent(models, key):
    """One filtered-prediction step (update, policy, GP step) with a linear policy: the joint
    ``[M; U]`` is exact (``mu^u = W mu + c``, ``Sigma^u = W Sigma^m W^T``, ``C^{mu} = W^T``),
    ``Vtilde`` has a zero action block, the GP step is ``gp_moments_hierarchical`` of ``(mu~,
    Sigma~, Vtilde)``, ``Sw`` goes into ``Vbar`` only and ``filtered_step`` returns the same."""
    model = models[key]
    mu_m, Sig_m, Vbar, Seps = update_problem(key[0])
    Sw = np.diag(np.random.default_rng(key[0]).uniform(1e-3, 1e-2, D))
    policy = linear_policy(key[0])
    p = mc.filtered_step_parts(model, policy, mu_m, Sig_m, Vbar, Seps, Sw)
    mu_u, Sig_u, V_u = mc.belief_update(mu_m, Sig_m, Vbar, Seps)
    W, c = np.asarray(policy.W), np.asarray(policy.offset)
    assert_close(p.mu_u, mu_u, "mu_u")
    assert_close(p.Sig_u, Sig_u, "Sig_u")
    assert_close(p.V_u, V_u, "V_u")
    assert_close(p.Mu, W @ np.asarray(mu_u) + c, "mu^u")
    assert_close(p.Su, W @ np.asarray(Sig_u) @ W.T, "Sigma^u")
    assert_close(p.Cmu, W.T, "C^{mu}")
    Sig_tilde = np.block([[Sig_u, Sig_u @ W.T], [W @ Sig_u, W @ Sig_u @ W.T]])
    assert_close(p.mu_tilde, np.concatenate([mu_u, p.Mu]), "mu~")
    assert_close(p.Sig_tilde, Sig_tilde, "Sigma~")
    assert_close(p.V_tilde, block_state(np.asarray(V_u)), "Vtilde (zero action block)",
                 rtol=0.0, scale=1.0)
    mu_n, Sig_n, V_n, C = mc.gp_moments_hierarchical(model, p.mu_tilde, p.Sig_tilde, p.V_tilde)
    assert_close(p.mu_next, mu_n, "mu^m_{t+1|t}")
    assert_close(p.Sig_next, Sig_n, "Sigma^m_{t+1|t} (no Sw)")
    assert_close(p.V_next, np.asarray(V_n) + Sw, "Vbar_{t+1|t} + Sw")
    assert_close(p.C, C, "C")
    step = mc.filtered_step(model, policy, mu_m, Sig_m, Vbar, Seps, Sw)
    for got, want, what in zip(step, (p.mu_next, p.Sig_next, p.V_next), ("mu", "Sig", "V"),
                               strict=True):
        assert_close(got, want, f"filtered_step {what}")


def _assert_finite_psd(name: str, *mats) -> None:
    for i, A in enumerate(mats):
        A = np.asarray(A)
        assert np.all(np.isfinite(A)), f"{name}[{i}] not finite"
        if A.ndim == 2 and A.shape[0] == A.shape[1]:
            assert np.allclose(A, A.T, rtol=0, atol=1e-14 * max(1.0, np.max(np.abs(A))))
            assert np.min(np.linalg.eigvalsh(A)) >= -1e-10 * max(1.0, np.max(np.abs(A))), (
                f"{name}[{i}] not PSD"
            )


@pytest.mark.parametrize("key", MODELS)
def test_singular_inputs_finite(models, key):
    """Singular covariances allowed by the spec give finite, symmetric PSD results: ``S = 0``,
    rank-1 ``S``, ``V`` with a zero action block, ``Sigma^m = 0`` at ``t|t-1`` (the start of a
    rollout), ``Vbar = 0`` (a known state) and the execution step's ``blkdiag(V, 0)`` input."""
    model = models[key]
    rng = np.random.default_rng(5000 + key[0])
    mu, S, V = hierarchical_problem(key[0])
    g = rng.normal(size=d)
    rank1 = 0.3 * np.outer(g, g) / (g @ g)
    for label, S_in in (("S=0", np.zeros((d, d))), ("rank-1 S", rank1), ("full S", S)):
        _assert_finite_psd(f"hierarchical {label}",
                           *mc.gp_moments_hierarchical(model, mu, S_in, V)[1:3])
        _assert_finite_psd(f"hierarchical {label}, C",
                           mc.gp_moments_hierarchical(model, mu, S_in, V)[3])
    _assert_finite_psd("gp_moments blkdiag(V, 0)", *mc.gp_moments(model, mu, V)[1:2])
    _assert_finite_psd("gp_moments S=0", mc.gp_moments(model, mu, np.zeros((d, d)))[1])
    mu_m, _, Vbar, Seps = update_problem(key[0], zero_sigma=True)
    Sw = 1e-3 * np.eye(D)
    parts = mc.filtered_step_parts(model, linear_policy(key[0]), mu_m, np.zeros((D, D)), Vbar,
                                     Seps, Sw)
    _assert_finite_psd("filtered_step_parts Sigma^m=0", *parts)
    # Vbar = 0 (known state): no information is moved.
    _, Sig_u, V_u = mc.belief_update(mu_m, np.zeros((D, D)), np.zeros((D, D)), Seps)
    _assert_finite_psd("belief_update Vbar=0", Sig_u, V_u)
    assert np.max(np.abs(np.asarray(Sig_u))) == 0.0 and np.max(np.abs(np.asarray(V_u))) == 0.0
    # Execution-filter prediction: the GP input blkdiag(V, 0) has a zero action block.
    m_next, V_next = core.filter_predict(model, mu_m, Vbar, np.array([0.3]), Sw)
    _assert_finite_psd("filter_predict", m_next, V_next)
