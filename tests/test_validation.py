"""The shared checks of configuration values and the seed copy (``algorithms.validation``),
directly and through the configurations that use them."""

from __future__ import annotations

import numpy as np
import pytest

from algorithms.validation import fresh_seed_sequence, integer


def test_integer_accepts_integers_at_or_above_the_minimum_and_refuses_the_rest():
    assert integer("n", 3, 1) == 3 and type(integer("n", np.int64(3), 1)) is int
    assert integer("n", 0, 0) == 0
    for bad in (0, True, 2.0, "2", None, -1):
        with pytest.raises(ValueError, match=r"n must be an integer >= 1, got "):
            integer("n", bad, 1)


@pytest.mark.parametrize(("make", "message"), [
    ("PolicyConfig(num_basis=0)", "num_basis must be an integer >= 1"),
    ("PolicySearchConfig(max_iterations=1.5)", "max_iterations must be an integer >= 0"),
    ("DynamicsConfig(restarts=-1)", "restarts must be an integer >= 0"),
    ("ExperimentSizes(rl_episodes=True)", "experiment rl_episodes must be an integer >= 1"),
    ("SimulationConfig(episodes=0, noise_factor=3.0, seed=0)", "episodes must be an integer"),
    ("TaskConfig(episode_steps='60')", "episode_steps must be an integer >= 1"),
])
def test_every_configuration_refuses_a_bad_integer_with_the_fields_name(make, message):
    from algorithms.dynamics import DynamicsConfig  # noqa: F401 (used by eval)
    from algorithms.policy import PolicyConfig  # noqa: F401
    from algorithms.policy_search import PolicySearchConfig  # noqa: F401
    from harness.runs.experiment_config import ExperimentSizes  # noqa: F401
    from harness.runs.simulate import SimulationConfig  # noqa: F401
    from harness.simulation.env import TaskConfig  # noqa: F401

    with pytest.raises(ValueError, match=message):
        eval(make)


def test_a_numpy_integer_is_stored_as_an_int_so_records_stay_json():
    import json
    from dataclasses import asdict

    from algorithms.policy_search import PolicySearchConfig

    config = PolicySearchConfig(max_iterations=np.int64(7))
    assert json.loads(json.dumps(asdict(config)))["max_iterations"] == 7


def test_fresh_seed_sequence_copies_without_sharing_spawn_state():
    seed = np.random.SeedSequence(5, spawn_key=(2,))
    copy = fresh_seed_sequence(seed)
    first = copy.spawn(2)
    assert seed.n_children_spawned == 0  # the caller's object is untouched
    again = fresh_seed_sequence(seed).spawn(2)
    assert [s.generate_state(2).tolist() for s in first] == \
        [s.generate_state(2).tolist() for s in again]
    assert fresh_seed_sequence(7).entropy == 7
    for bad in (-1, True, 1.5):
        with pytest.raises(ValueError, match="seed must be"):
            fresh_seed_sequence(bad)
