"""Observation models of the cartpole's camera, each named by one spec string.

The paper's camera adds white Gaussian noise to all four state variables; it says itself that
a camera "cannot observe velocities directly but can estimate them with finite differences",
and lists degraded observations as future work. The models (``k`` is the noise factor,
``s = k [0.01 m, 0.01 rad, 0.01/dt m/s, 0.01/dt rad/s]`` the paper's noise standard
deviations, ``n_t ~ N(0, I)`` one draw of the task's noise stream per frame):

* ``"gaussian"`` (the default, the paper's): ``z_t = x_t + s * n_t``.
* ``"finite-difference"``: the camera sees the cart position and the angle,
  ``z^p_t = p_t + s_p * n^p_t``, and reports as velocities the finite differences
  ``z^v_t = (z^p_t - z^p_{t-1}) / dt`` of consecutive noisy positions. Their noise,
  ``(s_p / dt) (n^p_t - n^p_{t-1})`` plus the difference's own error ``(p_t - p_{t-1}) / dt
  - v_t``, has variance ``2 s_p^2 / dt^2``, is correlated with the position's noise
  (covariance ``s_p^2 / dt``) and between consecutive frames (lag-one correlation -1/2).
  The first frame of an episode differences against a virtual frame one step back,
  ``p_0 - dt v_0`` with its own noise, so it has the statistics of every later frame.
* ``"dropout:P"``: the Gaussian camera, each frame after the first lost with probability
  ``P``. A lost frame repeats the last delivered reading (never a zero, never a NaN) and is
  marked by the observation entry ``frame_valid = False``.
* ``"outliers:P:S"``: the Gaussian camera whose noise, for each reading (each state variable
  of each frame) independently with probability ``P``, is ``S`` times wider: a heavy-tailed
  scale mixture ``(1 - P) N(0, s^2) + P N(0, S^2 s^2)``.

Every model draws the same Gaussian noise stream as the default (one standard normal vector
per frame), so the default camera is unchanged bit for bit and a seed gives the same
position noise under every camera; the frame losses and outlier choices come from a stream
of their own (``NoisyCartpoleTask``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from algorithms.problem import POSITION_VELOCITY_PAIRS

CAMERA_KINDS = ("gaussian", "finite-difference", "dropout", "outliers")
DEFAULT_CAMERA = "gaussian"
FRAME_VALID_KEY = "frame_valid"
# The state's positions and their velocities, from the problem's one list of the pairs.
_POSITIONS = np.array([position for position, _ in POSITION_VELOCITY_PAIRS])
_VELOCITIES = np.array([velocity for _, velocity in POSITION_VELOCITY_PAIRS])


@dataclass(frozen=True)
class Camera:
    """An observation model (module docstring), from its spec string by :meth:`parse`.

    Attributes: kind (one of :data:`CAMERA_KINDS`), drop_probability (``dropout``),
    outlier_probability and outlier_scale (``outliers``).
    """

    kind: str = DEFAULT_CAMERA
    drop_probability: float = 0.0
    outlier_probability: float = 0.0
    outlier_scale: float = 1.0

    @classmethod
    def parse(cls, spec: str) -> Camera:
        """The camera of ``spec``: ``gaussian``, ``finite-difference``, ``dropout:P`` or
        ``outliers:P:S`` (``0 <= P <= 1``, ``S >= 1``); ``ValueError`` otherwise."""
        if not isinstance(spec, str):
            raise ValueError(f"a camera is a spec string such as 'dropout:0.2', got {spec!r}")
        kind, *values = spec.strip().split(":")
        expected = {"gaussian": 0, "finite-difference": 0, "dropout": 1, "outliers": 2}
        if kind not in expected:
            raise ValueError(f"unknown camera {spec!r}; cameras: gaussian, finite-difference, "
                             "dropout:P, outliers:P:S")
        if len(values) != expected[kind]:
            form = {"gaussian": "gaussian", "finite-difference": "finite-difference",
                    "dropout": "dropout:P", "outliers": "outliers:P:S"}[kind]
            raise ValueError(f"camera {spec!r} must be written {form}")
        numbers = [_number(spec, value) for value in values]
        if numbers and not 0.0 <= numbers[0] <= 1.0:
            raise ValueError(f"camera {spec!r}: the probability P must lie in [0, 1]")
        if kind == "dropout":
            return cls(kind, drop_probability=numbers[0])
        if kind == "outliers":
            if numbers[1] < 1.0:
                raise ValueError(f"camera {spec!r}: the scale S must be >= 1")
            return cls(kind, outlier_probability=numbers[0], outlier_scale=numbers[1])
        return cls(kind)

    @property
    def spec(self) -> str:
        """The canonical spec string (``Camera.parse(camera.spec) == camera``)."""
        if self.kind == "dropout":
            return f"dropout:{self.drop_probability:g}"
        if self.kind == "outliers":
            return f"outliers:{self.outlier_probability:g}:{self.outlier_scale:g}"
        return self.kind

    @property
    def drops_frames(self) -> bool:
        """Whether observations carry the :data:`FRAME_VALID_KEY` entry."""
        return self.kind == "dropout"


def canonical_camera(spec: str) -> str:
    """``spec`` validated and written canonically (``"dropout:0.20"`` -> ``"dropout:0.2"``)."""
    return Camera.parse(spec).spec


def _number(spec: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"camera {spec!r}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"camera {spec!r}: {text!r} is not finite")
    return value


@dataclass
class CameraMemory:
    """What a camera remembers within an episode: the last delivered reading and, for
    finite differences, the previous frame's noisy positions."""

    last_reading: np.ndarray | None = None
    previous_positions: np.ndarray | None = None
    frames: int = 0


@dataclass(frozen=True)
class CameraSetting:
    """A camera as a task mounts it: what stays fixed across its frames.

    Attributes:
        camera: the observation model.
        noise_std: ``(4,)`` the paper's noise standard deviations ``s`` at the task's noise
            factor.
        dt: the frame period in seconds (the control period): the finite differences' step.
    """

    camera: Camera
    noise_std: np.ndarray
    dt: float


def observe(setting: CameraSetting, latent: np.ndarray, standard_normal: np.ndarray,
            events: np.random.Generator, memory: CameraMemory) -> tuple[np.ndarray, bool]:
    """One frame: the reading ``(4,)`` and whether it is a new frame (False: lost).

    Args:
        setting: the camera and its fixed noise scale and frame period; latent: ``(4,)``
        state; standard_normal: ``(4,)`` this frame's draw of the task's noise stream;
        events: the stream of frame losses and outlier choices; memory: updated in place.
    """
    camera, noise_std = setting.camera, setting.noise_std
    first = memory.frames == 0
    memory.frames += 1
    if camera.kind == "dropout" and not first and events.random() < camera.drop_probability:
        return memory.last_reading.copy(), False  # the first frame always arrives
    if camera.kind == "outliers":
        wide = events.random(latent.shape[0]) < camera.outlier_probability
        reading = latent + noise_std * standard_normal * np.where(wide, camera.outlier_scale,
                                                                  1.0)
    elif camera.kind == "finite-difference":
        reading = _finite_difference(setting, latent, standard_normal, events, memory)
    else:  # gaussian, or a delivered dropout frame
        reading = latent + noise_std * standard_normal
    memory.last_reading = reading.copy()
    return reading, True


def _finite_difference(setting: CameraSetting, latent: np.ndarray, standard_normal: np.ndarray,
                       events: np.random.Generator, memory: CameraMemory) -> np.ndarray:
    """The finite-difference camera's reading (module docstring); the first frame of an
    episode draws its virtual previous frame's noise from ``events``."""
    noise_std, dt = setting.noise_std, setting.dt
    positions = latent[_POSITIONS] + noise_std[_POSITIONS] * standard_normal[_POSITIONS]
    previous = memory.previous_positions
    if previous is None:  # a virtual frame one step back, with its own noise
        previous = (latent[_POSITIONS] - dt * latent[_VELOCITIES]
                    + noise_std[_POSITIONS] * events.standard_normal(_POSITIONS.size))
    memory.previous_positions = positions
    reading = np.empty_like(latent)
    reading[_POSITIONS] = positions
    reading[_VELOCITIES] = (positions - previous) / dt
    return reading
