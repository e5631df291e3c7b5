"""The MuJoCo cartpole against the paper's values and against the reference ODE (real MuJoCo)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from harness.simulation.cartpole_ode import (
    PAPER_PARAMS,
    CartpoleParams,
    cartpole_derivative,
    simulate_ode,
)
from harness.simulation.env import CartpolePhysics, TaskConfig, make_env

HANGING = np.array([0.0, math.pi, 0.0, 0.0])
NEAR_UPRIGHT = np.array([0.05, 0.1, -0.2, 0.3])
STEPS = 60
FORCE_SEEDS = (0, 1, 2, 3, 4)


def random_forces(seed: int) -> np.ndarray:
    """``(60,)`` forces uniform in [-10, 10] N, a new one every control step."""
    return np.random.default_rng(seed).uniform(-10.0, 10.0, STEPS)


def mujoco_trajectory(x0: np.ndarray, forces: np.ndarray, **overrides) -> np.ndarray:
    """``(T + 1, 4)`` latent states through the dm_control environment (10 RK4 sub-steps)."""
    env = make_env(noise_factor=0.0, seed=0, episode_steps=len(forces), **overrides)
    env.reset()
    env.physics.set_latent_state(x0)
    states = [env.physics.latent_state()]
    for force in forces:
        env.step(np.array([force]))
        states.append(env.physics.latent_state())
    return np.array(states)


def physics_trajectory(x0: np.ndarray, forces: np.ndarray, sub_steps: int) -> np.ndarray:
    """``(T + 1, 4)`` latent states with the physics timestep set to ``(1/30) / sub_steps``."""
    physics = CartpolePhysics.from_config(TaskConfig())
    physics.model.opt.timestep = 1.0 / (30.0 * sub_steps)  # exactly the MJCF's 1/300 for 10
    physics.set_latent_state(x0)
    states = [physics.latent_state()]
    for force in forces:
        physics.set_control(np.array([force]))
        physics.step(sub_steps)
        states.append(physics.latent_state())
    return np.array(states)


@pytest.mark.parametrize("seed", FORCE_SEEDS)
def test_mujoco_matches_ode_from_hanging(seed: int) -> None:
    # The remaining error is RK4's truncation at h = 1/300 s (see the convergence test below);
    # the random forces swing the pole at up to ~15 rad/s, where it is largest.
    forces = random_forces(seed)
    error = np.abs(mujoco_trajectory(HANGING, forces) - simulate_ode(HANGING, forces))
    assert error.max() < 1e-5, f"max state error {error.max():.3e}"


@pytest.mark.parametrize("seed", FORCE_SEEDS)
def test_mujoco_matches_ode_near_upright(seed: int) -> None:
    # Upright is unstable: small deviations grow like exp(t sqrt((m_c + m_p) g / (m_c l)))
    # = exp(14 t / s) while the pole is up, so the ~1e-9 local RK4 error is amplified by orders
    # of magnitude before the pole falls. Over 100 force seeds the worst error was 5.3e-3 and
    # the median 4e-5; 1e-2 holds with margin and still catches any modelling error (a wrong
    # mass, length, sign or friction gives errors of order 0.1 to 1 here).
    forces = random_forces(seed)
    error = np.abs(mujoco_trajectory(NEAR_UPRIGHT, forces) - simulate_ode(NEAR_UPRIGHT, forces))
    assert error.max() < 1e-2, f"max state error {error.max():.3e}"


@pytest.mark.parametrize("seed", FORCE_SEEDS[:3])
def test_mujoco_error_is_fourth_order_integrator_truncation(seed: int) -> None:
    # Halving the RK4 step divides the error by ~16 only when MuJoCo integrates the same ODE;
    # any mismatch in the model (e.g. a rod inertia of 1e-10 kg m^2) leaves a floor and the
    # ratio drops towards 1.
    forces = random_forces(seed)
    reference = simulate_ode(HANGING, forces)
    error_10 = np.abs(physics_trajectory(HANGING, forces, 10) - reference).max()
    error_20 = np.abs(physics_trajectory(HANGING, forces, 20) - reference).max()
    assert error_10 / error_20 > 8.0, f"errors {error_10:.3e} (h) vs {error_20:.3e} (h/2)"


def test_physics_and_environment_steps_agree() -> None:
    forces = random_forces(7)
    np.testing.assert_array_equal(
        mujoco_trajectory(HANGING, forces), physics_trajectory(HANGING, forces, 10)
    )


def test_ode_conserves_energy_without_friction_and_force() -> None:
    params = CartpoleParams(friction=0.0)
    m_c, m_p, l, g = params.cart_mass, params.pole_mass, params.pole_length, params.gravity

    def energy(state: np.ndarray) -> float:
        _, theta, cart_velocity, angular_velocity = state
        kinetic = 0.5 * (m_c + m_p) * cart_velocity**2 + 0.5 * m_p * l**2 * angular_velocity**2
        kinetic -= m_p * l * math.cos(theta) * cart_velocity * angular_velocity
        return kinetic + m_p * g * l * math.cos(theta)

    trajectory = simulate_ode(np.array([0.1, 2.0, 0.5, 3.0]), np.zeros(STEPS), params=params)
    energies = np.array([energy(state) for state in trajectory])
    np.testing.assert_allclose(energies, energies[0], rtol=0, atol=1e-9)
    # Momentum along the rail, (m_c + m_p) xdot_c - m_p l cos(theta) thetadot, is conserved too.
    theta, cart_velocity, angular_velocity = trajectory[:, 1], trajectory[:, 2], trajectory[:, 3]
    momentum = (m_c + m_p) * cart_velocity - m_p * l * np.cos(theta) * angular_velocity
    np.testing.assert_allclose(momentum, momentum[0], rtol=0, atol=1e-9)


def test_ode_upright_is_unstable_and_hanging_is_stable() -> None:
    push = np.array([0.0, 1e-3, 0.0, 0.0])
    upright_acceleration = cartpole_derivative(push, 0.0)[3]
    hanging_acceleration = cartpole_derivative(HANGING + push, 0.0)[3]
    assert upright_acceleration > 0.0 > hanging_acceleration
    expected = (PAPER_PARAMS.cart_mass + PAPER_PARAMS.pole_mass) * PAPER_PARAMS.gravity * 1e-3
    expected /= PAPER_PARAMS.pole_length * PAPER_PARAMS.cart_mass
    assert upright_acceleration == pytest.approx(expected, rel=1e-5)


def test_tip_site_is_at_the_paper_formula() -> None:
    physics = CartpolePhysics.from_config(TaskConfig())
    rng = np.random.default_rng(3)
    for _ in range(100):
        state = rng.uniform([-2.0, -2 * math.pi, -3.0, -10.0], [2.0, 2 * math.pi, 3.0, 10.0])
        physics.set_latent_state(state)
        x_c, theta = state[0], state[1]
        expected = np.array([x_c - 0.2 * math.sin(theta), 0.2 * math.cos(theta)])
        np.testing.assert_allclose(physics.tip_position(), expected, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(physics.latent_state(), state)


def test_pole_length_override_moves_the_tip_mass() -> None:
    env = make_env(pole_length=0.3)
    env.reset()
    state = np.array([0.4, 0.7, 0.0, 0.0])
    env.physics.set_latent_state(state)
    expected = np.array([0.4 - 0.3 * math.sin(0.7), 0.3 * math.cos(0.7)])
    np.testing.assert_allclose(env.physics.tip_position(), expected, rtol=0, atol=1e-12)
    pole = env.physics.model.body("pole")
    np.testing.assert_allclose(pole.ipos, [0.0, 0.0, 0.3])
    forces = random_forces(5)
    env.step(np.array([forces[0]]))
    params = CartpoleParams(pole_length=0.3)
    np.testing.assert_allclose(
        env.physics.latent_state(), simulate_ode(state, forces[:1], params=params)[1], atol=1e-8
    )


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_force_is_clipped_at_10_newtons(sign: float) -> None:
    commanded = sign * np.full(STEPS, 50.0)
    clipped = mujoco_trajectory(HANGING, commanded)
    np.testing.assert_array_equal(clipped, mujoco_trajectory(HANGING, sign * np.full(STEPS, 10.0)))
    assert not np.allclose(clipped, mujoco_trajectory(HANGING, sign * np.full(STEPS, 9.0)))
    env = make_env(noise_factor=0.0)
    env.reset()
    env.step(np.array([sign * 50.0]))
    np.testing.assert_array_equal(env.physics.applied_force(), [sign * 10.0])
    np.testing.assert_array_equal(env.physics.data.actuator_force, [sign * 10.0])
    env.step(sign * 4.5)
    np.testing.assert_array_equal(env.physics.applied_force(), [sign * 4.5])


def test_force_limit_override_changes_the_clipping() -> None:
    env = make_env(force_limit=5.0)
    env.reset()
    env.step(np.array([7.0]))
    np.testing.assert_array_equal(env.physics.applied_force(), [5.0])
    np.testing.assert_array_equal(env.action_spec().maximum, [5.0])


def test_compiled_model_has_the_paper_values() -> None:
    env = make_env()
    model = env.physics.model
    cart, pole = model.body("cart"), model.body("pole")
    slider, hinge = model.joint("slider"), model.joint("hinge")
    assert cart.mass[0] == 0.5
    assert pole.mass[0] == 0.5
    np.testing.assert_array_equal(pole.ipos, [0.0, 0.0, 0.2])  # point mass at the tip, l = 0.2
    assert pole.inertia.max() < 1e-9 * 0.5 * 0.2**2  # rod inertia negligible vs m_p l^2
    np.testing.assert_array_equal(model.site("tip").pos, [0.0, 0.0, 0.2])
    assert slider.type[0] == mujoco.mjtJoint.mjJNT_SLIDE
    assert hinge.type[0] == mujoco.mjtJoint.mjJNT_HINGE
    assert (slider.qposadr[0], hinge.qposadr[0]) == (0, 1)  # latent_state relies on this order
    assert slider.limited[0] == 0 and hinge.limited[0] == 0
    np.testing.assert_array_equal(slider.axis, [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(hinge.axis, [0.0, -1.0, 0.0])  # theta = 0 up, tip at -l sin
    np.testing.assert_array_equal(model.dof_damping, [0.1, 0.0])
    np.testing.assert_array_equal(model.dof_armature, [0.0, 0.0])
    np.testing.assert_array_equal(model.opt.gravity, [0.0, 0.0, -9.82])
    assert model.opt.timestep == 1.0 / 300.0
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert env.control_timestep() == pytest.approx(1.0 / 30.0, abs=1e-15)
    assert round(env.control_timestep() / model.opt.timestep) == 10
    assert model.nu == 1 and model.actuator_trnid[0, 0] == slider.id
    np.testing.assert_array_equal(model.actuator_gear[0], [1.0, 0, 0, 0, 0, 0])
    assert model.actuator_ctrllimited[0] == 1
    np.testing.assert_array_equal(model.actuator_ctrlrange[0], [-10.0, 10.0])
    assert model.camera("fixed").id >= 0


@pytest.mark.parametrize("seed", FORCE_SEEDS[:3])
def test_the_uniform_pole_matches_the_papers_printed_equations(seed: int) -> None:
    """``pole_mass="uniform"`` is the rod the paper's printed ODE describes; the default point
    mass is not (the two differ by order 1 within the episode)."""
    forces = random_forces(seed)
    states = mujoco_trajectory(HANGING, forces, pole_mass="uniform")
    rod = simulate_ode(HANGING, forces, params=CartpoleParams(mass="uniform"))
    assert np.abs(states - rod).max() < 1e-5
    assert np.abs(simulate_ode(HANGING, forces) - rod).max() > 0.1
    with pytest.raises(ValueError, match="pole_mass"):
        TaskConfig(pole_mass="heavy")

