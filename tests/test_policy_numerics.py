"""The trigonometric and squashing moments stay finite, with finite gradients, at the very large
variances of predictions that spread over many turns of the pole."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import algorithms.core as core
from algorithms.core.policy import damped_expm1


@pytest.mark.parametrize("variance", [1e-12, 0.3, 29.0, 31.0, 713.0, 5e4])
def test_trig_moments_are_finite_and_tend_to_the_uniform_angle(variance):
    m = np.array([0.3, 13.9, -1.2, 2.0])
    S = np.diag([0.4, variance, 11.0, 3.0])
    S[1, 3] = S[3, 1] = 0.5 * np.sqrt(variance * 3.0)
    M, V, C = core.trig_moments(m, S, (1,))
    assert np.all(np.isfinite(M)) and np.all(np.isfinite(V)) and np.all(np.isfinite(C))
    # exact: Var[sin] = (1 - e^{-2v} cos 2m) / 2 - e^{-v} sin^2 m
    expected_var_sin = 0.5 * (1 - np.exp(-2 * variance) * np.cos(2 * m[1])) - np.exp(
        -variance) * np.sin(m[1]) ** 2
    np.testing.assert_allclose(V[0, 0], expected_var_sin, rtol=1e-9, atol=1e-15)
    grad = jax.grad(lambda s: jnp.sum(core.trig_moments(m, s, (1,))[1]))(jnp.asarray(S))
    assert np.all(np.isfinite(grad))
    cost, cost_var = core.cartpole_cost_moments(m, S)
    assert np.isfinite(cost) and np.isfinite(cost_var) and 0 <= cost <= 1


def test_squash_moments_are_finite_for_a_very_uncertain_policy_output():
    for variance in (0.1, 61.8, 300.0, 1e4):
        M, S, C = core.squash_moments(np.array([0.2]), np.array([[variance]]), np.array([10.0]))
        assert np.all(np.isfinite(M)) and np.all(np.isfinite(S)) and np.all(np.isfinite(C))
        assert 0 <= S[0, 0] <= 100.0 * (1 + 1e-12)
    M, S, _ = core.squash_moments(np.array([0.2]), np.array([[1e4]]), np.array([10.0]))
    np.testing.assert_allclose(M, 0.0, atol=1e-12)  # the sine of a uniform phase averages out


def test_damped_expm1_is_the_formula_and_continuous_at_the_switch():
    h = np.array(60.0)
    for c in (-45.0, -30.0, -1e-9, 0.0, 1e-9, 2.5, 30.0, 45.0):
        exact = 0.5 * np.exp(-h) * np.expm1(c)
        np.testing.assert_allclose(damped_expm1(c, h), exact, rtol=1e-12, atol=1e-300)
    below = damped_expm1(np.nextafter(30.0, 0.0), h)
    above = damped_expm1(np.nextafter(30.0, 60.0), h)
    np.testing.assert_allclose(below, above, rtol=1e-12)
