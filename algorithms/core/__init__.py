"""The JAX GP / belief core of fpilco, re-exported flat under its public, stable names.

All functions are pure, jit-able and differentiable in their float arguments; arrays are
float64 (``import algorithms`` enables x64). State order ``[x_c, theta, xdot_c, thetadot]``,
``theta = 0`` upright. ``C`` is always ``Sigma_in^{-1} Cov[in, out]`` in closed form.

The core holds no task's numbers: a task's cost enters as data, a :class:`SaturatingCost`
(built by ``algorithms.problem.ControlProblem.cost``), which the rollouts take as their last
argument. ``direct_compile_count`` is the number of compiled Direct objectives in the process
(for run reports).
"""

import jax

jax.config.update("jax_enable_x64", True)  # before any array is made: the formulas subtract
# close numbers (float32 gives negative variances)

# ruff: noqa: E402
from algorithms.core.belief import (
    belief_observation_joint,
    belief_update,
    execution_filter_step,
    filter_predict,
    filter_update,
    lossy_belief_update,
)
from algorithms.core.cost import SaturatingCost, cartpole_cost, cartpole_cost_moments
from algorithms.core.direct import direct_nll, direct_nll_batch
from algorithms.core.direct_config import DirectConfig
from algorithms.core.direct_coordinates import compile_count as direct_compile_count
from algorithms.core.direct_coordinates import direct_loss_and_gradient
from algorithms.core.direct_init import DirectStart, DirectWarmStart
from algorithms.core.direct_params import (
    DirectData,
    DirectLossSettings,
    DirectParams,
    direct_loss,
    direct_model,
)
from algorithms.core.direct_train import DirectResult, train_direct
from algorithms.core.gp import (
    GPModel,
    exact_nlml,
    fitc_nlml,
    gp_exact,
    gp_fitc,
    gp_kernel_mean,
    gp_predict,
    se_kernel,
)
from algorithms.core.moments import (
    gp_moments,
    gp_moments_hierarchical,
    gp_moments_known_action,
    se_network_moments,
)
from algorithms.core.policy import (
    BeliefPolicy,
    LinearPolicy,
    RBFPolicy,
    augment,
    belief_input,
    belief_policy_action,
    belief_policy_moments,
    policy_action,
    policy_moments,
    squash,
    squash_moments,
    trig_moments,
)
from algorithms.core.prediction import (
    FilteredStepParts,
    filtered_step,
    filtered_step_parts,
    map_step,
    unfiltered_step,
)
from algorithms.core.rollout import (
    FilteredRollout,
    MapRollout,
    UnfilteredRollout,
    expected_cost_filtered,
    expected_cost_unfiltered,
    rollout_filtered,
    rollout_map,
    rollout_unfiltered,
    total_cost_map,
    value_and_grad_filtered,
    value_and_grad_map,
    value_and_grad_unfiltered,
)
from algorithms.core.train import GPTrainConfig, TrainReport, train_gp

__all__ = [
    "BeliefPolicy",
    "DirectConfig",
    "DirectData",
    "DirectLossSettings",
    "DirectParams",
    "DirectResult",
    "DirectStart",
    "DirectWarmStart",
    "FilteredRollout",
    "FilteredStepParts",
    "GPModel",
    "GPTrainConfig",
    "LinearPolicy",
    "MapRollout",
    "RBFPolicy",
    "SaturatingCost",
    "TrainReport",
    "UnfilteredRollout",
    "augment",
    "belief_input",
    "belief_observation_joint",
    "belief_policy_action",
    "belief_policy_moments",
    "belief_update",
    "cartpole_cost",
    "cartpole_cost_moments",
    "direct_compile_count",
    "direct_loss",
    "direct_loss_and_gradient",
    "direct_model",
    "direct_nll",
    "direct_nll_batch",
    "exact_nlml",
    "execution_filter_step",
    "expected_cost_filtered",
    "expected_cost_unfiltered",
    "filter_predict",
    "filter_update",
    "filtered_step",
    "filtered_step_parts",
    "fitc_nlml",
    "gp_exact",
    "gp_fitc",
    "gp_kernel_mean",
    "gp_moments",
    "gp_moments_hierarchical",
    "gp_moments_known_action",
    "gp_predict",
    "lossy_belief_update",
    "map_step",
    "policy_action",
    "policy_moments",
    "rollout_filtered",
    "rollout_map",
    "rollout_unfiltered",
    "se_kernel",
    "se_network_moments",
    "squash",
    "squash_moments",
    "total_cost_map",
    "train_direct",
    "train_gp",
    "trig_moments",
    "unfiltered_step",
    "value_and_grad_filtered",
    "value_and_grad_map",
    "value_and_grad_unfiltered",
]
