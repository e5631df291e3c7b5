"""The control problem as the learning methods see it: state layout, start, horizon and cost.

The simulator (``harness``) builds one :class:`ControlProblem` from its task configuration
(``TaskConfig.problem()``); the methods, the policy optimiser and the controllers read
everything they know about the task from it, so no constant has two sources. It holds only
what a learner may know: not the true observation noise (the Direct method learns it).

Timeline (one convention everywhere): an episode of ``T`` control steps visits the states
``x_0 .. x_T`` and applies the actions ``u_0 .. u_{T-1}``; ``u_t`` is held from ``t`` to
``t + 1``. Costs are ``c(x_t)`` for ``t = 0 .. T`` (``T + 1`` of them): the predictions have
``T + 1`` rows, the policy objective is their sum (``gamma = 1``; the ``t = 0`` row does not
depend on the policy), and episode logs hold ``T + 1`` rows, the last without an action.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from algorithms.core.cost import SaturatingCost

STATE_NAMES = ("x_c", "theta", "xdot_c", "thetadot")  # paper order, theta = 0 upright
STATE_UNITS = ("m", "rad", "m/s", "rad/s")
ANGLE_INDICES = (1,)
# The RBF policy's inputs, indices into aug(x) = [x_c, theta, xdot_c, thetadot, sin, cos].
POLICY_INPUT_INDICES = (0, 2, 3, 4, 5)
POLICY_INPUT_NAMES = ("x_c", "xdot_c", "thetadot", "sin theta", "cos theta")
# (position, velocity) index pairs of the state: position_{t+1} ~ position_t + dt velocity_t.
POSITION_VELOCITY_PAIRS = ((0, 2), (1, 3))
CONTROL_RATE_HZ = 30
CONTROL_TIMESTEP = 1.0 / CONTROL_RATE_HZ  # paper: dt = 1/30 s
POLE_LENGTH = 0.2  # m (paper section 5)
COST_WIDTH = 0.25  # m, sigma_c of the saturating cost
FORCE_LIMIT = 10.0  # N
EPISODE_STEPS = 60  # 2 s


CostWidth = float | tuple[float, ...]  # one sigma_c, or several for a scale mixture


def cost_widths(sigma_c: CostWidth) -> tuple[float, ...] | None:
    """The widths of a scale mixture (a tuple or list of them), or None for one width."""
    return tuple(sigma_c) if isinstance(sigma_c, tuple | list) else None


def saturating_cost(x: Any, l: float = POLE_LENGTH, sigma_c: CostWidth = COST_WIDTH,
                    xp: Any = np):
    """The paper's cost ``1 - exp(-d^2 / (2 sigma_c^2))`` of states ``x (..., 4)``, in [0, 1].

    ``d^2 = (x_c - l sin theta)^2 + (l - l cos theta)^2`` is the squared distance from the
    pole's tip to the upright goal ``(0, l)``; ``xp`` is the array namespace. Several widths
    ``(sigma_1, .., sigma_n)`` give their scale mixture ``1 - (1/n) sum_i exp(-d^2 / (2
    sigma_i^2))`` (pilco-matlab's ``loss_cp``): the wide widths give a gradient far from the
    goal, the narrow ones reward precision near it.

    This is the simulator's reward (numpy, no JAX). The learners' cost is the core's
    :class:`algorithms.core.cost.SaturatingCost` (:attr:`ControlProblem.cost`), the same
    formula, which the core keeps itself so that it imports nothing of the task
    (``tests/test_cost.py`` checks that the two agree to rounding).
    """
    dx = x[..., 0] - l * xp.sin(x[..., 1])
    dy = l - l * xp.cos(x[..., 1])
    widths = cost_widths(sigma_c)
    if widths is None:
        return 1.0 - xp.exp(-0.5 * (dx * dx + dy * dy) / sigma_c**2)
    d2 = dx * dx + dy * dy
    return 1.0 - sum(xp.exp(-0.5 * d2 / w**2) for w in widths) / len(widths)


@dataclass(frozen=True)
class ControlProblem:
    """What a learner knows of the task (defaults: the paper's cartpole, section 5).

    Attributes:
        initial_mean: ``(D,)`` mean ``mu_0`` of the initial state ``x_0``.
        initial_cov: ``(D, D)`` covariance ``V_0`` of ``x_0`` (also the filter's prior).
        horizon: control steps ``T`` per episode (predictions have ``T + 1`` rows).
        action_limit: ``(F,)`` bounds ``u_max`` of the actions (the policy squashes into them).
        pole_length: ``l`` (m), in the cost.
        cost_width: ``sigma_c`` (m), in the cost; a tuple of widths makes the cost their
            scale mixture (:func:`saturating_cost`).
        dt: control period (s).
        frame_loss: probability that the camera loses a frame after the first (``dropout:P``
            cameras, ``harness/simulation/cameras.py``; the flags of lost frames are observed,
            so a learner knows this rate); Filtered PILCO's prediction plans with it
            (``docs/belief-prediction.md`` §2a). 0: every frame arrives.
    """

    initial_mean: tuple[float, ...] = (0.0, math.pi, 0.0, 0.0)
    initial_cov: tuple[tuple[float, ...], ...] = tuple(
        tuple(0.04 if i == j else 0.0 for j in range(4)) for i in range(4)
    )
    horizon: int = EPISODE_STEPS
    action_limit: tuple[float, ...] = (FORCE_LIMIT,)
    pole_length: float = POLE_LENGTH
    cost_width: CostWidth = COST_WIDTH
    dt: float = CONTROL_TIMESTEP
    frame_loss: float = 0.0

    def __post_init__(self) -> None:
        loss = self.frame_loss
        if isinstance(loss, bool) or not isinstance(loss, int | float) or not 0 <= loss <= 1:
            raise ValueError(f"frame_loss must be a probability in [0, 1], got {loss!r}")
        object.__setattr__(self, "frame_loss", float(loss))
        mean = np.asarray(self.initial_mean, dtype=np.float64)
        cov = np.asarray(self.initial_cov, dtype=np.float64)
        if mean.ndim != 1 or cov.shape != (mean.size, mean.size):
            raise ValueError(f"initial_mean must be (D,) and initial_cov (D, D); got "
                             f"{mean.shape}, {cov.shape}")
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))):
            raise ValueError("initial_mean and initial_cov must be finite")
        if not np.allclose(cov, cov.T) or np.any(np.linalg.eigvalsh(cov) < 0):
            raise ValueError("initial_cov must be symmetric positive semi-definite")
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, int) or self.horizon < 1:
            raise ValueError(f"horizon must be an integer >= 1, got {self.horizon!r}")
        limit = np.asarray(self.action_limit, dtype=np.float64)
        if limit.ndim != 1 or limit.size < 1 or np.any(~np.isfinite(limit)) or np.any(limit <= 0):
            raise ValueError(
                f"action_limit must be positive finite numbers, got {self.action_limit}"
            )
        widths = cost_widths(self.cost_width)
        if widths is not None:
            if not widths or not all(_positive_finite(w) for w in widths):
                raise ValueError(f"cost_width must be a positive finite number or a non-empty "
                                 f"tuple of them, got {self.cost_width!r}")
            object.__setattr__(self, "cost_width", tuple(float(w) for w in widths))
        for name in ("pole_length", "cost_width", "dt"):
            value = getattr(self, name)
            if name == "cost_width" and widths is not None:
                continue
            if not _positive_finite(value):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        object.__setattr__(self, "initial_mean", tuple(float(v) for v in mean))
        object.__setattr__(self, "initial_cov", tuple(tuple(float(v) for v in row) for row in cov))
        object.__setattr__(self, "action_limit", tuple(float(v) for v in limit))

    @property
    def state_dim(self) -> int:
        return len(self.initial_mean)

    @property
    def action_dim(self) -> int:
        return len(self.action_limit)

    @property
    def mu0(self) -> np.ndarray:
        """``(D,)`` float64 ``mu_0``."""
        return np.array(self.initial_mean, dtype=np.float64)

    @property
    def V0(self) -> np.ndarray:
        """``(D, D)`` float64 ``V_0``."""
        return np.array(self.initial_cov, dtype=np.float64)

    @property
    def umax(self) -> np.ndarray:
        """``(F,)`` float64 ``u_max``."""
        return np.array(self.action_limit, dtype=np.float64)

    @property
    def cost(self) -> SaturatingCost:
        """The cost as the core's data: ``SaturatingCost(pole_length, cost_width)``, the
        object the core's rollouts take (:class:`algorithms.core.cost.SaturatingCost`).

        The core is imported here, on first use, not at the top of this module: the simulator
        imports this module and needs neither JAX nor the core.
        """
        from algorithms.core.cost import SaturatingCost

        return SaturatingCost(self.pole_length, self.cost_width)

    def euler_mean(self) -> np.ndarray:
        """``(D, D + F)`` linear map ``x_{t+1} = x_t + dt [velocities]`` (positions advanced
        by their velocities; no action term): the prior mean of the authors' cartpole GP."""
        D, F = self.state_dim, self.action_dim
        phi = np.hstack([np.eye(D), np.zeros((D, F))])
        for position, velocity in POSITION_VELOCITY_PAIRS:
            phi[position, velocity] = self.dt
        return phi

    def to_record(self) -> dict:
        """A JSON-able description (for configs and checkpoints); ``frame_loss`` only when
        frames are lost, so records written before it existed keep their identity."""
        loss = {"frame_loss": self.frame_loss} if self.frame_loss else {}
        return {**loss,
            "initial_mean": list(self.initial_mean),
            "initial_cov": [list(row) for row in self.initial_cov],
            "horizon": self.horizon,
            "action_limit": list(self.action_limit),
            "pole_length": self.pole_length,
            "cost_width": (list(self.cost_width) if isinstance(self.cost_width, tuple)
                           else self.cost_width),
            "dt": self.dt,
        }

    @classmethod
    def from_record(cls, record: dict) -> ControlProblem:
        """Inverse of :meth:`to_record`."""
        return cls(
            initial_mean=tuple(record["initial_mean"]),
            initial_cov=tuple(tuple(row) for row in record["initial_cov"]),
            horizon=int(record["horizon"]),
            action_limit=tuple(record["action_limit"]),
            pole_length=float(record["pole_length"]),
            cost_width=(tuple(float(w) for w in record["cost_width"])
                        if isinstance(record["cost_width"], list) else float(record["cost_width"])),
            dt=float(record["dt"]),
            frame_loss=float(record.get("frame_loss", 0.0)),
        )


def _positive_finite(value: Any) -> bool:
    return (not isinstance(value, bool) and isinstance(value, int | float)
            and math.isfinite(value) and value > 0)
