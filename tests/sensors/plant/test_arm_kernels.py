"""The compiled kinematics and mass matrix against their definitions, by finite differences of
the row positions and the gravitational potential, on the paper's three-link arm."""

import numpy as np
import pytest

from estimation.robot import paper_rig
from sensors.plant.arm import FlexibleArm
from sensors.plant.mechanics import paper_mechanics
from sensors.plant.plant import robot_stations

H = 1e-6  # central-difference step [rad, m]: truncation ~h^2, rounding ~1e-16 / h


@pytest.fixture(scope="module")
def arm():
    robot = paper_rig()
    return FlexibleArm(paper_mechanics(), robot.link_lengths_m, robot.gravity_m_s2, robot_stations(robot))


def some_state(arm, seed):
    """Joint angles over the workspace and deflection amplitudes of a few millimetres."""
    rng = np.random.default_rng(seed)
    y = np.concatenate([rng.uniform(-np.pi, np.pi, arm.n), rng.normal(0.0, 3e-3, arm.ny - arm.n)])
    ydot = np.concatenate([rng.normal(0.0, 1.0, arm.n), rng.normal(0.0, 0.05, arm.ny - arm.n)])
    return y, ydot


def central(f, y, direction):
    return (f(y + H * direction) - f(y - H * direction)) / (2 * H)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_jacobians_are_the_derivatives_of_positions_and_inclinations(arm, seed):
    y, ydot = some_state(arm, seed)
    ev = arm.evaluate(y, ydot)
    for j in range(arm.ny):
        unit = np.eye(arm.ny)[j]
        np.testing.assert_allclose(ev.J[:, j], central(lambda u: arm.evaluate(u, ydot).r, y, unit),
                                   atol=1e-8, err_msg=f"dr/dy{j}")
        np.testing.assert_allclose(ev.dtheta[:, j], central(lambda u: arm.evaluate(u, ydot).theta, y, unit),
                                   atol=1e-8, err_msg=f"dtheta/dy{j}")


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_acc0_is_the_acceleration_of_a_motion_without_coordinate_acceleration(arm, seed):
    """Along y(t) = y + ydot t, d^2 r / dt^2 = J * 0 + acc0."""
    y, ydot = some_state(arm, seed)
    ev = arm.evaluate(y, ydot)
    h = 1e-4
    r = [arm.evaluate(y + k * h * ydot, ydot).r for k in (-1, 0, 1)]
    second = (r[0] - 2 * r[1] + r[2]) / h**2
    np.testing.assert_allclose(ev.acc0, second, atol=1e-6 * np.abs(ev.acc0).max())


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_mass_matrix_and_gravity_force_follow_from_the_row_points(arm, seed):
    """M = sum m Re(J^H J), symmetric positive definite; at rest Q = -dV/dy with V = g sum m Im r."""
    y, _ = some_state(arm, seed)
    ev = arm.evaluate(y, np.zeros_like(y))
    M, Q = arm.arm_terms(ev)
    m = arm.masses
    np.testing.assert_allclose(M, ((np.conj(ev.J).T * m) @ ev.J).real, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(M, M.T)
    assert np.linalg.eigvalsh(M).min() > 0

    def potential(u):
        return arm.gravity_m_s2 * m @ arm.evaluate(u, np.zeros_like(u)).r.imag

    dV = np.array([central(potential, y, np.eye(arm.ny)[j]) for j in range(arm.ny)])
    np.testing.assert_allclose(Q, -dV, atol=1e-6 * np.abs(Q).max())
