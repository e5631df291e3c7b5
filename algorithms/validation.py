"""Checks shared by the configuration dataclasses, and the one way to copy a seed.

Each check raises ``ValueError`` naming the field, so that a bad value in a configuration
file or on the command line is refused with one clear message wherever it is checked.
"""

from __future__ import annotations

import numbers

import numpy as np


def integer(name: str, value: object, minimum: int) -> int:
    """``value`` as an ``int`` if it is an integer (not a bool) of at least ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def fresh_seed_sequence(seed: int | np.random.SeedSequence) -> np.random.SeedSequence:
    """A new ``SeedSequence`` equal to ``seed`` (an integer >= 0 or a ``SeedSequence``), so
    that spawning children from it never changes the caller's object."""
    if isinstance(seed, np.random.SeedSequence):
        return np.random.SeedSequence(entropy=seed.entropy, spawn_key=seed.spawn_key,
                                      pool_size=seed.pool_size)
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise ValueError(f"seed must be an int or np.random.SeedSequence, got {seed!r}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    return np.random.SeedSequence(int(seed))
