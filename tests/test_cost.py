"""The cost as data: ``algorithms.core.SaturatingCost``, built from the problem.

Its moments against an independent numpy closed form and against Monte Carlo at a pole length
other than the paper's, its point value against the simulator's reward, its behaviour as a
pytree under ``jit`` (one compilation per shape of cost), and the layering it serves: the core
imports nothing of the task, the run layer only the core's public names.
"""

from __future__ import annotations

import ast
import inspect
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import algorithms.core as core
from algorithms.problem import COST_WIDTH, POLE_LENGTH, ControlProblem, saturating_cost
from tests.mc_stats import assert_mc_agrees, batch_statistics, sample_gaussian
from tests.problems import D, random_gp, random_policy, random_spd
from tests.test_core_mc import trig_feature_moments

ROOT = Path(__file__).resolve().parents[1]
COSTS = [core.SaturatingCost(0.2, 0.25), core.SaturatingCost(0.5, 0.25),
         core.SaturatingCost(0.2, (0.25, 0.1)), core.SaturatingCost(0.5, (0.25, 0.1, 0.6))]


def random_state(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A state distribution ``m (4,)``, ``S (4, 4)`` anywhere between hanging and upright."""
    rng = np.random.default_rng(seed)
    m = np.array([0.3, np.pi, 1.0, 2.0]) * rng.uniform(-1.0, 1.0, D)
    return m, random_spd(rng, D, rng.uniform(0.01, 0.5))


def reference_moments(cost: core.SaturatingCost, m: np.ndarray, S: np.ndarray):
    """Mean and variance of the cost at a Gaussian ``y = [x_c, sin th, cos th]`` with the exact
    moments of the trig features of ``x ~ N(m, S)``, in numpy: with ``r = y - y*``,
    ``y* = [0, 0, 1]`` and ``d^2 = r^T W r``, ``W = [[1, -l, 0], [-l, l^2, 0], [0, 0, l^2]]``,
    ``E[exp(-a d^2 / 2)] = det(I + a S_y W)^{-1/2} exp(-a/2 mu_r^T W (I + a S_y W)^{-1} mu_r)``
    for the precisions ``a = 1/sigma_i^2 + 1/sigma_j^2`` (``e_i e_j``) and ``1/sigma_i^2``."""
    l = cost.pole_length
    widths = cost.width if isinstance(cost.width, tuple) else (cost.width,)
    mean_y, cov_y = trig_feature_moments(m, S)
    mu_r = mean_y - np.array([0.0, 0.0, 1.0])
    W = np.array([[1.0, -l, 0.0], [-l, l * l, 0.0], [0.0, 0.0, l * l]])

    def expected_exp(a: float) -> float:
        A = np.eye(3) + a * cov_y @ W
        return float(np.exp(-0.5 * a * mu_r @ W @ np.linalg.solve(A, mu_r))
                     / np.sqrt(np.linalg.det(A)))

    precisions = [1.0 / w**2 for w in widths]
    first = np.mean([expected_exp(p) for p in precisions])
    second = np.mean([expected_exp(p + q) for p in precisions for q in precisions])
    return 1.0 - first, second - first**2


@pytest.mark.parametrize("cost", COSTS, ids=str)
@pytest.mark.parametrize("seed", range(4))
def test_moments_match_an_independent_closed_form(cost, seed):
    """The core's factored form (Cholesky of ``I + B^T S_y B``, rank-2 ``B``) against the direct
    3x3 formula; the contract's ``cartpole_cost_moments`` is the object's to the last bit."""
    m, S = random_state(seed)
    E, Var = cost.moments(m, S)
    E_ref, Var_ref = reference_moments(cost, m, S)
    np.testing.assert_allclose([E, Var], [E_ref, Var_ref], rtol=1e-10, atol=1e-14)
    assert 0.0 <= float(E) <= 1.0 and float(Var) >= 0.0
    E_fn, Var_fn = core.cartpole_cost_moments(m, S, cost.pole_length, cost.width)
    np.testing.assert_array_equal([E_fn, Var_fn], [E, Var])
    x = np.random.default_rng(seed).standard_normal((7, D))
    np.testing.assert_array_equal(core.cartpole_cost(x, cost.pole_length, cost.width),
                                  cost.value(x))


@pytest.mark.parametrize("width", [0.25, (0.25, 0.1)], ids=str)
def test_moments_at_the_authors_pole_length_against_monte_carlo(width):
    """At ``l = 0.5`` (the learners' default geometry; the MC tests of ``test_core_mc`` use the
    paper's 0.2): the cost evaluated from its definition at a Gaussian ``[x_c, sin, cos]``.
    Negative control: the moments of the paper's pole length are rejected."""
    cost = core.SaturatingCost(0.5, width)
    m, S = np.array([0.1, 0.8, 0.2, -0.5]), random_spd(np.random.default_rng(3), D, 0.1)
    mean_y, cov_y = trig_feature_moments(m, S)
    y = sample_gaussian(np.random.default_rng(21), mean_y, cov_y, 1_000_000)
    d2 = (y[:, 0] - 0.5 * y[:, 1]) ** 2 + (0.5 - 0.5 * y[:, 2]) ** 2
    widths = width if isinstance(width, tuple) else (width,)
    samples = {"c": 1.0 - np.mean([np.exp(-d2 / (2 * w**2)) for w in widths], axis=0)}
    est_E, se_E = batch_statistics(samples, lambda s: s["c"].mean())
    est_V, se_V = batch_statistics(samples, lambda s: s["c"].var(ddof=1))
    E, Var = cost.moments(m, S)
    assert_mc_agrees(f"cost E l=0.5 {width}", E, est_E, se_E)
    assert_mc_agrees(f"cost Var l=0.5 {width}", Var, est_V, se_V)
    E_wrong, _ = core.SaturatingCost(0.2, width).moments(m, S)
    with pytest.raises(AssertionError):
        assert_mc_agrees(f"WRONG cost E (l = 0.2) {width}", E_wrong, est_E, se_E)


@pytest.mark.parametrize("width", [0.25, 0.1, (0.25, 0.1, 0.6)], ids=str)
def test_the_point_cost_is_the_simulators_reward(width):
    """``SaturatingCost.value`` (JAX, the learners') and ``algorithms.problem.saturating_cost``
    (numpy, the simulator's reward ``1 - c``) are one formula in two namespaces."""
    rng = np.random.default_rng(4)
    x = np.column_stack([rng.uniform(-2, 2, 200), rng.uniform(-4, 4, 200),
                         rng.standard_normal((200, 2))])
    for l in (0.2, 0.5):
        np.testing.assert_allclose(np.asarray(core.SaturatingCost(l, width).value(x)),
                                   saturating_cost(x, l, width), rtol=1e-14, atol=1e-15)


def test_the_problem_builds_the_cost_and_the_contract_defaults_are_the_problems():
    problem = ControlProblem(pole_length=0.5, cost_width=(0.25, 0.1))
    assert problem.cost == core.SaturatingCost(0.5, (0.25, 0.1))
    assert ControlProblem().cost == core.SaturatingCost(POLE_LENGTH, COST_WIDTH)
    assert core.SaturatingCost(0.2, [0.25, 0.1]) == core.SaturatingCost(0.2, (0.25, 0.1))
    assert len({core.SaturatingCost(0.2, 0.25), ControlProblem().cost}) == 1  # hashable
    for function in (core.cartpole_cost, core.cartpole_cost_moments):
        parameters = inspect.signature(function).parameters
        assert (parameters["l"].default, parameters["sigma_c"].default) == (POLE_LENGTH,
                                                                             COST_WIDTH)


def test_equal_costs_share_one_compilation_and_different_ones_give_different_results():
    """The cost is a pytree of its parameters: equal costs (distinct objects) reuse one compiled
    rollout, so does another pole length (traced data, a different result), and a mixture of
    two widths (another tree shape) compiles once more."""
    model, policy = random_gp(3), random_policy(3)
    mu0, V0 = np.array([0.0, np.pi, 0.0, 0.0]), 0.04 * np.eye(D)
    Seps, Sw = 1e-3 * np.eye(D), 1e-4 * np.eye(D)

    def rollout(cost):
        return core.rollout_unfiltered(policy, model, mu0, V0, Seps, Sw, 3, cost).cost_mean

    before = core.rollout_unfiltered._cache_size()
    first = rollout(core.SaturatingCost(0.2, 0.25))
    np.testing.assert_array_equal(rollout(core.SaturatingCost(0.2, 0.25)), first)
    longer = rollout(core.SaturatingCost(0.5, 0.25))
    assert core.rollout_unfiltered._cache_size() == before + 1
    assert np.all(np.abs(np.asarray(longer) - np.asarray(first)) > 1e-6)
    mixture = rollout(core.SaturatingCost(0.2, (0.25, 0.1)))
    assert core.rollout_unfiltered._cache_size() == before + 2
    assert not np.allclose(mixture, first)
    moments = jax.jit(lambda cost, m, S: cost.moments(m, S))
    m, S = random_state(0)
    np.testing.assert_allclose(moments(COSTS[0], m, S), COSTS[0].moments(m, S), rtol=1e-13)
    assert not np.allclose(moments(COSTS[1], m, S), moments(COSTS[0], m, S))
    assert moments._cache_size() == 1


# What the core may import outside itself: the package (which imports nothing itself) and the
# process set-up of its Direct workers.
CORE_MAY_IMPORT = ["algorithms", "algorithms.runtime"]


def test_the_core_imports_nothing_of_the_task():
    """``import algorithms.core`` loads no ``algorithms`` module but the core's own and the
    process set-up (in a fresh interpreter), and no core module names another, at any depth of
    its code (lazy imports included): not ``algorithms.problem``, which holds the task."""
    code = ("import sys, algorithms.core\n"
            "print(sorted(m for m in sys.modules if m.startswith('algorithms')\n"
            f"             and m not in {CORE_MAY_IMPORT}\n"
            "             and not m.startswith('algorithms.core')))")
    environment = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    result = subprocess.run([sys.executable, "-c", code], env=environment, cwd=ROOT,
                            capture_output=True, text=True, timeout=300, check=True)
    assert result.stdout.strip() == "[]"
    for path in sorted((ROOT / "algorithms" / "core").glob("*.py")):
        outside = [name for name in _imported_modules(path)
                   if name.startswith("algorithms") and not name.startswith("algorithms.core")
                   and name not in CORE_MAY_IMPORT]
        assert not outside, f"{path.name} imports {outside}"


def test_the_run_layer_uses_the_cores_public_names_only():
    """``harness`` imports the core as ``algorithms.core`` (the flat namespace), only names in
    its ``__all__``, and reads no ``_``-prefixed attribute of it."""
    public = set(core.__all__)
    for path in sorted((ROOT / "harness").rglob("*.py")):
        tree = ast.parse(path.read_text())
        aliases = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith(
                    "algorithms.core"):
                assert node.module == "algorithms.core", f"{path}: from {node.module} import"
                names = {alias.name for alias in node.names}
                assert names <= public, f"{path}: {sorted(names - public)} not public"
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.startswith("algorithms.core"):
                        assert alias.name == "algorithms.core", f"{path}: import {alias.name}"
                        aliases.add(alias.asname or alias.name)
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id in aliases):
                assert node.attr in public, f"{path}: core.{node.attr} is not public"


def _imported_modules(path: Path) -> list[str]:
    """What the imports in ``path`` name: ``import a.b`` gives ``a.b``, ``from a import b``
    gives ``a.b`` (a module or a name in ``a``)."""
    names = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path.name}: a relative import"
            names += [f"{node.module}.{alias.name}" for alias in node.names]
    return names
