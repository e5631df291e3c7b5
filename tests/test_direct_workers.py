"""Evaluating the Direct objective in worker processes (``DirectConfig.workers``): the shards
add up to the in-process objective, trainings are reproducible, failures are reported."""

from __future__ import annotations

import os

import jax.numpy as jnp
import numpy as np
import pytest

import algorithms.core  # noqa: F401  (float64)
from algorithms import runtime
from algorithms.core import direct_train
from algorithms.core.direct_config import DirectConfig
from algorithms.core.direct_coordinates import (
    _as_numpy,
    _loss_and_gradient,
    _template_coordinates,
    _training_coordinates,
)
from algorithms.core.direct_init import DirectStart
from algorithms.core.direct_params import DirectData, DirectLossSettings, DirectParams
from algorithms.core.direct_train import train_direct
from algorithms.core.direct_workers import (
    DirectWorkerPool,
    _worker_cpus,
    padded_shard,
    shard_bounds,
)
from algorithms.core.train import GPTrainConfig


def test_shard_bounds_cover_the_trajectories_in_order():
    assert shard_bounds(11, 2) == [(0, 6), (6, 11)]
    assert shard_bounds(7, 3) == [(0, 3), (3, 5), (5, 7)]
    assert shard_bounds(2, 5) == [(0, 1), (1, 2)]  # never an empty shard
    assert shard_bounds(4, 1) == [(0, 4)]


def test_worker_config_is_validated():
    with pytest.raises(ValueError, match="workers"):
        DirectConfig(workers=0)
    with pytest.raises(ValueError, match="workers"):
        DirectConfig(workers=1.5)


def _problem(rng, R=3, T=9, D=2, F=1, N=6):
    d = D + F
    params = DirectParams(
        beta=jnp.asarray(0.5 * rng.standard_normal((D, N))),
        log_lengthscales=jnp.asarray(np.log(rng.uniform(0.8, 2.0, (D, d)))),
        log_signal_std=jnp.asarray(np.log(0.7) * np.ones(D)),
        log_pseudo_noise_std=jnp.asarray(np.log(0.7 / 300.0) * np.ones(D)),
        phi=jnp.asarray(np.hstack([np.eye(D), 0.1 * rng.standard_normal((D, F))])),
        b=jnp.asarray(0.1 * rng.standard_normal(D)),
        log_obs_noise_std=jnp.asarray(np.log(rng.uniform(0.05, 0.3, D))),
        log_process_noise_std=jnp.asarray(np.log(rng.uniform(0.05, 0.3, D))),
    )
    pseudo_inputs = jnp.asarray(rng.standard_normal((N, d)))
    Z = rng.standard_normal((R, T, D))
    U = rng.uniform(-1.0, 1.0, (R, T - 1, F))
    return params, pseudo_inputs, Z, U, np.zeros(D), np.eye(D)


def test_worker_shards_add_up_to_the_objective_and_a_dead_worker_is_reported():
    rng = np.random.default_rng(11)
    params, pseudo_inputs, Z, U, m0, S0 = _problem(rng)
    # An SNR limit below s / sigma_bar = 300 makes the barrier large: it must be counted once.
    settings = DirectLossSettings(snr_limit=250.0, snr_power=30.0)
    config = DirectConfig(ar_config=GPTrainConfig(kind="fitc", num_inducing=6))
    free, fixed = _training_coordinates(params, pseudo_inputs, config)
    data = DirectData(Z, U, m0, S0)
    expected_value, expected_grad = _loss_and_gradient(free, fixed, data.as_arrays(),
                                                       settings=settings)
    assert float(expected_value) > 100.0  # the barrier dominates: (300 / 250)^30 per output
    template = _template_coordinates(data, config)
    with DirectWorkerPool(data, shard_bounds(3, 2), settings, template) as pool:
        pool.set_fixed(_as_numpy(fixed))
        value, grad = pool.evaluate(_as_numpy(free))
        assert value == pytest.approx(float(expected_value), rel=1e-12)
        assert set(grad) == set(expected_grad)
        for name, expected in expected_grad.items():
            np.testing.assert_allclose(grad[name], expected, rtol=1e-9, atol=1e-10, err_msg=name)
        pool._processes[1].kill()
        pool._processes[1].wait()
        with pytest.raises(RuntimeError, match="worker 1 ended unexpectedly"):
            pool.evaluate(_as_numpy(free))


def test_training_with_workers_is_reproducible_and_follows_the_in_process_one():
    from harness.runs.simulate import random_policy_trajectories

    Z, U, _ = random_policy_trajectories(3, steps=12, noise_factor=3.0, seed=5)
    config = DirectConfig(
        max_iterations=4,
        ar_config=GPTrainConfig(kind="fitc", num_inducing=8, restarts=1, max_iterations=20),
    )
    prior = dict(zip(("m0", "S0"), direct_train.default_prior(Z), strict=True))
    start = DirectStart(seed=3)
    alone = train_direct(Z, U, config, start=start, **prior)
    parallel = DirectConfig(**{**config.__dict__, "workers": 2})
    started = []

    class CountingPool(DirectWorkerPool):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            started.append(len(self._processes))

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(direct_train, "DirectWorkerPool", CountingPool)
        first = train_direct(Z, U, parallel, start=start, **prior)
    assert started == [1]  # this process evaluates the first shard itself
    again = train_direct(Z, U, parallel, start=start, **prior)
    np.testing.assert_array_equal(again.loss_history, first.loss_history)
    np.testing.assert_array_equal(again.params.beta, first.params.beta)
    # Same objective up to the order of summation: the optimiser takes the same first steps.
    np.testing.assert_allclose(first.loss_history[:3], alone.loss_history[:3], rtol=1e-7)
    assert first.final_loss < first.loss_history[0]


def test_worker_shards_carry_the_frame_flags_and_add_up_to_the_flagged_objective():
    """With the delivered-frame flags of a camera that loses frames, each shard carries its
    trajectories' flags beside their weights (a padding trajectory: weight 0, every frame
    delivered), and the shards add up to the objective with the flags; a training on two
    processes follows the in-process one."""
    rng = np.random.default_rng(13)
    params, pseudo_inputs, Z, U, m0, S0 = _problem(rng)
    valid = rng.random(Z.shape[:2]) > 0.3
    valid[:, 0] = True
    data = DirectData(Z, U, m0, S0, valid=valid)
    shard = padded_shard(data, 2, 3, 2)
    np.testing.assert_array_equal(shard.weights, [1.0, 0.0])
    np.testing.assert_array_equal(shard.Z, Z[[2, 2]])
    np.testing.assert_array_equal(shard.valid, [valid[2], np.ones(Z.shape[1], bool)])
    assert padded_shard(DirectData(Z, U, m0, S0), 0, 2, 2).valid is None
    config = DirectConfig(ar_config=GPTrainConfig(kind="fitc", num_inducing=6))
    free, fixed = _training_coordinates(params, pseudo_inputs, config)
    settings = DirectLossSettings()
    expected_value, expected_grad = _loss_and_gradient(free, fixed, data.as_arrays(),
                                                       settings=settings)
    plain_value = _loss_and_gradient(free, fixed, DirectData(Z, U, m0, S0).as_arrays(),
                                     settings=settings)[0]
    assert abs(float(plain_value) - float(expected_value)) > 1.0  # the flags matter
    template = _template_coordinates(data, config)
    with DirectWorkerPool(data, shard_bounds(3, 2), settings,
                          template) as pool:  # the second shard padded to two
        pool.set_fixed(_as_numpy(fixed))
        value, grad = pool.evaluate(_as_numpy(free))
    assert value == pytest.approx(float(expected_value), rel=1e-12)
    for name, expected in expected_grad.items():
        np.testing.assert_allclose(grad[name], expected, rtol=1e-9, atol=1e-10, err_msg=name)

    from harness.runs.simulate import SimulationConfig, run_random_episodes

    runs = run_random_episodes(SimulationConfig(episodes=3, noise_factor=3.0, seed=5, steps=12,
                                                camera="dropout:0.3"), range(3))
    Z, U, valid = runs.observation, runs.action, runs.frame_valid
    config = DirectConfig(
        max_iterations=4,
        ar_config=GPTrainConfig(kind="fitc", num_inducing=8, restarts=1, max_iterations=20),
    )
    prior = dict(zip(("m0", "S0"), direct_train.default_prior(Z), strict=True))
    start = DirectStart(seed=3)
    alone = train_direct(Z, U, config, valid=valid, start=start, **prior)
    parallel = train_direct(Z, U, DirectConfig(**{**config.__dict__, "workers": 2}),
                            valid=valid, start=start, **prior)
    np.testing.assert_allclose(parallel.loss_history[:3], alone.loss_history[:3], rtol=1e-7)


@pytest.mark.skipif(len(runtime.allowed_cpus()) < 2 or not hasattr(os, "sched_getaffinity"),
                    reason="needs two usable cores")
def test_workers_start_on_their_own_cores():
    # A child inherits the parent's single pinned core; the workers' start-up (interpreter,
    # imports, tracing) must not share it with the parent's initialisation.
    rng = np.random.default_rng(2)
    _, _, Z, U, m0, S0 = _problem(rng, R=2)
    config = DirectConfig(ar_config=GPTrainConfig(kind="fitc", num_inducing=6))
    data = DirectData(Z, U, m0, S0)
    template = _template_coordinates(data, config)
    with DirectWorkerPool(data, shard_bounds(2, 2), DirectLossSettings(), template) as pool:
        # Checked at once: a worker that pinned itself later would still be on the parent's.
        cores = [os.sched_getaffinity(process.pid) for process in pool._processes]
        assert cores == [{cpu} for cpu in _worker_cpus(2)]
        assert os.sched_getaffinity(0) not in cores[:1]  # the first worker has a core of its own
