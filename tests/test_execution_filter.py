"""The execution filter (paper eqs. 2-4) batched over many controllers with vmap."""

from __future__ import annotations

import jax
import numpy as np

import algorithms.core as core
from tests.problems import D, random_gp, random_policy, random_spd


def test_vmapped_execution_filter_step_equals_one_at_a_time():
    model = random_gp(0)
    policy = random_policy(0)
    rng = np.random.default_rng(0)
    batch = 100
    m = rng.standard_normal((batch, D))
    V = np.stack([random_spd(rng, D, 0.2) for _ in range(batch)])
    z = m + 0.1 * rng.standard_normal((batch, D))
    Seps = np.diag([0.03, 0.03, 0.9, 0.9]) ** 2
    Sw = 1e-4 * np.eye(D)
    batched = jax.jit(
        jax.vmap(core.execution_filter_step, in_axes=(None, None, 0, 0, 0, None, None))
    )
    outputs = batched(model, policy, m, V, z, Seps, Sw)
    for i in (0, 17, 99):
        single = core.execution_filter_step(model, policy, m[i], V[i], z[i], Seps, Sw)
        for got, want in zip(outputs, single, strict=True):
            np.testing.assert_allclose(got[i], want, rtol=1e-12, atol=1e-14)


def test_execution_filter_step_pieces():
    """update -> u = pi(m_{t|t}) -> prediction at N([m; u], blkdiag(V, 0)) plus Sw."""
    model = random_gp(1)
    policy = random_policy(1)
    rng = np.random.default_rng(1)
    m, V = rng.standard_normal(D), random_spd(rng, D, 0.2)
    z = m + 0.1 * rng.standard_normal(D)
    Seps, Sw = np.diag(rng.uniform(0.01, 0.1, D)), np.diag(rng.uniform(1e-4, 1e-3, D))
    u, m_post, V_post, m_next, V_next = core.execution_filter_step(model, policy, m, V, z, Seps, Sw)
    m_ref, V_ref = core.filter_update(m, V, z, Seps)
    np.testing.assert_allclose(m_post, m_ref, rtol=1e-13)
    np.testing.assert_allclose(u, core.policy_action(policy, m_ref), rtol=1e-13)
    joint = np.zeros((D + 1, D + 1))
    joint[:D, :D] = V_ref
    M, S, _ = core.gp_moments(model, np.concatenate([m_ref, np.asarray(u)]), joint)
    np.testing.assert_allclose(m_next, M, rtol=1e-13)
    np.testing.assert_allclose(V_next, np.asarray(S) + Sw, rtol=1e-12)
    # The posterior is tighter than the prior and than the observation noise.
    assert np.all(np.linalg.eigvalsh(V - np.asarray(V_post)) > -1e-12)
    assert np.all(np.linalg.eigvalsh(Seps - np.asarray(V_post)) > -1e-12)
