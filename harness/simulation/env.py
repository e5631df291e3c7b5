"""The noisy cartpole of McAllister & Rasmussen (NIPS 2017, section 5) as a dm_control environment.

State order everywhere: ``x = [x_c, theta, xdot_c, thetadot]`` with ``theta = 0`` upright and
``theta = pi`` hanging down; the tip of the pole is at ``(x_c - l sin(theta), l cos(theta))``.

* Dynamics: MuJoCo, ``models/cartpole.xml`` (RK4, 1/300 s, 10 sub-steps per control step).
* Control: one force on the cart, held for ``dt = 1/30`` s, clipped to ``[-10, 10]`` N.
* Episodes: exactly ``episode_steps`` (60) control steps after the reset observation at ``t = 0``.
* Initial state: ``x_0 ~ N([0, pi, 0, 0], 0.2^2 I)``.
* Observation: only ``noisy_state`` = ``x_t + eps_t``, ``eps_t ~ N(0, Sigma_eps)`` with
  ``Sigma_eps^(1/2) = k diag(0.01 m, 0.01 rad, 0.01/dt m/s, 0.01/dt rad/s)``. The noise-free
  state is for the harness and logs only: ``env.physics.latent_state()``.
* Reward: ``1 - c(x_t)`` at the time step that reaches ``x_t`` (``t = 1 .. T``; the reset's has
  none, as in dm_env), cost ``c = 1 - exp(-d^2 / (2 sigma_c^2))``, ``d`` the distance from the
  tip to the upright goal ``(0, l)``, ``sigma_c = 0.25`` m. So the costs ``c(x_0) .. c(x_T)``
  that logs, predictions and evaluations hold (see :mod:`algorithms.problem`) are
  ``c(x_0)`` followed by ``1 - reward`` of each step.

Random streams: initial states and observation noise come from separate generators spawned from
the seed, and the noise is drawn as standard normals scaled by its standard deviation, so the
noise factor ``k`` never changes the latent trajectory of a seed under the same actions.
"""

from __future__ import annotations

import collections
import math
import numbers
import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from dm_control import mujoco
from dm_control.rl import control
from dm_control.suite import base
from dm_env import specs
from fpilco_models import model_path

from algorithms.problem import CONTROL_TIMESTEP as CONTROL_TIMESTEP
from algorithms.problem import (
    COST_WIDTH,
    EPISODE_STEPS,
    FORCE_LIMIT,
    POLE_LENGTH,
    ControlProblem,
    saturating_cost,
)
from algorithms.problem import STATE_NAMES as STATE_NAMES
from algorithms.validation import fresh_seed_sequence, integer
from harness.simulation.cameras import (
    DEFAULT_CAMERA,
    FRAME_VALID_KEY,
    Camera,
    CameraMemory,
    CameraSetting,
    canonical_camera,
    observe,
)

OBSERVATION_KEY = "noisy_state"
STATE_DIM = len(STATE_NAMES)
# Camera noise of one unit of k (paper section 5): 0.01 m, 0.01 rad, and 0.01 per dt for rates.
_NOISE_PER_UNIT_K = 0.01

SeedLike = int | np.integer | np.random.SeedSequence


def observation_noise_std(noise_factor: float, dt: float = CONTROL_TIMESTEP) -> np.ndarray:
    """``(4,)`` diagonal of ``Sigma_eps^(1/2)``: ``k * [0.01, 0.01, 0.01/dt, 0.01/dt]``."""
    k = _finite_real("noise_factor", noise_factor, minimum=0.0)
    step = _finite_real("dt", dt, minimum=0.0, strict=True)
    base_std = np.array([1.0, 1.0, 1.0 / step, 1.0 / step]) * _NOISE_PER_UNIT_K
    return k * base_std


def cartpole_cost_np(
    x: np.ndarray, l: float = POLE_LENGTH, sigma_c: float = COST_WIDTH
) -> np.ndarray:
    """Saturating cost of states ``x (..., 4) -> (...)`` in numpy
    (:func:`algorithms.problem.saturating_cost`, the core's formula)."""
    states = np.asarray(x, dtype=np.float64)
    if states.shape[-1:] != (STATE_DIM,):
        raise ValueError(f"states must have shape (..., 4), got {states.shape}")
    return saturating_cost(states, l, sigma_c, xp=np)


@dataclass(frozen=True)
class TaskConfig:
    """Configuration of the noisy cartpole task (defaults: the paper's section 5).

    Attributes:
        noise_factor: camera noise factor ``k`` (paper: 3), ``>= 0``.
        episode_steps: control steps per episode (paper: 60, i.e. 2 s).
        initial_mean: ``(4,)`` mean of ``x_0``.
        initial_std: standard deviation of ``x_0``, a scalar or ``(4,)`` (diagonal covariance).
        pole_length: ``l`` (m); rewrites the MJCF (tip mass position) and enters the cost.
        cost_width: ``sigma_c`` (m) of the saturating cost.
        force_limit: the force is clipped to ``[-force_limit, force_limit]`` N (MuJoCo ctrlrange).
        pole_mass: ``"tip"`` (the paper's text: a point mass at the tip) or ``"uniform"`` (a
            rod, as the paper's printed equations of motion; see :func:`cartpole_mjcf`).
        camera: the observation model's spec string (``harness.simulation.cameras``):
            ``"gaussian"`` (the paper's), ``"finite-difference"``, ``"dropout:P"`` or
            ``"outliers:P:S"``; stored canonically.
    """

    noise_factor: float = 3.0
    episode_steps: int = EPISODE_STEPS
    initial_mean: tuple[float, float, float, float] = (0.0, math.pi, 0.0, 0.0)
    initial_std: float | tuple[float, float, float, float] = 0.2
    pole_length: float = POLE_LENGTH
    cost_width: float = COST_WIDTH
    force_limit: float = FORCE_LIMIT
    pole_mass: str = "tip"
    camera: str = DEFAULT_CAMERA

    def __post_init__(self) -> None:
        _finite_real("noise_factor", self.noise_factor, minimum=0.0)
        object.__setattr__(self, "camera", canonical_camera(self.camera))
        object.__setattr__(self, "episode_steps", integer("episode_steps", self.episode_steps, 1))
        object.__setattr__(self, "initial_mean", _state_vector("initial_mean", self.initial_mean))
        if isinstance(self.initial_std, numbers.Real):
            std = _finite_real("initial_std", self.initial_std, minimum=0.0)
        else:
            std = _state_vector("initial_std", self.initial_std)
            if min(std) < 0.0:
                raise ValueError(f"initial_std must be >= 0, got {std}")
        object.__setattr__(self, "initial_std", std)
        for name in ("pole_length", "cost_width", "force_limit"):
            _finite_real(name, getattr(self, name), minimum=0.0, strict=True)
        if self.pole_mass not in POLE_MASSES:
            raise ValueError(f"pole_mass must be one of {POLE_MASSES}, got {self.pole_mass!r}")

    @property
    def initial_std_vector(self) -> np.ndarray:
        """``(4,)`` standard deviations of ``x_0``."""
        return np.broadcast_to(np.asarray(self.initial_std, dtype=np.float64), (STATE_DIM,)).copy()

    @property
    def observation_noise_cov(self) -> np.ndarray:
        """``(4, 4)`` true camera-noise covariance ``Sigma_eps`` (the learners do not see it,
        unless a run's dynamics take it as known: ``DynamicsConfig.obs_noise``)."""
        return np.diag(observation_noise_std(self.noise_factor) ** 2)

    def problem(self) -> ControlProblem:
        """What a learner knows of this task: start distribution, horizon, action bound, cost."""
        return ControlProblem(
            initial_mean=self.initial_mean,
            initial_cov=tuple(map(tuple, np.diag(self.initial_std_vector**2))),
            horizon=self.episode_steps,
            action_limit=(self.force_limit,),
            pole_length=self.pole_length,
            cost_width=self.cost_width,
            dt=CONTROL_TIMESTEP,
            frame_loss=Camera.parse(self.camera).drop_probability,
        )


POLE_MASSES = ("tip", "uniform")
POLE_MASS = 0.5  # kg


def cartpole_mjcf(pole_length: float = 0.2, force_limit: float = 10.0,
                  pole_mass: str = "tip") -> str:
    """MJCF text of the cartpole; the shipped file verbatim for the paper's values.

    ``pole_mass="uniform"`` spreads the pole's 0.5 kg along it (a rod: centre of mass at
    ``l / 2``, inertia ``m l^2 / 12`` about it), the body the paper's printed equations of
    motion describe; the default ``"tip"`` is the point mass at the tip its text describes.
    """
    if pole_mass not in POLE_MASSES:
        raise ValueError(f"pole_mass must be one of {POLE_MASSES}, got {pole_mass!r}")
    text = model_path().read_text()
    if pole_length == 0.2 and force_limit == 10.0 and pole_mass == "tip":
        return text
    root = ElementTree.fromstring(text)
    pole = _find_named(root, "body", "pole")
    inertial = _single(pole, "inertial")
    _set_component(inertial, "pos", 2, pole_length if pole_mass == "tip" else pole_length / 2)
    if pole_mass == "uniform":
        rod = POLE_MASS * pole_length**2 / 12.0
        inertial.set("diaginertia", f"{rod!r} {rod!r} 1e-12")
    _set_component(_find_named(root, "site", "tip"), "pos", 2, pole_length)
    _set_component(_find_named(root, "site", "goal"), "pos", 2, pole_length)
    _set_component(_find_named(root, "geom", "tip_ball"), "pos", 2, pole_length)
    _set_component(_find_named(root, "geom", "pole_rod"), "fromto", 5, pole_length)
    _find_named(root, "motor", "force").set("ctrlrange", f"{-force_limit!r} {force_limit!r}")
    return ElementTree.tostring(root, encoding="unicode")


class CartpolePhysics(mujoco.Physics):
    """MuJoCo physics of the cartpole with the paper's state convention."""

    @classmethod
    def from_config(cls, config: TaskConfig) -> CartpolePhysics:
        """Physics compiled from the MJCF for ``config.pole_length`` and ``config.force_limit``."""
        return cls.from_xml_string(cartpole_mjcf(config.pole_length, config.force_limit,
                                                 config.pole_mass))

    def latent_state(self) -> np.ndarray:
        """``(4,)`` float64 noise-free state ``[x_c, theta, xdot_c, thetadot]`` (a copy)."""
        # The MJCF declares the slider before the hinge: qpos = [x_c, theta], qvel likewise.
        return np.concatenate([self.data.qpos[:2], self.data.qvel[:2]]).astype(np.float64)

    def set_latent_state(self, x: np.ndarray) -> None:
        """Set the state to ``x`` (4,) ``[x_c, theta, xdot_c, thetadot]`` and update kinematics."""
        state = np.asarray(x, dtype=np.float64)
        if state.shape != (STATE_DIM,):
            raise ValueError(f"latent state must have shape (4,), got {state.shape}")
        if not np.all(np.isfinite(state)):
            raise ValueError(f"latent state must be finite, got {state}")
        self.data.qpos[:2] = state[:2]
        self.data.qvel[:2] = state[2:]
        self.forward()

    def tip_position(self) -> np.ndarray:
        """``(2,)`` world ``(x, z)`` of the ``tip`` site, ``(x_c - l sin(theta), l cos(theta))``."""
        return np.array(self.named.data.site_xpos["tip"][[0, 2]], dtype=np.float64)

    def applied_force(self) -> np.ndarray:
        """``(1,)`` force (N) the motor applies: the commanded control clipped to ctrlrange."""
        low, high = self.model.actuator_ctrlrange[0]
        gear = self.model.actuator_gear[0, 0]
        return np.clip(np.array(self.data.ctrl[:1], dtype=np.float64), low, high) * gear


class NoisyCartpoleTask(base.Task):
    """Swing-up and balance under Gaussian camera noise (dm_control ``Task``)."""

    def __init__(self, config: TaskConfig | None = None, seed: SeedLike = 0) -> None:
        self._config = config if config is not None else TaskConfig()
        # The fourth stream (frame losses, outlier choices) leaves the first three as they were.
        initial_state_seed, noise_seed, legacy_seed, camera_seed = (
            fresh_seed_sequence(seed).spawn(4))
        # dm_control's own RandomState (Task.random) is unused here but seeded all the same.
        super().__init__(random=np.random.RandomState(np.random.MT19937(legacy_seed)))
        self._initial_state_rng = np.random.default_rng(initial_state_seed)
        self._noise_rng = np.random.default_rng(noise_seed)
        self._noise_std = observation_noise_std(self._config.noise_factor)
        self._camera = Camera.parse(self._config.camera)
        self._camera_setting = CameraSetting(self._camera, self._noise_std, CONTROL_TIMESTEP)
        self._camera_rng = np.random.default_rng(camera_seed)
        self._camera_memory = CameraMemory()
        self._steps_taken = 0

    @property
    def config(self) -> TaskConfig:
        return self._config

    @property
    def observation_noise_std(self) -> np.ndarray:
        """``(4,)`` diagonal of ``Sigma_eps^(1/2)``."""
        return self._noise_std.copy()

    @property
    def observation_noise_cov(self) -> np.ndarray:
        """``(4, 4)`` ``Sigma_eps``."""
        return self._config.observation_noise_cov

    @property
    def steps_taken(self) -> int:
        """Control steps taken since the last reset."""
        return self._steps_taken

    def initialize_episode(self, physics: CartpolePhysics) -> None:
        """Draw ``x_0 ~ N(initial_mean, diag(initial_std^2))`` from the initial-state stream."""
        standard_normal = self._initial_state_rng.standard_normal(STATE_DIM)
        mean = np.asarray(self._config.initial_mean)
        physics.set_latent_state(mean + self._config.initial_std_vector * standard_normal)
        self._steps_taken = 0
        self._camera_memory = CameraMemory()
        super().initialize_episode(physics)

    def before_step(self, action: Any, physics: CartpolePhysics) -> None:
        """Command the force ``action`` (scalar or (1,)); MuJoCo clips it to ctrlrange."""
        physics.set_control(_validated_action(action))
        self._steps_taken += 1

    def get_observation(self, physics: CartpolePhysics) -> collections.OrderedDict:
        """``{"noisy_state": z_t}``: the camera's reading of the latent state (the paper's
        ``x_t + eps_t`` by default), one draw from the noise stream per call; a camera that
        loses frames adds ``{"frame_valid": bool}`` (``harness.simulation.cameras``)."""
        standard_normal = self._noise_rng.standard_normal(STATE_DIM)
        latent = physics.latent_state()
        if self._camera.kind == DEFAULT_CAMERA:  # the paper's camera, as it always was
            return collections.OrderedDict(
                [(OBSERVATION_KEY, latent + self._noise_std * standard_normal)])
        reading, valid = observe(self._camera_setting, latent, standard_normal,
                                 self._camera_rng, self._camera_memory)
        observation = collections.OrderedDict([(OBSERVATION_KEY, reading)])
        if self._camera.drops_frames:
            observation[FRAME_VALID_KEY] = np.array(valid)
        return observation

    def observation_spec(self, physics: CartpolePhysics) -> collections.OrderedDict:
        """The spec without drawing an observation (dm_control would otherwise draw noise)."""
        spec = specs.Array((STATE_DIM,), np.float64, name=OBSERVATION_KEY)
        entries = [(OBSERVATION_KEY, spec)]
        if self._camera.drops_frames:
            entries.append((FRAME_VALID_KEY, specs.Array((), np.bool_, name=FRAME_VALID_KEY)))
        return collections.OrderedDict(entries)

    def get_reward(self, physics: CartpolePhysics) -> float:
        """``1 - cost`` of the latent state."""
        cost = cartpole_cost_np(
            physics.latent_state(), self._config.pole_length, self._config.cost_width
        )
        return float(1.0 - cost)

    def get_termination(self, physics: CartpolePhysics) -> float | None:
        """End the episode (discount 1: a time limit, not a failure) after ``episode_steps``."""
        return 1.0 if self._steps_taken >= self._config.episode_steps else None


def make_env(
    noise_factor: float = 3.0, seed: SeedLike = 0, **overrides: Any
) -> control.Environment:
    """The noisy cartpole environment: ``dt = 1/30`` s, ``episode_steps`` steps per episode.

    Args:
        noise_factor: camera noise factor ``k`` (paper: 3).
        seed: an int or a ``np.random.SeedSequence``; the same seed gives the same data.
        **overrides: other ``TaskConfig`` fields, e.g. ``episode_steps=30``.

    The episode length is counted by the task (``get_termination``), not by dm_control's float
    time limit, so it is exactly ``episode_steps``.
    """
    valid = sorted(field.name for field in fields(TaskConfig) if field.name != "noise_factor")
    unknown = sorted(set(overrides) - set(valid))
    if unknown:
        raise ValueError(f"unknown override(s) {unknown}; valid overrides are {valid}")
    config = TaskConfig(noise_factor=noise_factor, **overrides)
    physics = CartpolePhysics.from_config(config)
    task = NoisyCartpoleTask(config, seed)
    return control.Environment(
        physics, task, time_limit=float("inf"), control_timestep=CONTROL_TIMESTEP
    )


def _finite_real(name: str, value: Any, minimum: float, strict: bool = False) -> float:
    """``value`` as a float, or a ValueError naming ``name`` when not a finite number >= minimum."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{name} must be finite, got {number}")
    if number < minimum or (strict and number == minimum):
        relation = ">" if strict else ">="
        raise ValueError(f"{name} must be {relation} {minimum}, got {number}")
    return number


def _state_vector(name: str, value: Any) -> tuple[float, float, float, float]:
    """``value`` as 4 finite floats, or a ValueError naming ``name``."""
    try:
        vector = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be 4 numbers, got {value!r}") from error
    if vector.shape != (STATE_DIM,):
        raise ValueError(f"{name} must have shape (4,), got {vector.shape}")
    if not np.all(np.isfinite(vector)):
        raise ValueError(f"{name} must be finite, got {vector}")
    first, second, third, fourth = (float(entry) for entry in vector)
    return first, second, third, fourth


def _validated_action(action: Any) -> np.ndarray:
    """``(1,)`` float64 force from a scalar or (1,) action; ValueError on anything else."""
    action = getattr(action, "continuous_actions", action)
    try:
        force = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"action must be a number or shape (1,), got {action!r}") from error
    if force.shape not in ((), (1,)):
        raise ValueError(f"action must be a scalar or have shape (1,), got shape {force.shape}")
    force = force.reshape(1)
    if not np.all(np.isfinite(force)):
        raise ValueError(f"action must be finite, got {force[0]}")
    return force


def _find_named(root: ElementTree.Element, tag: str, name: str) -> ElementTree.Element:
    element = root.find(f".//{tag}[@name='{name}']")
    if element is None:
        raise ValueError(f"the cartpole MJCF has no <{tag} name={name!r}>")
    return element


def _single(parent: ElementTree.Element, tag: str) -> ElementTree.Element:
    element = parent.find(tag)
    if element is None:
        raise ValueError(f"the cartpole MJCF has no <{tag}> under <{parent.tag}>")
    return element


def _set_component(element: ElementTree.Element, attribute: str, index: int, value: float) -> None:
    """Replace entry ``index`` of the space-separated numeric ``attribute`` of ``element``."""
    entries = element.get(attribute, "").split()
    entries[index] = repr(float(value))
    element.set(attribute, " ".join(entries))
