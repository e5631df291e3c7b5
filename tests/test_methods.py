"""The methods as plugins: the registry, and what the four methods' predictions must satisfy."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import algorithms
import algorithms.core as core
from algorithms.controllers import FILTERED
from algorithms.dynamics import Dynamics
from algorithms.methods import Method, get_method, method_names, register_method
from algorithms.methods.predictions import unfiltered
from algorithms.policy import PolicyConfig, initial_policy_params, policy_weights, rbf_policy
from algorithms.policy_search import PolicySearchConfig, optimise_policy, predict
from algorithms.problem import ControlProblem
from tests.problems import random_fitc

PROBLEM = ControlProblem(horizon=15)
PAPER_METHODS = ("dallaire", "deisenroth-peters", "filtered-pilco", "pilco")


def _dynamics() -> Dynamics:
    model = random_fitc(seed=4, M=12)
    Seps = jnp.diag((3 * jnp.array([0.01, 0.01, 0.3, 0.3])) ** 2)
    return Dynamics(model, Seps, 1e-4 * jnp.eye(4))


def test_the_four_methods_are_registered_and_unknown_names_list_them():
    assert set(PAPER_METHODS) <= set(method_names())
    assert set(PAPER_METHODS) <= set(algorithms.method_names())
    with pytest.raises(ValueError) as error:
        get_method("pilko")
    for name in PAPER_METHODS:
        assert name in str(error.value)


def test_a_method_registered_from_outside_is_found_and_names_cannot_clash():
    method = Method("test-latent-pilco", predict=unfiltered, controller=FILTERED,
                    summary="a test method")
    register_method(method, replace=True)
    assert get_method("test-latent-pilco") is method
    with pytest.raises(ValueError, match="already registered"):
        register_method(Method("test-latent-pilco", predict=unfiltered, controller=FILTERED))
    with pytest.raises(ValueError, match="ControllerKind"):
        Method("broken", predict=unfiltered, controller="filter")


def test_pilco_and_deisenroth_peters_predict_and_optimise_identically():
    dynamics = _dynamics()
    start = initial_policy_params(PROBLEM, PolicyConfig(num_basis=12), 3)
    pilco, peters = get_method("pilco"), get_method("deisenroth-peters")
    for a, b in zip(predict(pilco, start, dynamics, PROBLEM),
                    predict(peters, start, dynamics, PROBLEM), strict=True):
        np.testing.assert_array_equal(a, b)
    config = PolicySearchConfig(max_iterations=15)
    first = optimise_policy(pilco, start, dynamics, PROBLEM, config)
    second = optimise_policy(peters, start, dynamics, PROBLEM, config)
    assert first.predicted_cost == second.predicted_cost < first.initial_cost
    for a, b in zip(jax.tree_util.tree_leaves(first.params),
                    jax.tree_util.tree_leaves(second.params), strict=True):
        np.testing.assert_array_equal(a, b)
    assert pilco.controller is not peters.controller  # they differ in execution only


def test_dallaire_predicts_a_deterministic_cost_and_the_others_do_not():
    dynamics = _dynamics()
    params = initial_policy_params(PROBLEM, PolicyConfig(num_basis=12, target_std=1.0), 5)
    map_prediction = predict(get_method("dallaire"), params, dynamics, PROBLEM)
    assert np.all(np.asarray(map_prediction.cost_var) == 0.0)
    assert np.all(np.asarray(map_prediction.state_cov) == 0.0)
    for name in ("pilco", "filtered-pilco"):
        prediction = predict(get_method(name), params, dynamics, PROBLEM)
        assert np.all(np.asarray(prediction.cost_var)[1:] > 0)
        assert prediction.cost_mean.shape == (PROBLEM.horizon + 1,)
    # the MAP trajectory is the GP mean's point recursion from mu_0
    policy = rbf_policy(params, PROBLEM)
    m = PROBLEM.mu0
    for t in range(4):
        np.testing.assert_allclose(map_prediction.state_mean[t], m, rtol=1e-10, atol=1e-12)
        m = np.asarray(core.map_step(dynamics.model, policy, m)[0])


def test_filtered_pilcos_prediction_is_the_core_rollout_on_the_latent_marginal():
    dynamics = _dynamics()
    params = initial_policy_params(PROBLEM, PolicyConfig(num_basis=12), 6)
    prediction = predict(get_method("filtered-pilco"), params, dynamics, PROBLEM)
    rollout = core.rollout_filtered(rbf_policy(params, PROBLEM), dynamics.model, PROBLEM.mu0,
                                    PROBLEM.V0, dynamics.obs_noise_cov,
                                    dynamics.process_noise_cov, PROBLEM.horizon, PROBLEM.cost)
    np.testing.assert_allclose(prediction.state_cov, rollout.Sig_m + rollout.Vbar, rtol=1e-10,
                               atol=1e-14)
    np.testing.assert_allclose(prediction.cost_mean, rollout.cost_mean, rtol=1e-10)


def test_policy_weights_solve_the_pseudo_target_system():
    params = initial_policy_params(PROBLEM, PolicyConfig(num_basis=9), 1)
    weights = np.asarray(policy_weights(params, 0.01))
    centers = np.asarray(params.centers)
    ell = np.exp(np.asarray(params.log_lengthscales))[0]
    K = np.exp(-0.5 * np.sum(((centers[:, None] - centers[None]) / ell) ** 2, axis=-1))
    np.testing.assert_allclose((K + 1e-4 * np.eye(9)) @ weights[0], params.targets[0],
                               rtol=1e-8, atol=1e-10)
    policy = rbf_policy(params, PROBLEM)
    assert policy.umax == (10.0,)
    # umax is the plant's: the gradient of an objective reaches only the trainable parameters
    grad = jax.grad(lambda p: jnp.sum(core.policy_action(rbf_policy(p, PROBLEM),
                                                         jnp.asarray(PROBLEM.mu0))))(params)
    assert set(vars(grad)) == {"centers", "targets", "log_lengthscales"}


def test_a_model_whose_predictions_diverge_leaves_the_policy_unchanged():
    """Every start's predicted cost is NaN (a model fitted to one episode of heavy noise can
    diverge for every policy): the search returns the warm start instead of failing the run."""
    dynamics = _dynamics()
    broken = Dynamics(dynamics.model, dynamics.obs_noise_cov * np.nan, dynamics.process_noise_cov)
    small = PolicyConfig(num_basis=6)
    start = initial_policy_params(PROBLEM, small, 2)
    result = optimise_policy(get_method("pilco"), start, broken, PROBLEM,
                             PolicySearchConfig(max_iterations=3, restarts=1), small)
    assert np.isnan(result.predicted_cost) and result.iterations == 0
    for a, b in zip(jax.tree_util.tree_leaves(result.params), jax.tree_util.tree_leaves(start),
                    strict=True):
        np.testing.assert_array_equal(a, b)


def test_restarts_above_a_threshold_run_only_while_no_start_reached_it():
    """``restart_above``: the fresh starts run one by one while the best predicted cost per
    row is above the threshold; the restarts that do run are those of plain ``restarts``."""
    dynamics = _dynamics()
    small = PolicyConfig(num_basis=6)
    start = initial_policy_params(PROBLEM, small, 2)
    rows = PROBLEM.horizon + 1

    def search(**options):
        return optimise_policy(get_method("pilco"), start, dynamics, PROBLEM,
                               PolicySearchConfig(max_iterations=3, restarts=2, **options),
                               small, seed=5)

    every = search()
    assert len(every.start_costs) == 3
    best_per_row = min(every.start_costs) / rows
    # A threshold under every start's cost: all restarts run, the same as without it.
    assert search(restart_above=best_per_row / 2).start_costs == every.start_costs
    # A threshold the warm start already meets: no restart runs.
    only = search(restart_above=every.start_costs[0] / rows + 1e-9)
    assert only.start_costs == every.start_costs[:1]
    # Between the two: it stops at the first start that reaches it.
    reached = next(i for i, c in enumerate(every.start_costs) if c / rows <= best_per_row)
    assert search(restart_above=best_per_row + 1e-12).start_costs \
        == every.start_costs[:reached + 1]


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), "0.5", True])
def test_restart_above_must_be_a_finite_number(bad):
    with pytest.raises(ValueError, match="restart_above"):
        PolicySearchConfig(restart_above=bad)


@pytest.mark.parametrize("name", ["pilco", "filtered-pilco", "dallaire", "filtered-pilco-belief"])
def test_the_exploration_weight_adds_the_cost_sd_to_the_objective(name):
    """``exploration = b``: the objective is ``sum_t E[c_t] + b sd[c_t]`` with a finite
    gradient (also for Dallaire's zero-variance prediction), and a search under it lowers it."""
    from algorithms.policy_search import search_objective, value_and_gradient

    dynamics = _dynamics()
    method = get_method(name)
    params = initial_policy_params(PROBLEM, PolicyConfig(num_basis=12), 7, method.policy_input)
    prediction = predict(method, params, dynamics, PROBLEM)
    mean = float(np.sum(prediction.cost_mean))
    sd = float(np.sum(np.sqrt(np.maximum(np.asarray(prediction.cost_var), 0.0))))
    value, grad = value_and_gradient(method, params, dynamics, PROBLEM, exploration=-0.5)
    assert float(value) == pytest.approx(mean - 0.5 * sd, rel=1e-9, abs=1e-5)
    assert float(search_objective(prediction, 0.0)) == pytest.approx(mean, rel=1e-12)
    assert all(np.all(np.isfinite(g)) for g in jax.tree_util.tree_leaves(grad))
    if name != "dallaire":
        assert sd > 0.1  # the term matters for the probabilistic predictions
    config = PolicySearchConfig(max_iterations=5, exploration=-0.5)
    result = optimise_policy(method, params, dynamics, PROBLEM, config)
    assert result.initial_cost == pytest.approx(float(value), rel=1e-9)
    assert result.predicted_cost <= result.initial_cost
    with pytest.raises(ValueError, match="exploration"):
        PolicySearchConfig(exploration=float("nan"))


@pytest.mark.parametrize("name", ["pilco", "filtered-pilco", "dallaire", "filtered-pilco-belief"])
def test_a_prediction_rescored_under_its_own_cost_is_unchanged(name):
    """``scored`` recomputes the cost from the state moments: under the prediction's own cost
    it reproduces it, under another width it is the cost of the same states."""
    from dataclasses import replace as replace_field

    from algorithms.methods.predictions import scored

    dynamics = _dynamics()
    params = initial_policy_params(PROBLEM, PolicyConfig(num_basis=12), 8,
                                   get_method(name).policy_input)
    prediction = predict(get_method(name), params, dynamics, PROBLEM)
    again = scored(prediction, PROBLEM)
    np.testing.assert_allclose(again.cost_mean, prediction.cost_mean, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(again.cost_var, prediction.cost_var, rtol=1e-9, atol=1e-14)
    sharper = replace_field(PROBLEM, cost_width=0.1)
    direct = predict(get_method(name), params, dynamics, sharper)
    rescored = scored(direct, PROBLEM)
    np.testing.assert_allclose(rescored.cost_mean, prediction.cost_mean, rtol=1e-10, atol=1e-14)
    assert np.all(np.asarray(direct.cost_mean)[1:] > np.asarray(prediction.cost_mean)[1:])


def test_a_belief_policy_on_the_shared_covariance_is_a_policy_on_the_mean_with_an_offset():
    """In the prediction every belief has the covariance ``Vbar_{t|t}``, so a linear policy on
    ``[m; s]`` is the linear policy on ``m`` with the offset ``W_s s(Vbar_{t|t})``: every
    quantity of the filtered step agrees to rounding (the BeliefPolicy path: its moments, C,
    the joint and the GP step). A policy on the mean alone differs."""
    rng = np.random.default_rng(11)
    dynamics = _dynamics()
    D = 4
    W = rng.normal(scale=0.5, size=(1, 2 * D))
    offset = rng.normal(scale=0.2, size=1)
    mu_m, Sig_m = rng.normal(scale=0.3, size=D), 0.01 * np.eye(D)
    Vbar = np.diag(rng.uniform(0.01, 0.05, D))
    Seps, Sw = np.asarray(dynamics.obs_noise_cov), np.asarray(dynamics.process_noise_cov)
    _, _, V_u = core.belief_update(mu_m, Sig_m, Vbar, Seps)
    s = 0.5 * np.log(np.diag(np.asarray(V_u)))
    belief = core.BeliefPolicy(core.LinearPolicy(jnp.asarray(W), jnp.asarray(offset)))
    on_mean = core.LinearPolicy(jnp.asarray(W[:, :D]), jnp.asarray(offset + W[:, D:] @ s))
    parts = core.filtered_step_parts(dynamics.model, belief, mu_m, Sig_m, Vbar, Seps, Sw)
    same = core.filtered_step_parts(dynamics.model, on_mean, mu_m, Sig_m, Vbar, Seps, Sw)
    for name, a, b in zip(parts._fields, parts, same, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14, err_msg=name)
    blind = core.filtered_step_parts(dynamics.model, core.LinearPolicy(
        jnp.asarray(W[:, :D]), jnp.asarray(offset)), mu_m, Sig_m, Vbar, Seps, Sw)
    assert abs(float(blind.Mu[0] - parts.Mu[0])) > 1e-3


def test_the_belief_controller_is_the_filter_with_the_policy_on_mean_and_log_sd():
    """``filtered-pilco-belief``'s controller against a hand-written loop: update with ``z``,
    ``u = pi([m; log sqrt(diag V)])`` with the RBF policy on nine inputs, predict; a lost frame
    acts on the prior. The batched controller agrees with the single one."""
    from algorithms.controllers import Controller, ControllerParams

    method = get_method("filtered-pilco-belief")
    assert method.policy_input == "belief" and method.controller.name == "filter-belief"
    dynamics = _dynamics()
    params = initial_policy_params(PROBLEM, PolicyConfig(num_basis=9, target_std=1.0), 4,
                                   "belief")
    assert params.centers.shape == (9, 9)
    policy = rbf_policy(params, PROBLEM)
    controller = Controller(method.controller, ControllerParams(
        policy, dynamics, jnp.asarray(PROBLEM.mu0), jnp.asarray(PROBLEM.V0)))
    rng = np.random.default_rng(2)
    Z = np.asarray(PROBLEM.mu0) + 0.05 * rng.standard_normal((6, 4))
    valid = [True, True, False, True, False, True]
    m, V = np.asarray(PROBLEM.mu0), np.asarray(PROBLEM.V0)
    state = controller.init()
    states = controller.init_batch(2)
    for z, delivered in zip(Z, valid, strict=True):
        if delivered:
            m, V = core.filter_update(m, V, z, dynamics.obs_noise_cov)
        y = np.concatenate([m, 0.5 * np.log(np.diag(np.asarray(V)))])
        u = core.policy_action(policy, y)
        state, action = controller.step(state, z, valid=delivered)
        np.testing.assert_allclose(action, u, rtol=1e-12, atol=1e-12)
        states, actions = controller.step_batch(states, np.stack([z, z]),
                                                np.array([delivered, delivered]))
        np.testing.assert_allclose(actions, np.stack([u, u]), rtol=1e-12, atol=1e-12)
        m, V = core.filter_predict(dynamics.model, m, V, u, dynamics.process_noise_cov)
    assert len({round(float(core.policy_action(policy, np.concatenate([m, s]))[0]), 6)
                for s in (np.zeros(4), -3 * np.ones(4))}) == 2  # the sd inputs matter


def test_the_filtered_prediction_of_a_camera_that_loses_frames():
    """``ControlProblem.frame_loss = p``: the rollout's first update is the lossless one (z_0
    always arrives) and every later step is the filtered step with the lossy update
    (``docs/belief-prediction.md`` §2a), step for step; losing more frames leaves the beliefs
    less certain (a larger expected belief covariance at every later step); p = 0 is the
    paper's prediction; the task's camera sets p and the record keeps it only when > 0."""
    from dataclasses import replace as replace_field

    from harness.simulation.env import TaskConfig

    dynamics = _dynamics()
    params = initial_policy_params(PROBLEM, PolicyConfig(num_basis=12), 9)
    policy = rbf_policy(params, PROBLEM)
    args = (dynamics.model, jnp.asarray(PROBLEM.mu0), jnp.asarray(PROBLEM.V0),
            dynamics.obs_noise_cov, dynamics.process_noise_cov, PROBLEM.horizon, PROBLEM.cost)
    plain = core.rollout_filtered(policy, *args)
    lossy = core.rollout_filtered(policy, *args, frame_loss=0.4)
    more = core.rollout_filtered(policy, *args, frame_loss=0.8)
    carry = (jnp.asarray(PROBLEM.mu0), jnp.zeros((4, 4)), jnp.asarray(PROBLEM.V0))
    for t in range(4):
        carry = core.filtered_step(dynamics.model, policy, *carry, dynamics.obs_noise_cov,
                                   dynamics.process_noise_cov, frame_loss=0.0 if t == 0 else 0.4)
        for a, b in zip(carry, (lossy.mu_m[t + 1], lossy.Sig_m[t + 1], lossy.Vbar[t + 1]),
                        strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-14)
    np.testing.assert_array_equal(lossy.Vbar[1], plain.Vbar[1])
    traces = [np.trace(np.asarray(r.Vbar), axis1=1, axis2=2)[2:] for r in (plain, lossy, more)]
    assert np.all(traces[0] < traces[1]) and np.all(traces[1] < traces[2])
    prediction = predict(get_method("filtered-pilco"), params, dynamics,
                         replace_field(PROBLEM, frame_loss=0.4))
    np.testing.assert_allclose(prediction.cost_mean, lossy.cost_mean, rtol=1e-12)
    assert TaskConfig(camera="dropout:0.25").problem().frame_loss == 0.25
    assert "frame_loss" not in PROBLEM.to_record()
    record = replace_field(PROBLEM, frame_loss=0.25).to_record()
    assert type(PROBLEM).from_record(record).frame_loss == 0.25
    for bad in (-0.1, 1.5, True):
        with pytest.raises(ValueError, match="frame_loss"):
            replace_field(PROBLEM, frame_loss=bad)


def _second_dynamics() -> Dynamics:
    """Another model of the same shapes as :func:`_dynamics` (another seed, other noises)."""
    model = random_fitc(seed=9, M=12)
    Seps = jnp.diag((2 * jnp.array([0.01, 0.01, 0.3, 0.3])) ** 2)
    return Dynamics(model, Seps, 4e-4 * jnp.eye(4))


def test_an_ensemble_search_minimises_the_mean_of_its_models_objectives():
    """``optimise_policy`` with several models: its objective and gradient are the mean of
    each model's, and its search's reported costs are that mean's."""
    from algorithms.policy_search import search_objective, value_and_gradient

    method, models = get_method("filtered-pilco"), (_dynamics(), _second_dynamics())
    small = PolicyConfig(num_basis=8)
    params = initial_policy_params(PROBLEM, small, 7)
    each = [value_and_gradient(method, params, model, PROBLEM) for model in models]
    each = [(float(v), g) for v, g in each]
    assert each[0][0] != pytest.approx(each[1][0], rel=1e-3)  # the models differ
    value, grad = value_and_gradient(method, params, models, PROBLEM)
    np.testing.assert_allclose(value, (each[0][0] + each[1][0]) / 2, rtol=1e-10)
    for got, a, b in zip(jax.tree_util.tree_leaves(grad), jax.tree_util.tree_leaves(each[0][1]),
                         jax.tree_util.tree_leaves(each[1][1]), strict=True):
        np.testing.assert_allclose(got, (np.asarray(a) + np.asarray(b)) / 2, rtol=1e-8,
                                   atol=1e-10)
    config = PolicySearchConfig(max_iterations=8)
    result = optimise_policy(method, params, models, PROBLEM, config, small)
    mean = np.mean([float(search_objective(predict(method, result.params, model, PROBLEM)))
                    for model in models])
    assert result.predicted_cost == pytest.approx(mean, rel=1e-10)
    assert result.predicted_cost < result.initial_cost
    single = optimise_policy(method, params, models[0], PROBLEM, config, small)
    alone = optimise_policy(method, params, models[:1], PROBLEM, config, small)
    assert alone.predicted_cost == single.predicted_cost  # a one-model sequence is the model
    with pytest.raises(ValueError, match="at least one"):
        optimise_policy(method, params, (), PROBLEM, config, small)
