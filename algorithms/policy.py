"""The learnt policy: PILCO's RBF network in pseudo-input form, its parameters and its start.

The policy is ``u = u_max squash(sum_p w_p exp(-|(y - c_p) / ell|^2 / 2))`` on the inputs
``y = [x_c, xdot_c, thetadot, sin theta, cos theta]`` (``algorithms.core.RBFPolicy``). As in
PILCO's ``congp``, the optimiser does not move the weights ``w`` but pseudo-targets ``t``: the
weights are ``w = (K_c + 0.01^2 I)^{-1} t`` with ``K_c`` the unit-amplitude kernel between the
centres, computed inside the objective. The trainable parameters are one pytree,
:class:`PolicyParams` (centres, pseudo-targets, log length-scales); ``u_max`` is the plant's
and stays fixed.

The start (:func:`initial_policy_params`) follows the authors' cartpole script (PILCOcart,
``doitSwingup.m``): centres drawn from ``N(m_in, I)`` around the policy input ``m_in`` of the
initial state mean, pseudo-targets ``0.1 N(0, 1)``, length-scales ``[1, 1, 1, 0.7, 0.7]``.
Centres drawn from the initial-state distribution instead (pilco-matlab) all sit where the
pole hangs, and learning then plateaus at a partial swing-up (``docs/findings.md``).

A policy on the whole belief (``inputs="belief"``, :class:`~algorithms.core.BeliefPolicy`)
sees the same five inputs of the belief mean and then the belief's four log standard
deviations ``log sqrt(diag V)``: nine inputs, their centres spread by 1 (a factor ``e``)
around the log standard deviations of the initial state's covariance ``V_0``, their
length-scales 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from algorithms.core.gp import se_kernel
from algorithms.core.linalg import cho_solve, safe_cholesky
from algorithms.core.policy import RBFPolicy, augment
from algorithms.problem import ANGLE_INDICES, POLICY_INPUT_INDICES, STATE_NAMES, ControlProblem
from algorithms.validation import integer

POLICY_INPUTS = ("state", "belief")
# A BeliefPolicy's inputs as indices into augment([m; s]) = [m (4), s (4), sin m_1, cos m_1]:
# the five of POLICY_INPUT_INDICES (x_c, xdot_c, thetadot, sin, cos), then the four s.
_STATE_DIM = len(STATE_NAMES)
BELIEF_POLICY_INPUT_INDICES = tuple(i if i < _STATE_DIM else i + _STATE_DIM
                                    for i in POLICY_INPUT_INDICES) + tuple(
    range(_STATE_DIM, 2 * _STATE_DIM))


@dataclass(frozen=True)
class PolicyConfig:
    """The policy's size and start.

    Attributes:
        num_basis: RBF centres ``P`` (paper: 100).
        center_spread: std of the centres around the initial policy input, a number or one
            per input (``N(m_in, diag(s^2))``).
        target_std: std of the initial pseudo-targets.
        initial_lengthscales: per policy input ``[x_c, xdot_c, thetadot, sin, cos]``.
        pseudo_noise_std: the pseudo-targets' noise in ``w = (K_c + s^2 I)^{-1} t`` (0.01).
    """

    num_basis: int = 100
    center_spread: float | tuple[float, ...] = 1.0
    target_std: float = 0.1
    initial_lengthscales: tuple[float, ...] = (1.0, 1.0, 1.0, 0.7, 0.7)
    pseudo_noise_std: float = 0.01

    def __post_init__(self) -> None:
        object.__setattr__(self, "num_basis", integer("num_basis", self.num_basis, 1))
        for name in ("target_std", "pseudo_noise_std"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        spread = self.center_spread
        spread = (float(spread),) * len(POLICY_INPUT_INDICES) if isinstance(spread, int | float) \
            else tuple(float(v) for v in spread)
        if len(spread) != len(POLICY_INPUT_INDICES) or not all(
                math.isfinite(v) and v > 0 for v in spread):
            raise ValueError(f"center_spread must be a positive number or "
                             f"{len(POLICY_INPUT_INDICES)} of them, got {self.center_spread!r}")
        object.__setattr__(self, "center_spread", spread)
        scales = tuple(float(v) for v in self.initial_lengthscales)
        if len(scales) != len(POLICY_INPUT_INDICES) or not all(
                math.isfinite(v) and v > 0 for v in scales):
            raise ValueError(f"initial_lengthscales must be {len(POLICY_INPUT_INDICES)} positive "
                             f"numbers, got {self.initial_lengthscales!r}")
        object.__setattr__(self, "initial_lengthscales", scales)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class PolicyParams:
    """The policy's trainable parameters.

    Attributes:
        centers: ``(P, p)`` RBF centres (pseudo-inputs) in policy-input space.
        targets: ``(F, P)`` pseudo-targets ``t``.
        log_lengthscales: ``(F, p)`` log length-scales.
    """

    centers: jax.Array
    targets: jax.Array
    log_lengthscales: jax.Array


def initial_policy_input(problem: ControlProblem, inputs: str = "state") -> np.ndarray:
    """``(p,)`` policy input ``[x_c, xdot_c, thetadot, sin theta, cos theta]`` at ``mu_0``;
    ``inputs="belief"``: followed by the log standard deviations of ``V_0``."""
    state = np.asarray(augment(jnp.asarray(problem.mu0), ANGLE_INDICES))[list(POLICY_INPUT_INDICES)]
    if _checked_inputs(inputs) == "state":
        return state
    return np.concatenate([state, 0.5 * np.log(np.diag(np.asarray(problem.V0)))])


def initial_policy_params(problem: ControlProblem, config: PolicyConfig,
                          seed: int | np.random.SeedSequence, inputs: str = "state"
                          ) -> PolicyParams:
    """A random start (module docstring); the same seed gives the same parameters.
    ``inputs``: ``"state"`` (the policy on a state estimate) or ``"belief"`` (on the belief
    mean and log standard deviations)."""
    rng = np.random.default_rng(seed)
    extra = 0 if _checked_inputs(inputs) == "state" else problem.state_dim
    p, F = len(POLICY_INPUT_INDICES) + extra, problem.action_dim
    spread = np.concatenate([config.center_spread, np.ones(extra)])
    centers = initial_policy_input(problem, inputs) + spread * \
        rng.standard_normal((config.num_basis, p))
    targets = config.target_std * rng.standard_normal((F, config.num_basis))
    lengthscales = np.concatenate([config.initial_lengthscales, np.ones(extra)])
    log_lengthscales = np.tile(np.log(lengthscales), (F, 1))
    return PolicyParams(jnp.asarray(centers), jnp.asarray(targets), jnp.asarray(log_lengthscales))


def policy_inputs_of(params: PolicyParams) -> str:
    """``"state"`` or ``"belief"``: what a policy of ``params`` sees (from its centres' width)."""
    width = int(np.shape(params.centers)[1])
    if width == len(POLICY_INPUT_INDICES):
        return "state"
    if width == len(BELIEF_POLICY_INPUT_INDICES):
        return "belief"
    raise ValueError(f"policy centres of width {width}: expected {len(POLICY_INPUT_INDICES)} "
                     f"(state) or {len(BELIEF_POLICY_INPUT_INDICES)} (belief) inputs")


def _checked_inputs(inputs: str) -> str:
    if inputs not in POLICY_INPUTS:
        raise ValueError(f"policy inputs must be one of {POLICY_INPUTS}, got {inputs!r}")
    return inputs


def policy_weights(params: PolicyParams, pseudo_noise_std: float = 0.01) -> jax.Array:
    """``(F, P)`` weights ``w_f = (K_c,f + s^2 I)^{-1} t_f`` (unit-amplitude SE kernel)."""
    P = params.centers.shape[0]

    def one_output(log_ell, target):
        K = se_kernel(params.centers, params.centers, jnp.exp(log_ell), 1.0)
        return cho_solve(safe_cholesky(K + pseudo_noise_std**2 * jnp.eye(P)), target)

    return jax.vmap(one_output)(params.log_lengthscales, params.targets)


def rbf_policy(params: PolicyParams, problem: ControlProblem,
               pseudo_noise_std: float = 0.01) -> RBFPolicy:
    """The :class:`~algorithms.core.RBFPolicy` of ``params`` (differentiable in ``params``);
    for belief inputs (:func:`policy_inputs_of`) the RBF network on ``[m; s]`` that a
    :class:`~algorithms.core.BeliefPolicy` wraps."""
    belief = policy_inputs_of(params) == "belief"
    return RBFPolicy(
        centers=params.centers,
        weights=policy_weights(params, pseudo_noise_std),
        lengthscales=jnp.exp(params.log_lengthscales),
        umax=problem.action_limit,
        angle_idx=ANGLE_INDICES,
        input_idx=BELIEF_POLICY_INPUT_INDICES if belief else POLICY_INPUT_INDICES,
    )
