"""The shared L-BFGS driver: it lowers the objective, rejects non-finite steps and never
returns a point worse than its start."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import algorithms.core  # noqa: F401  (float64)
from algorithms.core.optimize import LBFGSConfig, minimize


def rosenbrock(params):
    x, y = params["x"], params["y"]
    return jnp.sum(100.0 * (y - x**2) ** 2 + (1.0 - x) ** 2)


ROSENBROCK = jax.jit(jax.value_and_grad(rosenbrock))


def test_lowers_a_smooth_objective_to_its_minimum():
    start = {"x": jnp.array([-1.2, 0.5]), "y": jnp.array([1.0, -0.3])}
    result = minimize(ROSENBROCK, start, LBFGSConfig(max_iterations=200))
    assert result.value < 1e-10 < result.initial_value
    np.testing.assert_allclose(result.params["x"], 1.0, atol=1e-5)
    assert np.all(np.diff(result.history) <= 0)  # the best value never rises
    assert result.rejected == 0


def test_rejects_non_finite_steps_and_keeps_its_best_point():
    """A bowl centred at x = 3 whose value is NaN beyond |x| >= 2: steps towards the centre
    overshoot into the NaN region and are rejected; the result is the lowest finite value
    evaluated, inside the domain."""

    def objective(x):
        value = jnp.sum((x - 3.0) ** 2)
        return jnp.where(jnp.all(jnp.abs(x) < 2.0), value, jnp.nan)

    value_and_grad = jax.jit(jax.value_and_grad(objective))
    seen = {"nan": 0, "finite": []}

    def recording(x):
        value, grad = value_and_grad(x)
        if np.isfinite(float(value)):
            seen["finite"].append(float(value))
        else:
            seen["nan"] += 1
        return value, grad

    start = jnp.array([-1.5, 1.0, 0.0])
    result = minimize(recording, start, LBFGSConfig(max_iterations=100))
    assert result.rejected == seen["nan"] >= 1
    assert np.isfinite(result.value) and result.value < 0.3 * result.initial_value
    assert np.all(np.abs(np.asarray(result.params)) < 2.0)
    assert result.value == min(seen["finite"]) == float(objective(result.params))


def test_failed_evaluations_are_rejected_and_the_optimiser_still_converges():
    """NaN on the 2nd to 6th evaluations (as a solver failure would give): the optimiser backs
    off, goes on and reaches the minimum."""
    calls = {"count": 0}

    def flaky(params):
        calls["count"] += 1
        value, grad = ROSENBROCK(params)
        return (jnp.nan, grad) if 2 <= calls["count"] <= 6 else (value, grad)

    start = {"x": jnp.array([-1.2]), "y": jnp.array([1.0])}
    result = minimize(flaky, start, LBFGSConfig(max_iterations=300))
    assert result.rejected == 5
    assert result.value < 1e-10


def test_never_returns_a_point_worse_than_its_start():
    """An objective that is NaN everywhere but at the start: nothing better exists."""
    start = jnp.array([0.3, -0.2])

    def value_and_grad(x):
        at_start = bool(jnp.all(x == start))
        value = jnp.sum(x**2) if at_start else jnp.nan
        return value, 2.0 * x

    result = minimize(value_and_grad, start, LBFGSConfig(max_iterations=10))
    np.testing.assert_array_equal(result.params, start)
    assert result.value == result.initial_value
    assert result.rejected >= 1


def test_a_non_finite_start_is_an_error():
    with pytest.raises(ValueError, match="not finite at the start"):
        minimize(lambda x: (jnp.nan, x), jnp.ones(2))


def test_bounds_are_respected():
    start = {"x": jnp.array([0.5]), "y": jnp.array([0.5])}
    result = minimize(ROSENBROCK, start, lower={"x": jnp.array([0.0]), "y": jnp.array([0.0])},
                      upper={"x": jnp.array([0.8]), "y": jnp.array([2.0])})
    assert float(result.params["x"][0]) == pytest.approx(0.8)
    with pytest.raises(ValueError, match="outside the bounds"):
        minimize(ROSENBROCK, {"x": jnp.array([2.0]), "y": jnp.array([0.0])},
                 lower={"x": jnp.array([0.0]), "y": jnp.array([0.0])},
                 upper={"x": jnp.array([1.0]), "y": jnp.array([1.0])})
