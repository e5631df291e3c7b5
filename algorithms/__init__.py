"""Algorithms of fpilco: the JAX GP/belief core (``algorithms.core``) and the methods built on it.

Importing this package switches JAX to float64 (the core's formulas subtract close numbers).
"""

import jax

jax.config.update("jax_enable_x64", True)
