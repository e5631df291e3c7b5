"""The three multi-step predictions the methods are built from, in one result type.

Each takes ``(policy, dynamics, problem)`` and returns a :class:`Prediction` of ``T + 1`` rows
(``t = 0 .. T``): the cost's mean and variance and the latent state's mean and covariance the
prediction implies. They wrap the core's rollouts (``algorithms.core.rollout``).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from algorithms.core.cost import SaturatingCost
from algorithms.core.policy import RBFPolicy
from algorithms.core.rollout import rollout_filtered, rollout_map, rollout_unfiltered
from algorithms.dynamics import Dynamics
from algorithms.problem import ControlProblem


class Prediction(NamedTuple):
    """A prediction of ``T + 1`` rows.

    Attributes:
        cost_mean: ``(T+1,)`` expected cost per row; the objective is its sum.
        cost_var: ``(T+1,)`` variance of the cost (0 for point predictions).
        state_mean: ``(T+1, D)`` mean of the latent state.
        state_cov: ``(T+1, D, D)`` its covariance (0 for point predictions).
    """

    cost_mean: jax.Array
    cost_var: jax.Array
    state_mean: jax.Array
    state_cov: jax.Array


def _arguments(dynamics: Dynamics, problem: ControlProblem) -> tuple:
    return (dynamics.model, jnp.asarray(problem.mu0), jnp.asarray(problem.V0),
            dynamics.obs_noise_cov, dynamics.process_noise_cov, problem.horizon,
            problem.cost)


def unfiltered(policy: RBFPolicy, dynamics: Dynamics, problem: ControlProblem) -> Prediction:
    """PILCO's prediction: ``X_t ~ N(mu_t, Sigma_t)``, the policy on ``Z_t = X_t + eps_t``."""
    out = rollout_unfiltered(policy, *_arguments(dynamics, problem))
    return Prediction(out.cost_mean, out.cost_var, out.mean, out.cov)


def filtered(policy: RBFPolicy, dynamics: Dynamics, problem: ControlProblem) -> Prediction:
    """Filtered PILCO's distribution over beliefs; the latent state is
    ``N(mu^m, Sigma^m + Vbar)`` (``docs/belief-prediction.md``; with the problem's
    ``frame_loss``, the update of a camera that loses frames, §2a)."""
    out = rollout_filtered(policy, *_arguments(dynamics, problem),
                           frame_loss=problem.frame_loss)
    return Prediction(out.cost_mean, out.cost_var, out.mu_m, out.Sig_m + out.Vbar)


def maximum_a_posteriori(policy: RBFPolicy, dynamics: Dynamics,
                         problem: ControlProblem) -> Prediction:
    """Dallaire's MAP prediction: a point trajectory with point costs (zero variances)."""
    out = rollout_map(policy, *_arguments(dynamics, problem))
    D = out.mean.shape[1]
    return Prediction(out.cost, jnp.zeros_like(out.cost), out.mean,
                      jnp.zeros((out.mean.shape[0], D, D)))


def scored(prediction: Prediction, problem: ControlProblem) -> Prediction:
    """``prediction`` with its cost moments recomputed under ``problem``'s cost (pole length,
    width) from its state moments: each method's predicted cost is the moment-matched cost of
    its ``N(state_mean, state_cov)`` (a point cost at zero covariance), so a prediction made
    for a learner's cost can be compared with executions scored by the task's."""
    mean, var = _cost_moments(problem.cost, prediction.state_mean, prediction.state_cov)
    return prediction._replace(cost_mean=mean, cost_var=var)


@partial(jax.jit, static_argnums=0)
def _cost_moments(cost: SaturatingCost, state_mean: jax.Array, state_cov: jax.Array):
    """The cost's moments row by row: ``state_mean (T+1, D)``, ``state_cov (T+1, D, D)``."""
    return jax.vmap(cost.moments)(state_mean, state_cov)
