"""The belief computations of filtered prediction against the project's own nested Monte Carlo.

Paper eqs. 5-10 and appendix E (``docs/belief-prediction.md``; the belief rows of
``docs/verification.md``). The simulation is written here in numpy, vectorised and seeded;
the only core routines it uses are the *standard* GP moments ``core.gp_moments`` at a
deterministic-mean Gaussian input (Rao-Blackwellisation, exact per particle) and the point
prediction ``core.gp_predict`` (fully sampled variants). Filter weights, ``Vbar_{t|t}`` and
actions are recomputed in numpy from their definitions.

Criterion (see ``tests/mc_stats.py``): every entry within ``Z_LIMIT = 5`` batch-means standard
errors (50 batches) and ``||analytic - MC||_F <= 4 ||SE||_F``. Each test also shows that a known
wrong formula is rejected by the same criterion, so the test can fail. Run with ``pytest -s`` to
see the max |z| and relative errors of every quantity.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

import algorithms.core as core
import tests.mc_stats as mc
from tests.mc_stats import (
    Comparison,
    assert_all_ok,
    check,
    check_rejected,
    mc_cov,
    mc_mean,
    per_particle_moments,
    sample_gaussian,
)
from tests.problems import D, F, block_state, d, random_prior_gp, random_spd_correlated

# ------------------------------------------------------------------------------------------------
# (6a, 6b) The update of a distribution over beliefs with a random future observation
# ------------------------------------------------------------------------------------------------

N_UPDATE = 1_000_000


def update_problem(seed: int, zero_sigma: bool):
    """``(mu_m, Sig_m, Vbar, Seps)`` at ``t|t-1``; ``Sig_m = 0`` is the rollout's start."""
    rng = np.random.default_rng(10 + seed)
    mu_m = rng.normal(size=D)
    Sig_m = np.zeros((D, D)) if zero_sigma else random_spd_correlated(rng, D, 0.3)
    return mu_m, Sig_m, random_spd_correlated(rng, D, 0.25), random_spd_correlated(rng, D, 0.15)


def filter_weights(Vbar: np.ndarray, Seps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Non-random filter weights ``W_m = Seps (Vbar + Seps)^{-1}``, ``W_z = Vbar (Vbar +
    Seps)^{-1}``, the same for every particle (paper eq. 7)."""
    inv = np.linalg.inv(Vbar + Seps)
    return Seps @ inv, Vbar @ inv


def simulate_update(rng, mu_m, Sig_m, Vbar, Seps, n: int):
    """Nested simulation of one update (paper eq. 7; ``docs/verification.md``, "Nested
    simulation").

    ``M ~ N(mu_m, Sig_m)`` is the belief mean of a particle, the latent state is drawn from that
    particle's belief ``X | M ~ N(M, Vbar)``, the observation is ``Z = X + eps`` with
    ``eps ~ N(0, Seps)``, and the filter updates ``M_{t|t} = W_m M + W_z Z``.
    Returns ``M, X, Z, M_{t|t}`` (each ``(n, D)``).
    """
    M = sample_gaussian(rng, mu_m, Sig_m, n)
    X = sample_gaussian(rng, M, Vbar, n)
    Z = X + sample_gaussian(rng, np.zeros(D), Seps, n)
    W_m, W_z = filter_weights(Vbar, Seps)
    return M, X, Z, M @ W_m.T + Z @ W_z.T


@pytest.mark.parametrize(("seed", "zero_sigma"), [(0, False), (1, False), (2, True)])
def test_belief_update_nested_mc(seed: int, zero_sigma: bool):
    """``belief_update`` and ``belief_observation_joint`` against the nested simulation.

    Compared: the joint ``[M_{t|t-1}; Z_t]`` (mean and covariance), ``mu^m_{t|t}``,
    ``Sigma^m_{t|t} = Cov[M_{t|t}]``, ``Vbar_{t|t} = E Cov[X | M_{t|t}] = Cov[X - M_{t|t}]`` and
    ``Cov[X - M_{t|t}, M_{t|t}] = 0`` (``X | M_{t|t} ~ N(M_{t|t}, Vbar_{t|t})`` exactly).
    Negative control: the 2016 draft's block-diagonal update ``W_m Sig W_m^T + W_z Sigma^z
    W_z^T``, which drops the cross terms (``docs/belief-prediction.md`` §2), must be rejected.
    """
    mu_m, Sig_m, Vbar, Seps = update_problem(seed, zero_sigma)
    rng = np.random.default_rng(100 + seed)
    t0 = time.perf_counter()
    M, X, Z, M_tt = simulate_update(rng, mu_m, Sig_m, Vbar, Seps, N_UPDATE)
    mu_u, Sig_u, V_u = (np.asarray(a) for a in mc.belief_update(mu_m, Sig_m, Vbar, Seps))
    joint = np.asarray(core.belief_observation_joint(Sig_m, Vbar, Seps))
    MZ = np.concatenate([M, Z], axis=1)
    resid = X - M_tt
    print(f"\nbelief update, seed {seed}{' (Sigma^m = 0)' if zero_sigma else ''}, n={N_UPDATE}")
    results: list[Comparison] = [
        check("6a joint [M; Z] mean", np.concatenate([mu_m, mu_m]), mc_mean(MZ)),
        check("6a joint [M; Z] covariance", joint, mc_cov(MZ)),
        check("6b mu^m_{t|t}", mu_u, mc_mean(M_tt)),
        check("6b Sigma^m_{t|t} = Cov[M_{t|t}]", Sig_u, mc_cov(M_tt)),
        check("6b Vbar_{t|t} = Cov[X - M_{t|t}]", V_u, mc_cov(resid)),
        check("6b Cov[X - M_{t|t}, M_{t|t}] = 0 (scale |Vbar_{t|t}|)", np.zeros((D, D)),
              mc_cov(resid, M_tt), scale=float(np.linalg.norm(V_u))),
        check("6b latent marginal Sigma^m + Vbar = Cov[X]", Sig_u + V_u, mc_cov(X)),
    ]
    print(f"  ({time.perf_counter() - t0:.1f} s)")
    assert_all_ok(results)
    if not zero_sigma:  # with Sigma^m = 0 the draft's dropped cross terms vanish: no control
        W_m, W_z = filter_weights(Vbar, Seps)
        draft = W_m @ Sig_m @ W_m.T + W_z @ (Sig_m + Vbar + Seps) @ W_z.T
        assert check_rejected("WRONG 2016-draft Sigma^m_{t|t} (block-diagonal joint)", draft,
                              mc_cov(M_tt)), "the criterion failed to reject the 2016-draft update"


@pytest.mark.parametrize(("seed", "loss_probability"), [(0, 0.3), (1, 0.7)])
def test_lossy_belief_update_nested_mc(seed: int, loss_probability: float):
    """``lossy_belief_update`` against the nested simulation of a camera that loses frames:
    each particle's frame is lost with probability ``p`` (its belief is left as it was) or
    delivered (the update of :func:`simulate_update`). The mixture's mean, ``Cov[M_{t|t}]``,
    ``Cov[X - M_{t|t}]`` (the expected belief covariance), ``Cov[X - M_{t|t}, M_{t|t}] = 0``
    and the latent marginal are exact. Negative controls: the update that ignores the losses
    and the one that never updates."""
    mu_m, Sig_m, Vbar, Seps = update_problem(seed, zero_sigma=False)
    rng = np.random.default_rng(700 + seed)
    M, X, _, M_updated = simulate_update(rng, mu_m, Sig_m, Vbar, Seps, N_UPDATE)
    lost = rng.random(N_UPDATE) < loss_probability
    M_tt = np.where(lost[:, None], M, M_updated)
    mu_u, Sig_u, V_u = (np.asarray(a) for a in core.lossy_belief_update(
        mu_m, Sig_m, Vbar, Seps, loss_probability))
    resid = X - M_tt
    print(f"\nlossy belief update, seed {seed}, p = {loss_probability}, n={N_UPDATE}")
    results = [
        check("2a mu^m_{t|t}", mu_u, mc_mean(M_tt)),
        check("2a Sigma^m_{t|t} = Cov[M_{t|t}]", Sig_u, mc_cov(M_tt)),
        check("2a Vbar_{t|t} = Cov[X - M_{t|t}]", V_u, mc_cov(resid)),
        check("2a Cov[X - M_{t|t}, M_{t|t}] = 0 (scale |Vbar_{t|t}|)", np.zeros((D, D)),
              mc_cov(resid, M_tt), scale=float(np.linalg.norm(V_u))),
        check("2a latent marginal Sigma^m + Vbar = Cov[X]", Sig_u + V_u, mc_cov(X)),
    ]
    assert_all_ok(results)
    no_losses = np.asarray(mc.belief_update(mu_m, Sig_m, Vbar, Seps)[1])
    assert check_rejected("WRONG update ignoring the lost frames", no_losses, mc_cov(M_tt))
    assert check_rejected("WRONG no update at all", Sig_m, mc_cov(M_tt))


def test_lossy_belief_update_limits_and_bad_probabilities():
    """``p = 0`` is the plain update bit for bit, ``p = 1`` changes nothing, and a
    probability outside ``[0, 1]`` is refused."""
    mu_m, Sig_m, Vbar, Seps = update_problem(3, zero_sigma=False)
    for a, b in zip(core.lossy_belief_update(mu_m, Sig_m, Vbar, Seps, 0.0),
                    core.belief_update(mu_m, Sig_m, Vbar, Seps), strict=True):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(core.lossy_belief_update(mu_m, Sig_m, Vbar, Seps, 1.0),
                    (mu_m, Sig_m, Vbar), strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-15)
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="loss_probability"):
            core.lossy_belief_update(mu_m, Sig_m, Vbar, Seps, bad)


# ------------------------------------------------------------------------------------------------
# (6d) GP prediction with a hierarchically uncertain input
# ------------------------------------------------------------------------------------------------


def hierarchical_problem(seed: int):
    """``(mu~, Sigma~, Vtilde)``: full SPD ``Sigma~``, ``Vtilde`` with a zero action block."""
    rng = np.random.default_rng(20 + seed)
    return rng.normal(scale=0.5, size=d), random_spd_correlated(rng, d, 0.3), block_state(
        random_spd_correlated(rng, D, 0.2))


@pytest.mark.slow
@pytest.mark.parametrize(("seed", "fitc", "n"), [(0, False, 100_000), (1, True, 200_000)])
def test_hierarchical_rao_blackwellised(seed: int, fitc: bool, n: int):
    """``gp_moments_hierarchical`` against a Rao-Blackwellised nested MC.

    Belief means ``M~ ~ N(mu~, Sigma~)`` are sampled; for each, the per-belief prediction at the
    belief ``N(M~, Vtilde)`` is computed exactly with the standard ``core.gp_moments``: mean
    ``h(M~)``, covariance ``V(M~)`` and ``C(M~)``. Then ``mu^m = E h``, ``Sigma^m = Cov h``,
    ``Vbar = E V(M~)``, ``Cov[M~, h] = Sigma~ C`` and ``E[Vtilde C(M~)] = Vtilde C`` (appendix E;
    ``docs/belief-prediction.md`` §4).
    Negative controls: ignoring the belief covariance in ``Sigma^m`` (``gp_moments`` at
    ``N(mu~, Sigma~)``) and the execution formula at the mean for ``Vbar``
    (``gp_moments`` at ``N(mu~, Vtilde)``) must be rejected.
    """
    model = random_prior_gp(seed, fitc=fitc)
    mu, S, V = hierarchical_problem(seed)
    rng = np.random.default_rng(200 + seed)
    t0 = time.perf_counter()
    Mt = sample_gaussian(rng, mu, S, n)
    h, Vm, Cm = per_particle_moments(model, Mt, V)
    elapsed = time.perf_counter() - t0
    mu_m, Sig_m, Vbar, C = (np.asarray(a) for a in mc.gp_moments_hierarchical(model, mu, S, V))
    VC = np.einsum("ij,njk->nik", V, Cm).reshape(n, -1)
    print(f"\nhierarchical GP (RB), seed {seed}, {'FITC' if fitc else 'exact'} GP, n={n}, "
          f"per-particle gp_moments {elapsed:.1f} s")
    results = [
        check("6d mu^m_{t+1|t} = E h", mu_m, mc_mean(h)),
        check("6d Sigma^m_{t+1|t} = Cov h", Sig_m, mc_cov(h)),
        check("6d Vbar_{t+1|t} = E V(M~)", Vbar, mc_mean(Vm)),
        check("6d Cov[M~, h] = Sigma~ C", S @ C, mc_cov(Mt, h)),
        check("6d E[Cov_B|M[B~, f]] = Vtilde C", (V @ C).reshape(-1), mc_mean(VC)),
    ]
    rejected = [
        check_rejected("WRONG Sigma^m = gp_moments at N(mu~, Sigma~)",
                       mc.gp_moments(model, mu, S)[1], mc_cov(h)),
        check_rejected("WRONG Vbar = gp_moments at N(mu~, Vtilde)",
                       mc.gp_moments(model, mu, V)[1], mc_mean(Vm)),
    ]
    assert_all_ok(results)
    assert all(rejected), "the criterion failed to reject a wrong hierarchical formula"


@pytest.mark.parametrize("seed", [0, 2])
def test_hierarchical_fully_sampled(seed: int, n: int = 400_000):
    """``gp_moments_hierarchical`` against a fully sampled nested MC (no ``gp_moments``).

    ``M~ ~ N(mu~, Sigma~)``, two belief samples ``B1, B2 | M~ ~ N(M~, Vtilde)`` (conditionally
    independent), GP posterior mean ``m(B)`` and variance ``v(B)`` by ``gp_predict``, and a GP
    draw ``f1 = m(B1) + sqrt(v(B1)) xi``. Then
    ``E f1 = mu^m``, ``Cov f1 = Sigma^m + Vbar`` (marginal moments),
    ``Sigma^m = Cov[m(B1), m(B2)]`` (``h(M~) = E[m(B) | M~]``) and
    ``Vbar = E[(m(B1) - m(B2))(m(B1) - m(B2))^T] / 2 + diag E[v(B)]``.
    """
    model = random_prior_gp(seed)
    mu, S, V = hierarchical_problem(seed)
    rng = np.random.default_rng(300 + seed)
    t0 = time.perf_counter()
    Mt = sample_gaussian(rng, mu, S, n)
    B1, B2 = sample_gaussian(rng, Mt, V, n), sample_gaussian(rng, Mt, V, n)
    m1, v1 = mc.gp_predict_np(model, B1)
    m2, v2 = mc.gp_predict_np(model, B2)
    f1 = m1 + np.sqrt(v1) * rng.standard_normal(m1.shape)
    delta = m1 - m2
    within = 0.5 * np.einsum("ni,nj->nij", delta, delta) + np.einsum(
        "ni,ij->nij", 0.5 * (v1 + v2), np.eye(v1.shape[1]))
    mu_m, Sig_m, Vbar, _ = (np.asarray(a) for a in mc.gp_moments_hierarchical(model, mu, S, V))
    print(f"\nhierarchical GP (fully sampled), seed {seed}, n={n} "
          f"({time.perf_counter() - t0:.1f} s)")
    results = [
        check("6d mu^m = E f", mu_m, mc_mean(f1)),
        check("6d Sigma^m + Vbar = Cov f", Sig_m + Vbar, mc_cov(f1)),
        check("6d Sigma^m = Cov[m(B1), m(B2)]", Sig_m, mc_cov(m1, m2, symmetric=True)),
        check("6d Vbar = E[within-belief cov]", Vbar, mc_mean(within)),
    ]
    rejected = check_rejected("WRONG Sigma^m = gp_moments at N(mu~, Sigma~)",
                              mc.gp_moments(model, mu, S)[1], mc_cov(m1, m2, symmetric=True))
    assert_all_ok(results)
    assert rejected


# ------------------------------------------------------------------------------------------------
# (6b-6e) One filtered prediction step with a linear policy
# ------------------------------------------------------------------------------------------------


def step_problem(seed: int, zero_sigma: bool):
    """``(mu_m, Sig_m, Vbar, Seps, Sw, policy)`` of one filtered prediction step."""
    rng = np.random.default_rng(30 + seed)
    mu_m = rng.normal(scale=0.5, size=D)
    Sig_m = np.zeros((D, D)) if zero_sigma else random_spd_correlated(rng, D, 0.15)
    Vbar, Seps = random_spd_correlated(rng, D, 0.25), random_spd_correlated(rng, D, 0.15)
    Sw = np.diag(rng.uniform(0.002, 0.02, D))
    policy = core.LinearPolicy(rng.normal(scale=0.6, size=(F, D)), rng.normal(scale=0.3, size=F))
    return mu_m, Sig_m, Vbar, Seps, Sw, policy


@pytest.mark.slow
@pytest.mark.parametrize(("seed", "fitc", "zero_sigma", "n"),
                         [(4, False, False, 100_000), (5, True, True, 200_000)])
def test_filtered_step_nested_linear_policy(seed: int, fitc: bool, zero_sigma: bool, n: int):
    """``filtered_step_parts`` with a ``LinearPolicy`` against the nested simulation.

    Particles: ``M ~ N(mu^m, Sigma^m)``, latent ``X ~ N(M, Vbar)``, ``Z = X + eps``, filter
    update ``M_{t|t} = W_m M + W_z Z`` with the non-random weights, action
    ``U = W M_{t|t} + c``. Per particle, the prediction at the belief
    ``N([M_{t|t}; U], blkdiag(Vbar_{t|t}, 0))`` is exact by ``core.gp_moments``
    (``Vbar_{t|t} = W_m Vbar`` in numpy): ``h``, ``V``. The latent next state is drawn two ways:
    from the per-particle predictive ``N(h, V + Sw)``, and fully simulated from the same ``X``
    that generated ``Z`` (``X | M_{t|t} ~ N(M_{t|t}, Vbar_{t|t})``):
    ``X' = m([X; U]) + sqrt(v([X; U])) xi + w``. Both must have mean ``mu^m_{t+1|t}`` and
    covariance ``Sigma^m_{t+1|t} + Vbar_{t+1|t}`` (``docs/belief-prediction.md`` §5).
    Negative controls: the 2016-draft update and a policy that sees ``Sigma^m + Vbar``
    (it would model a policy acting on the latent state, ``docs/belief-prediction.md`` §3)
    must be rejected.
    """
    model = random_prior_gp(seed, fitc=fitc)
    mu_m, Sig_m, Vbar, Seps, Sw, policy = step_problem(seed, zero_sigma)
    W, c = np.asarray(policy.W), np.asarray(policy.offset)
    rng = np.random.default_rng(400 + seed)
    t0 = time.perf_counter()
    _, X, _, M_tt = simulate_update(rng, mu_m, Sig_m, Vbar, Seps, n)
    U = M_tt @ W.T + c
    W_m, _ = filter_weights(Vbar, Seps)
    V_tt = 0.5 * (W_m @ Vbar + (W_m @ Vbar).T)
    MU = np.concatenate([M_tt, U], axis=1)
    h, Vm, _ = per_particle_moments(model, MU, block_state(V_tt))
    X_pred = h + np.einsum("nij,nj->ni", np.linalg.cholesky(Vm + Sw), rng.standard_normal(h.shape))
    mean_xu, var_xu = mc.gp_predict_np(model, np.concatenate([X, U], axis=1))
    X_sim = mean_xu + np.sqrt(var_xu) * rng.standard_normal(h.shape) + sample_gaussian(
        rng, np.zeros(D), Sw, n)
    elapsed = time.perf_counter() - t0
    p = mc.filtered_step_parts(model, policy, mu_m, Sig_m, Vbar, Seps, Sw)
    p = type(p)(*(np.asarray(a) for a in p))
    latent_cov = p.Sig_next + p.V_next
    print(f"\nfiltered step, linear policy, seed {seed}, {'FITC' if fitc else 'exact'} GP"
          f"{', Sigma^m_{t|t-1} = 0' if zero_sigma else ''}, n={n} ({elapsed:.1f} s)")
    results = [
        check("6b mu^m_{t|t}", p.mu_u, mc_mean(M_tt)),
        check("6b Sigma^m_{t|t}", p.Sig_u, mc_cov(M_tt)),
        check("6b Vbar_{t|t} = Cov[X - M_{t|t}]", p.V_u, mc_cov(X - M_tt)),
        check("6c policy mean mu^u", p.Mu, mc_mean(U)),
        check("6c policy var Sigma^u", p.Su, mc_cov(U)),
        check("6c Cov[M, U] = Sigma^m_{t|t} C^{mu}", p.Sig_u @ p.Cmu, mc_cov(M_tt, U)),
        check("6d Cov[[M; U], h] = Sigma~ C", p.Sig_tilde @ p.C, mc_cov(MU, h)),
        check("6d mu^m_{t+1|t}", p.mu_next, mc_mean(h)),
        check("6d Sigma^m_{t+1|t}", p.Sig_next, mc_cov(h)),
        check("6d Vbar_{t+1|t} (+Sw)", p.V_next, mc_mean(Vm + Sw)),
        check("6e latent X_{t+1} mean (per-particle predictive)", p.mu_next, mc_mean(X_pred)),
        check("6e latent X_{t+1} cov = Sigma^m + Vbar (per-particle)", latent_cov,
              mc_cov(X_pred)),
        check("6e latent X_{t+1} mean (fully simulated)", p.mu_next, mc_mean(X_sim)),
        check("6e latent X_{t+1} cov = Sigma^m + Vbar (fully simulated)", latent_cov,
              mc_cov(X_sim)),
    ]
    W_z = np.eye(D) - W_m
    draft = W_m @ Sig_m @ W_m.T + W_z @ (Sig_m + Vbar + Seps) @ W_z.T
    rejected = [
        check_rejected("WRONG policy input Sigma^m + Vbar: Sigma^u",
                       W @ (p.Sig_u + p.V_u) @ W.T, mc_cov(U)),
    ]
    if not zero_sigma:  # the draft's dropped cross terms vanish when Sigma^m = 0
        rejected.append(check_rejected("WRONG 2016-draft Sigma^m_{t|t}", draft, mc_cov(M_tt)))
    assert_all_ok(results)
    assert all(rejected), "the criterion failed to reject a wrong filtered-step formula"
