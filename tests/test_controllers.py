"""Controllers: the filtered one is the Bayes filter plus the policy on the belief mean, step by
step; PILCO's sees the raw observation; batched execution equals executions one at a time."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import algorithms.core as core
from algorithms.controllers import FILTERED, OBSERVATION_FEEDBACK, Controller, ControllerParams
from algorithms.dynamics import Dynamics
from algorithms.methods import get_method
from algorithms.policy import PolicyConfig, initial_policy_params, rbf_policy
from harness.simulation.env import TaskConfig
from harness.simulation.episodes import run_executions
from tests.problems import random_fitc

TASK = TaskConfig(noise_factor=3.0, episode_steps=12)
PROBLEM = TASK.problem()


def _dynamics(seed: int = 0) -> Dynamics:
    model = random_fitc(seed=seed, M=12)
    rng = np.random.default_rng(seed)
    Seps = np.diag((3 * np.array([0.01, 0.01, 0.3, 0.3])) ** 2)
    Sw = np.diag(rng.uniform(1e-4, 1e-3, 4))
    return Dynamics(model, jnp.asarray(Seps), jnp.asarray(Sw))


def _policy(seed: int = 1):
    params = initial_policy_params(PROBLEM, PolicyConfig(num_basis=15, target_std=1.0), seed)
    return rbf_policy(params, PROBLEM)


def _params(seed: int = 0) -> ControllerParams:
    return ControllerParams(_policy(seed + 1), _dynamics(seed), jnp.asarray(PROBLEM.mu0),
                            jnp.asarray(PROBLEM.V0))


def test_the_filtered_controller_is_the_bayes_filter_and_the_policy_on_its_mean():
    params = _params()
    controller = Controller(FILTERED, params)
    rng = np.random.default_rng(5)
    observations = PROBLEM.mu0 + rng.normal(size=(12, 4)) * [0.1, 0.3, 1.0, 1.0]
    state = controller.init()
    m, V = PROBLEM.mu0, PROBLEM.V0  # the prior at t|t-1 = 0|-1 (timeline B)
    model = params.dynamics.model
    Seps, Sw = params.dynamics.obs_noise_cov, params.dynamics.process_noise_cov
    for z in observations:
        state, u = controller.step(state, z)
        # by hand: the update of paper eq. 2-3, the action on the posterior mean, the
        # prediction through the GP at N([m; u], blkdiag(V, 0)) plus process noise
        gain = V @ np.linalg.inv(V + Seps)
        m_post, V_post = m + gain @ (z - m), V - gain @ V
        u_hand = np.asarray(core.policy_action(params.policy, m_post))
        joint_cov = np.zeros((5, 5))
        joint_cov[:4, :4] = V_post
        m_next, V_next, _ = core.gp_moments(model, np.concatenate([m_post, u_hand]), joint_cov)
        np.testing.assert_allclose(u, u_hand, rtol=1e-10, atol=1e-12)
        mean, cov = controller.belief(state)
        np.testing.assert_allclose(mean, m_post, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(cov, V_post, rtol=1e-9, atol=1e-13)
        m, V = np.asarray(m_next), np.asarray(V_next) + np.asarray(Sw)
    assert np.all(np.abs(u) <= 10.0)


def test_pilcos_controller_acts_on_the_raw_observation():
    params = _params()
    controller = Controller(get_method("pilco").controller, params)
    assert get_method("pilco").controller is OBSERVATION_FEEDBACK
    state = controller.init()
    for z in np.random.default_rng(2).normal(size=(5, 4)):
        state, u = controller.step(state, z)
        np.testing.assert_allclose(u, np.asarray(core.policy_action(params.policy, z)),
                                   rtol=1e-12, atol=1e-12)
    assert controller.belief(state) is None
    for name in ("dallaire", "deisenroth-peters", "filtered-pilco"):
        assert get_method(name).controller is FILTERED


def test_bad_observations_are_refused():
    controller = Controller(FILTERED, _params())
    state = controller.init()
    with pytest.raises(ValueError, match="shape"):
        controller.step(state, np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        controller.step(state, np.array([0.0, np.nan, 0.0, 0.0]))


@pytest.mark.parametrize("kind", [FILTERED, OBSERVATION_FEEDBACK], ids=lambda k: k.name)
def test_batched_executions_equal_the_same_executions_one_at_a_time(kind):
    controller = Controller(kind, _params(3))
    seeds = [np.random.SeedSequence(11, spawn_key=(i,)) for i in range(4)]
    together = run_executions(controller, TASK, seeds)
    for i, seed in enumerate(seeds):
        alone = run_executions(controller, TASK, [seed])
        np.testing.assert_allclose(together.latent_state[i], alone.latent_state[0], rtol=1e-12,
                                   atol=1e-12)
        np.testing.assert_allclose(together.action[i], alone.action[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(together.observation[i], alone.observation[0], rtol=1e-12,
                                   atol=1e-12)
        if kind is FILTERED:
            np.testing.assert_allclose(together.belief_mean[i], alone.belief_mean[0],
                                       rtol=1e-10, atol=1e-12)
    # ... and one at a time through the user-facing step, on the same observations
    state = controller.init()
    for t in range(TASK.episode_steps):
        state, u = controller.step(state, together.observation[0, t])
        np.testing.assert_allclose(np.clip(u, -10, 10), together.action[0, t], rtol=1e-12,
                                   atol=1e-12)
    assert together.cost.shape == (4, TASK.episode_steps + 1)
    assert np.ptp(together.latent_state[:, 0, 1]) > 0  # the executions start apart


def test_a_lost_frame_is_a_prediction_step_without_an_update():
    """With ``valid=False`` the filtered controller keeps the prior as its posterior (no
    update, whatever the held reading), acts on its mean and predicts; a valid frame after
    it is updated as usual. PILCO's controller acts on the held reading."""
    params = _params(3)
    controller = Controller(FILTERED, params)
    rng = np.random.default_rng()
    z0, held = PROBLEM.mu0 + rng.normal(size=(2, 4)) * [0.1, 0.3, 1.0, 1.0]
    state = controller.init()
    state, _ = controller.step(state, z0)
    prior_mean, prior_cov = np.asarray(state.prior_mean), np.asarray(state.prior_cov)
    lost, u = controller.step(state, held, valid=False)
    mean, cov = controller.belief(lost)
    np.testing.assert_array_equal(mean, prior_mean)
    np.testing.assert_array_equal(cov, prior_cov)
    np.testing.assert_allclose(u, core.policy_action(params.policy, prior_mean), rtol=1e-12)
    joint = np.zeros((5, 5))
    joint[:4, :4] = prior_cov
    m_next, V_next, _ = core.gp_moments(params.dynamics.model,
                                        np.concatenate([prior_mean, u]), joint)
    np.testing.assert_allclose(lost.prior_mean, m_next, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(lost.prior_cov, np.asarray(V_next)
                               + np.asarray(params.dynamics.process_noise_cov),
                               rtol=1e-9, atol=1e-13)
    other, _ = controller.step(state, held + 5.0, valid=False)  # the reading is not used
    np.testing.assert_array_equal(other.prior_mean, lost.prior_mean)
    updated, _ = controller.step(state, held)  # negative control: a valid frame updates
    assert not np.allclose(controller.belief(updated)[0], prior_mean)
    pilco = Controller(OBSERVATION_FEEDBACK, params)
    _, u_raw = pilco.step(pilco.init(), held, valid=False)
    np.testing.assert_allclose(u_raw, core.policy_action(params.policy, held), rtol=1e-12)


def test_executions_under_a_camera_that_loses_frames_skip_its_updates():
    """``run_executions`` reads the frame flags, records them, and the batched filter skips
    the update exactly where a frame was lost (posterior = that step's prior), as one
    execution at a time does."""
    task = TaskConfig(noise_factor=3.0, episode_steps=12, camera="dropout:0.4")
    controller = Controller(FILTERED, _params(4))
    seeds = [np.random.SeedSequence(int(s)) for s in np.random.default_rng().integers(1e9, size=3)]
    runs = run_executions(controller, task, seeds)
    assert runs.frame_valid.shape == (3, 13) and runs.frame_valid[:, 0].all()
    assert (~runs.frame_valid).any()
    for i in range(3):
        state = controller.init()
        for t in range(13):
            prior = np.asarray(state.prior_mean)
            state, _ = controller.step(state, runs.observation[i, t],
                                       valid=bool(runs.frame_valid[i, t]))
            np.testing.assert_allclose(runs.belief_mean[i, t], controller.belief(state)[0],
                                       rtol=1e-9, atol=1e-10)
            if not runs.frame_valid[i, t]:
                np.testing.assert_array_equal(controller.belief(state)[0], prior)
    assert run_executions(controller, TASK, seeds[:1]).frame_valid is None
