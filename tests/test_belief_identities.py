"""Deterministic identities of the belief computations (SPEC §5, §6.2, §6.4).

These are algebraic facts, so they hold to rounding error (tolerance 1e-12 relative to the size
of the quantity). They are cheap, and each pins down a different part of the hierarchical
formula: identity 1 of §6.4 (law of total variance) fails without the ``c_a c_b`` prefactors,
identity 2 checks the ``V = 0`` limit, identity 3 the ``S = 0`` limit (execution formula).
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
    """§6.4 (1): ``mu^m``, ``Sigma^m + Vbar`` and ``C`` equal standard moment matching at
    ``N(mu, S + V)``."""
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
    """§6.4 (2): ``V = 0``: ``Vbar`` is the diagonal expected GP variance, ``Sigma^m`` the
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
    """§6.4 (3): ``S = 0``: ``Sigma^m = 0`` and ``Vbar`` (and ``mu^m``, ``C``) equal the
    execution formula ``gp_moments`` at ``N(mu, V)`` (§5)."""
    model = models[key]
    mu, _, V = hierarchical_problem(key[0])
    mu_m, Sig_m, Vbar, C = mc.gp_moments_hierarchical(model, mu, np.zeros((d, d)), V)
    M_exec, V_exec, C_exec = mc.gp_moments(model, mu, V)
    assert_close(Sig_m, np.zeros_like(V_exec), "Sigma^m", scale=float(np.max(np.abs(V_exec))))
    assert_close(Vbar, V_exec, "Vbar")
    assert_close(mu_m, M_exec, "mu^m")
    assert_close(C, C_exec, "C")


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
    """§6.2: the 4-term ``Sigma^m_{t|t}`` equals the simplified form, ``Vbar_{t|t} = W_m Vbar``,
    ``mu^m`` is unchanged and the latent marginal ``Sigma^m + Vbar`` is conserved."""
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
    """§5: ``V_{t|t} = (V^{-1} + Seps^{-1})^{-1}`` and ``m_{t|t} = V_{t|t}(V^{-1} m +
    Seps^{-1} z)``."""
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
    """§6.3/6.5 with a linear policy: the joint ``[M; U]`` is exact (``mu^u = W mu + c``,
    ``Sigma^u = W Sigma^m W^T``, ``C^{mu} = W^T``), ``Vtilde`` has a zero action block, the GP step
    is ``gp_moments_hierarchical`` of ``(mu~, Sigma~, Vtilde)``, ``Sw`` goes into ``Vbar`` only
    and ``filtered_step`` returns the same."""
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
