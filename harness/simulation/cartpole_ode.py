"""Reference ODEs of the cartpole (McAllister & Rasmussen 2017, section 5).

Used to check the MuJoCo model (``models/cartpole.xml``); the harness never simulates with it.

Convention of the paper: state ``x = [x_c, theta, xdot_c, thetadot]``, ``theta = 0`` upright,
``theta = pi`` hanging down, tip of the pole at ``p = (x_c - l sin(theta), l cos(theta))``
(world x along the rail, z up). Cart mass ``m_c``, point mass ``m_p`` at the tip of a massless
rod of length ``l``, gravity ``g``, viscous friction ``b`` on the cart, horizontal force ``u``.

Lagrangian. With ``pdot = (xdot_c - l cos(theta) thetadot, -l sin(theta) thetadot)``::

    T = 1/2 (m_c + m_p) xdot_c^2 - m_p l cos(theta) xdot_c thetadot + 1/2 m_p l^2 thetadot^2
    V = m_p g l cos(theta)
    L = T - V

Euler-Lagrange, with the generalised force ``F_ext = u - b xdot_c`` on ``x_c`` only::

    (m_c + m_p) xddot_c - m_p l cos(theta) thetaddot + m_p l sin(theta) thetadot^2 = u - b xdot_c
    -m_p l cos(theta) xddot_c + m_p l^2 thetaddot - m_p g l sin(theta)             = 0

Solving the 2x2 system (determinant ``m_p l^2 (m_c + m_p sin^2 theta)``), with
``f = u - b xdot_c - m_p l sin(theta) thetadot^2``::

    xddot_c   = (f + m_p g sin(theta) cos(theta)) / (m_c + m_p sin^2 theta)
    thetaddot = ((m_c + m_p) g sin(theta) + f cos(theta)) / (l (m_c + m_p sin^2 theta))

The paper's text puts the pole's mass at its tip, but the equations of motion it prints are
those of a uniform rod of length ``l`` (centre of mass at ``l/2``, inertia ``m_p l^2 / 12`` about
it); in this convention they read, with ``s = sin(theta)``, ``c = cos(theta)``,
``M = m_c + m_p``::

    xddot_c   = (4 (u - b xdot_c) - 2 m_p l thetadot^2 s + 3 m_p g s c) / (4 M - 3 m_p c^2)
    thetaddot = (6 (u - b xdot_c) c - 3 m_p l thetadot^2 s c + 6 M g s) / (l (4 M - 3 m_p c^2))

``CartpoleParams(mass="uniform")`` selects them (``TaskConfig(pole_mass="uniform")`` in MuJoCo).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from algorithms.problem import CONTROL_TIMESTEP


@dataclass(frozen=True)
class CartpoleParams:
    """Physical constants of the paper's cartpole (SI units)."""

    cart_mass: float = 0.5  # m_c (kg)
    pole_mass: float = 0.5  # m_p (kg), a point mass at the tip
    pole_length: float = 0.2  # l (m)
    friction: float = 0.1  # b (N s/m), viscous, on the cart
    gravity: float = 9.82  # g (m/s^2)
    mass: str = "tip"  # "tip": a point mass at the tip; "uniform": a rod (the printed ODE)


PAPER_PARAMS = CartpoleParams()


def cartpole_derivative(
    state: np.ndarray, u: float, params: CartpoleParams = PAPER_PARAMS
) -> np.ndarray:
    """Time derivative of ``state`` (4,) ``[x_c, theta, xdot_c, thetadot]`` under force ``u`` (N).

    Returns ``(4,)`` ``[xdot_c, thetadot, xddot_c, thetaddot]`` (equations in the module doc).
    """
    _, theta, cart_velocity, angular_velocity = np.asarray(state, dtype=np.float64)
    m_c, m_p, l = params.cart_mass, params.pole_mass, params.pole_length
    sin_theta, cos_theta = np.sin(theta), np.cos(theta)
    if params.mass == "uniform":
        drive = float(u) - params.friction * cart_velocity
        denominator = 4.0 * (m_c + m_p) - 3.0 * m_p * cos_theta**2
        cart_acceleration = (4.0 * drive - 2.0 * m_p * l * angular_velocity**2 * sin_theta
                             + 3.0 * m_p * params.gravity * sin_theta * cos_theta) / denominator
        angular_acceleration = (6.0 * drive * cos_theta
                                - 3.0 * m_p * l * angular_velocity**2 * sin_theta * cos_theta
                                + 6.0 * (m_c + m_p) * params.gravity * sin_theta) / (
                                    l * denominator)
        return np.array([cart_velocity, angular_velocity, cart_acceleration,
                         angular_acceleration])
    effective_mass = m_c + m_p * sin_theta**2
    force = float(u) - params.friction * cart_velocity - m_p * l * sin_theta * angular_velocity**2
    cart_acceleration = (force + m_p * params.gravity * sin_theta * cos_theta) / effective_mass
    angular_acceleration = ((m_c + m_p) * params.gravity * sin_theta + force * cos_theta) / (
        l * effective_mass
    )
    return np.array([cart_velocity, angular_velocity, cart_acceleration, angular_acceleration])


def simulate_ode(
    x0: np.ndarray,
    forces: np.ndarray,
    dt: float = CONTROL_TIMESTEP,
    params: CartpoleParams = PAPER_PARAMS,
) -> np.ndarray:
    """Integrate the ODE from ``x0`` (4,) under ``forces`` (T,) held constant over each ``dt``.

    Zero-order hold, as a controller applies it. Integrated with DOP853, rtol = atol = 1e-12,
    restarted at every control interval so the discontinuity in ``u`` is resolved exactly.

    Returns ``(T + 1, 4)``: ``x0`` followed by the state after each control interval.
    """
    state = np.asarray(x0, dtype=np.float64)
    if state.shape != (4,):
        raise ValueError(f"x0 must have shape (4,), got {state.shape}")
    force_sequence = np.asarray(forces, dtype=np.float64).reshape(-1)
    trajectory = np.empty((len(force_sequence) + 1, 4))
    trajectory[0] = state
    for step, force in enumerate(force_sequence):
        solution = solve_ivp(
            lambda _t, x, u=force: cartpole_derivative(x, u, params),
            (0.0, dt),
            trajectory[step],
            method="DOP853",
            rtol=1e-12,
            atol=1e-12,
        )
        if not solution.success:
            raise RuntimeError(f"ODE integration failed at step {step}: {solution.message}")
        trajectory[step + 1] = solution.y[:, -1]
    return trajectory
