"""The core against the reference test vectors (tests/data/golden.npz) at rtol 1e-9."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import algorithms.core as core

DATA = Path(__file__).parent / "data"
GOLDEN = np.load(DATA / "golden.npz")
INDEX = json.loads((DATA / "golden_index.json").read_text())
RTOL, ATOL = 1e-9, 1e-12


def g(key: str) -> np.ndarray:
    return GOLDEN[key]


def close(actual, key: str) -> None:
    np.testing.assert_allclose(np.asarray(actual), g(key), rtol=RTOL, atol=ATOL, err_msg=key)


def full_model() -> core.GPModel:
    return core.gp_exact(*(g(f"gp_full/in/{k}") for k in ("X", "Y", "ell", "sf2", "sn2", "phi",
                                                         "b")))


def policy() -> core.RBFPolicy:
    return core.RBFPolicy(
        g("policy/in/centers"), g("policy/in/W"), g("policy/in/ell"), g("policy/in/umax"),
        angle_idx=g("policy/in/angle_idx"), input_idx=g("policy/in/pol_idx"),
    )


def test_every_case_is_described_in_the_index():
    cases = {key.split("/")[0] for key in GOLDEN.files}
    assert cases == set(INDEX)


def test_gp_full():
    model = full_model()
    close(model.beta, "gp_full/out/beta")
    close(model.variance_matrix, "gp_full/out/Kvar")


def test_gp_point():
    mean, var = core.gp_predict(full_model(), g("gp_point/in/Xs"))
    close(mean, "gp_point/out/mean")
    close(var, "gp_point/out/latent_var")


def test_mm_std():
    M, S, C = core.gp_moments(full_model(), g("mm_std/in/mu"), g("mm_std/in/S"))
    close(M, "mm_std/out/M")
    close(S, "mm_std/out/S")
    close(C, "mm_std/out/C")


def test_mm_diff_through_the_linear_mean_equivalence():
    """A zero-mean GP on differences == a GP on absolute targets with phi = [I, 0] (PILCO's
    difference targets as a linear mean)."""
    X = g("gp_full/in/X")
    deltas = g("mm_diff/in/targets")
    ell, sf2, sn2 = g("gp_full/in/ell"), g("gp_full/in/sf2"), g("gp_full/in/sn2")
    diff_model = core.gp_exact(X, deltas, ell, sf2, sn2)
    close(diff_model.beta, "mm_diff/out/beta")
    phi = np.hstack([np.eye(4), np.zeros((4, 1))])
    absolute = core.gp_exact(X, X[:, :4] + deltas, ell, sf2, sn2, phi, np.zeros(4))
    M, S, C = core.gp_moments(absolute, g("mm_diff/in/mu"), g("mm_diff/in/S"))
    close(M, "mm_diff/out/M")
    close(S, "mm_diff/out/S")
    close(C, "mm_diff/out/C")
    # And the explicit difference formula of §1.5 on the zero-mean model.
    mu, Sig = g("mm_diff/in/mu"), g("mm_diff/in/S")
    M_d, S_d, C_d = core.gp_moments(diff_model, mu, Sig)
    P = np.hstack([np.eye(4), np.zeros((4, 1))])
    cross = P @ Sig @ np.asarray(C_d)
    close(P @ mu + M_d, "mm_diff/out/M")
    close(P @ Sig @ P.T + S_d + cross + cross.T, "mm_diff/out/S")
    close(P.T + C_d, "mm_diff/out/C")


def test_fitc():
    model = core.gp_fitc(
        g("gp_full/in/X"), g("gp_full/in/Y"), g("fitc/in/Xu"),
        *(g(f"gp_full/in/{k}") for k in ("ell", "sf2", "sn2", "phi", "b")),
    )
    close(model.beta, "fitc/out/beta")
    close(model.variance_matrix, "fitc/out/Kvar")
    M, S, C = core.gp_moments(model, g("fitc/in/mu"), g("fitc/in/S"))
    close(M, "fitc/out/M")
    close(S, "fitc/out/S")
    close(C, "fitc/out/C")
    nlml = core.fitc_nlml(
        g("gp_full/in/X"), g("gp_full/in/Y"), g("fitc/in/Xu"),
        *(g(f"gp_full/in/{k}") for k in ("ell", "sf2", "sn2", "phi", "b")),
    )
    close(nlml, "fitc/out/nlml_per_output")


def test_mm_hier():
    M, Sm, Vbar, C = core.gp_moments_hierarchical(
        full_model(), g("mm_hier/in/mu"), g("mm_hier/in/S"), g("mm_hier/in/V")
    )
    close(M, "mm_hier/out/M")
    close(Sm, "mm_hier/out/Sm")
    close(Vbar, "mm_hier/out/Vbar")
    close(C, "mm_hier/out/C")


def test_gtrig():
    M, V, C = core.trig_moments(g("gtrig/in/m"), g("gtrig/in/v"), g("gtrig/in/idx"))
    close(M, "gtrig/out/M")
    close(V, "gtrig/out/V")
    close(C, "gtrig/out/C")


def test_squash():
    M, S, C = core.squash_moments(g("squash/in/m"), g("squash/in/S"), g("squash/in/umax"))
    close(M, "squash/out/M")
    close(S, "squash/out/S")
    close(C, "squash/out/C")


def test_policy():
    pol = policy()
    M, S, C = core.policy_moments(pol, g("policy/in/m"), g("policy/in/S"))
    close(M, "policy/out/M")
    close(S, "policy/out/S")
    close(C, "policy/out/C")
    close(core.policy_action(pol, g("policy/in/x_points")), "policy/out/u_points")
    single = core.policy_action(pol, g("policy/in/x_points")[1])
    np.testing.assert_allclose(single, g("policy/out/u_points")[1], rtol=RTOL, atol=ATOL)


def test_cost_paper():
    m, S = g("cost_paper/in/m"), g("cost_paper/in/S")
    l, sigma_c = float(g("cost_paper/in/l")), float(g("cost_paper/in/sigma_c"))
    E, Var = core.cartpole_cost_moments(m, S, l, sigma_c)
    close(E, "cost_paper/out/E")
    close(Var, "cost_paper/out/Var")
    close(np.atleast_1d(core.cartpole_cost(m, l, sigma_c)), "cost_paper/out/point")


def test_filter_exec():
    m, V = core.filter_update(*(g(f"filter_exec/in/{k}") for k in ("m", "V", "z", "Seps")))
    close(m, "filter_exec/out/m_post")
    close(V, "filter_exec/out/V_post")


def test_filter_pred():
    mu_m, Sig_m, Vbar, Seps = (g(f"filter_pred/in/{k}") for k in ("mu_m", "Sig_m", "Vbar", "Seps"))
    mu_u, Sig_u, V_u = core.belief_update(mu_m, Sig_m, Vbar, Seps)
    close(mu_u, "filter_pred/out/mu_u")
    close(Sig_u, "filter_pred/out/Sig_u")
    close(V_u, "filter_pred/out/V_u")
    close(core.belief_observation_joint(Sig_m, Vbar, Seps), "filter_pred/out/joint_cov")


def fstep_inputs():
    return tuple(g(f"fstep/in/{k}") for k in ("mu_m", "Sig_m", "Vbar", "Seps", "Sw"))


@pytest.fixture(scope="module")
def fstep_parts():
    return core.filtered_step_parts(full_model(), policy(), *fstep_inputs())


@pytest.mark.parametrize("field", core.FilteredStepParts._fields)
def test_fstep(field, fstep_parts):
    close(getattr(fstep_parts, field), f"fstep/out/{field}")


def test_fstep_public_step_matches_parts():
    mu, Sig, V = core.filtered_step(full_model(), policy(), *fstep_inputs())
    close(mu, "fstep/out/mu_next")
    close(Sig, "fstep/out/Sig_next")
    close(V, "fstep/out/V_next")


def test_ustep():
    mu, Sig = core.unfiltered_step(
        full_model(), policy(), *(g(f"ustep/in/{k}") for k in ("mu_x", "Sig_x", "Seps", "Sw"))
    )
    close(mu, "ustep/out/mu_next")
    close(Sig, "ustep/out/Sig_next")
    mu_x, Sig_x, Seps = (g(f"ustep/in/{k}") for k in ("mu_x", "Sig_x", "Seps"))
    from algorithms.core.prediction import joint_with_action

    _, Sig_tilde, _ = joint_with_action(mu_x, Sig_x, Sig_x + Seps, policy())
    close(Sig_tilde, "ustep/out/Sig_tilde")


def test_mapstep():
    m_next, u = core.map_step(full_model(), policy(), g("mapstep/in/m"))
    close(m_next, "mapstep/out/m_next")
    close(u, "mapstep/out/u")


def rollout_inputs():
    return tuple(g(f"rollout_filtered/in/{k}") for k in ("mu0", "V0", "Seps", "Sw"))


# The rollout cases' cost: the paper's, l = 0.2 m and sigma_c = 0.25 m (those of cost_paper).
PAPER_COST = core.SaturatingCost(0.2, 0.25)


def rollout_steps() -> int:
    return int(g("rollout_filtered/in/H")) - 1  # H rows t = 0..H-1


def test_rollout_filtered():
    out = core.rollout_filtered(policy(), full_model(), *rollout_inputs(), rollout_steps(),
                                PAPER_COST)
    H = rollout_steps() + 1
    rows = np.concatenate(
        [out.mu_m, out.Sig_m.reshape(H, -1), out.Vbar.reshape(H, -1), out.cost_mean[:, None]], 1
    )
    close(rows, "rollout_filtered/out/rows")


def test_rollout_unfiltered():
    out = core.rollout_unfiltered(policy(), full_model(), *rollout_inputs(), rollout_steps(),
                                  PAPER_COST)
    H = rollout_steps() + 1
    rows = np.concatenate([out.mean, out.cov.reshape(H, -1), out.cost_mean[:, None]], 1)
    close(rows, "rollout_unfiltered/out/rows")


def test_rollout_map():
    out = core.rollout_map(policy(), full_model(), *rollout_inputs(), rollout_steps(), PAPER_COST)
    close(np.concatenate([out.mean, out.cost[:, None]], 1), "rollout_map/out/rows")


def test_direct():
    nll, terms = core.direct_nll(
        full_model(), *(g(f"direct/in/{k}") for k in ("Z", "U", "m0", "S0", "Sw", "Seps"))
    )
    close(nll, "direct/out/nll")
    close(terms, "direct/out/terms")


def test_a_wrong_core_fails_the_vectors():
    """The comparison is sharp enough to catch a 1e-6 relative error in an input."""
    X = g("gp_full/in/X") * (1 + 1e-6)
    model = core.gp_exact(X, *(g(f"gp_full/in/{k}") for k in ("Y", "ell", "sf2", "sn2", "phi",
                                                              "b")))
    with pytest.raises(AssertionError):
        close(model.beta, "gp_full/out/beta")
