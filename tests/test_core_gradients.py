"""Gradient checks (reverse mode vs finite differences) of the core's differentiable pieces."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import algorithms.core as core
from tests.problems import (
    D,
    random_fitc,
    random_gp,
    random_input,
    random_policy,
    random_spd,
)

# Central differences in float64 with eps = 1e-6 reach ~1e-8 relative accuracy.
TOL = dict(atol=1e-6, rtol=1e-6, eps=1e-6)


def check_jitted_grads(f, args):
    """``check_grads`` (reverse mode vs central differences) on the jit-compiled ``f``."""
    check_grads(jax.jit(f), args, order=1, modes=["rev"], **TOL)


def sym(B):
    return 0.5 * (B + B.T)


def flat_outputs(outputs):
    return jnp.concatenate([jnp.ravel(o) for o in outputs])


@pytest.mark.parametrize("singular", [None, "action"])
def test_gp_moments_gradients_wrt_input(singular):
    model = random_gp(0)
    mu, S = random_input(0, singular)
    check_jitted_grads(lambda m, B: flat_outputs(core.gp_moments(model, m, sym(B))),
                (mu, S))


def test_gp_moments_gradients_wrt_parameters():
    model = random_gp(1)
    mu, S = random_input(1)

    def f(lengthscales, signal_var, beta, phi):
        m = dataclasses.replace(model, lengthscales=lengthscales, signal_var=signal_var,
                                beta=beta, phi=phi)
        return flat_outputs(core.gp_moments(m, mu, S))

    check_jitted_grads(f, (model.lengthscales, model.signal_var, model.beta, model.phi))


@pytest.mark.parametrize("kind", ["exact", "fitc"])
def test_gp_moments_known_action_equals_the_zero_action_block(kind):
    """``gp_moments_known_action(m, V, u)`` is ``gp_moments([m; u], blkdiag(V, 0))``: the same
    values (C: its state rows) and the same gradients w.r.t. the input and the model, the
    action's length-scales included."""
    model = random_gp(10) if kind == "exact" else random_fitc(10)
    mu, S = random_input(10)
    m, u, V = mu[:D], mu[D:], S[:D, :D]

    def both(m, V, u, lengthscales, signal_var, beta):
        moved = dataclasses.replace(model, lengthscales=lengthscales, signal_var=signal_var,
                                    beta=beta)
        M, Sf, C = core.gp_moments_known_action(moved, m, sym(V), u)
        joint = jnp.zeros((D + u.shape[0],) * 2).at[:D, :D].set(sym(V))  # blkdiag(V, 0)
        M_ref, S_ref, C_ref = core.gp_moments(moved, jnp.concatenate([m, u]), joint)
        return flat_outputs((M, Sf, C)), flat_outputs((M_ref, S_ref, C_ref[:D]))

    args = (m, V, u, model.lengthscales, model.signal_var, model.beta)
    got, want = jax.jit(both)(*args)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-13)
    weights = np.random.default_rng(10).standard_normal(got.shape)
    grads = [jax.jit(jax.grad(lambda *a, i=i: jnp.dot(weights, both(*a)[i]),
                              argnums=tuple(range(len(args)))))(*args) for i in (0, 1)]
    for g_got, g_want in zip(*grads, strict=True):
        np.testing.assert_allclose(g_got, g_want, rtol=1e-10, atol=1e-12)
    check_jitted_grads(lambda m, V, u: flat_outputs(core.gp_moments_known_action(model, m,
                                                                                 sym(V), u)),
                       (m, V, u))


def test_gp_training_data_gradient_through_gp_exact():
    rng = np.random.default_rng(2)
    X = rng.standard_normal((15, 5))
    Y = np.sin(X[:, :4])
    mu, S = random_input(2)

    def f(log_ell):
        m = core.gp_exact(X, Y, jnp.exp(log_ell), jnp.ones(4), 0.01 * jnp.ones(4))
        return flat_outputs(core.gp_moments(m, mu, S))

    check_jitted_grads(f, (np.zeros((4, 5)),))


def test_gp_moments_hierarchical_gradients():
    model = random_gp(3)
    mu, S = random_input(3)
    rng = np.random.default_rng(3)
    V = np.zeros((5, 5))
    V[:D, :D] = random_spd(rng, D, 0.2)
    check_jitted_grads(
        lambda m, B, C: flat_outputs(core.gp_moments_hierarchical(model, m, sym(B), sym(C))),
        (mu, S, V))


def test_policy_moments_gradients():
    policy = random_policy(4)
    rng = np.random.default_rng(4)
    m = rng.standard_normal(D)
    S = random_spd(rng, D, 0.3)
    check_jitted_grads(lambda mm, B: flat_outputs(core.policy_moments(policy, mm, sym(B))),
                (m, S))

    def wrt_parameters(centers, weights, lengthscales):
        p = dataclasses.replace(policy, centers=centers, weights=weights,
                                lengthscales=lengthscales)
        return flat_outputs(core.policy_moments(p, m, S))

    check_jitted_grads(wrt_parameters, (policy.centers, policy.weights, policy.lengthscales))


def test_cost_moments_gradients():
    rng = np.random.default_rng(5)
    m = np.array([0.1, 0.4, 0.2, -0.3])
    S = random_spd(rng, D, 0.2)
    check_jitted_grads(lambda mm, B: jnp.stack(core.cartpole_cost_moments(mm, sym(B))), (m, S))


COST = core.SaturatingCost(0.2, 0.25)  # the paper's: l = 0.2 m, sigma_c = 0.25 m


def rollout_problem(seed=6):
    model = random_gp(seed)
    policy = random_policy(seed)
    rng = np.random.default_rng(seed)
    mu0 = np.array([0.0, np.pi, 0.0, 0.0]) + 0.1 * rng.standard_normal(D)
    V0 = 0.04 * np.eye(D)
    Seps = np.diag([0.03, 0.03, 0.9, 0.9]) ** 2 / 10
    Sw = 1e-4 * np.eye(D)
    return model, policy, mu0, V0, Seps, Sw


@pytest.mark.parametrize("objective", [core.expected_cost_filtered, core.expected_cost_unfiltered])
def test_rollout_total_cost_gradient_wrt_policy(objective):
    model, policy, mu0, V0, Seps, Sw = rollout_problem()

    def f(centers, weights, lengthscales):
        p = dataclasses.replace(policy, centers=centers, weights=weights,
                                lengthscales=lengthscales)
        return objective(p, model, mu0, V0, Seps, Sw, 8, COST)

    check_jitted_grads(f, (policy.centers, policy.weights, policy.lengthscales))


def test_value_and_grad_helpers_agree_with_the_objective():
    model, policy, mu0, V0, Seps, Sw = rollout_problem(7)
    value, grad = core.value_and_grad_filtered(policy, model, mu0, V0, Seps, Sw, 10, COST)
    assert np.isclose(value, core.expected_cost_filtered(policy, model, mu0, V0, Seps, Sw, 10,
                                                         COST))
    leaves = jax.tree_util.tree_leaves(grad)
    assert all(np.all(np.isfinite(leaf)) for leaf in leaves)
    assert float(jnp.linalg.norm(grad.weights)) > 0
    value_map, grad_map = core.value_and_grad_map(policy, model, mu0, V0, Seps, Sw, 10, COST)
    assert np.isfinite(value_map)
    assert all(np.all(np.isfinite(leaf)) for leaf in jax.tree_util.tree_leaves(grad_map))


POLICY_FIELDS = ("centers", "weights", "lengthscales")  # RBFPolicy.umax is static


def directional_fd(f, policy, direction, eps=TOL["eps"]):
    """Central difference of ``f(policy)`` along ``direction`` (a dict of the policy's fields)."""

    def moved(step):
        return dataclasses.replace(policy, **{k: getattr(policy, k) + step * direction[k]
                                              for k in POLICY_FIELDS})

    return (float(f(moved(eps))) - float(f(moved(-eps)))) / (2 * eps)


@pytest.mark.parametrize("seed", [6, 7])
def test_value_and_grad_map_matches_finite_differences(seed):
    """``value_and_grad_map`` (the MAP baseline's optimiser input): its value is
    ``total_cost_map`` and its gradient, along a random unit direction in the policy's
    parameter space, matches a float64 central difference of ``total_cost_map``."""
    model, policy, mu0, V0, Seps, Sw = rollout_problem(seed)
    horizon = 10
    value, grad = core.value_and_grad_map(policy, model, mu0, V0, Seps, Sw, horizon=horizon,
                                          cost=COST)
    objective = jax.jit(lambda p: core.total_cost_map(p, model, mu0, V0, Seps, Sw, horizon, COST))
    assert np.isclose(float(value), float(objective(policy)), rtol=1e-12, atol=0.0)
    assert grad.umax == policy.umax  # static: no gradient flows into the action bound
    rng = np.random.default_rng(100 + seed)
    direction = {k: rng.standard_normal(np.shape(getattr(policy, k))) for k in POLICY_FIELDS}
    norm = np.sqrt(sum(np.sum(v**2) for v in direction.values()))
    direction = {k: v / norm for k, v in direction.items()}
    analytic = sum(float(np.sum(np.asarray(getattr(grad, k)) * direction[k]))
                   for k in POLICY_FIELDS)
    numeric = directional_fd(objective, policy, direction)
    print(f"seed {seed}: value {float(value):.6f}, directional derivative analytic "
          f"{analytic:.10f} vs central difference {numeric:.10f}")
    assert abs(analytic) > 1e-3  # the direction is not (nearly) orthogonal to the gradient
    np.testing.assert_allclose(analytic, numeric, rtol=TOL["rtol"], atol=TOL["atol"])


def test_gradients_are_finite_at_zero_belief_mean_covariance():
    """t = 0 of the filtered rollout has Sigma^m = 0 (the belief mean starts known): nothing
    may be inverted."""
    model, policy, mu0, V0, Seps, Sw = rollout_problem(8)
    grad = jax.jit(jax.grad(
        lambda S: jnp.sum(flat_outputs(core.filtered_step(model, policy, mu0, S, V0, Seps, Sw)))
    ))(jnp.zeros((D, D)))
    assert np.all(np.isfinite(grad))
