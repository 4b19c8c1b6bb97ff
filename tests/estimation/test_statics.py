import numpy as np
import pytest

from estimation.robot import JointMechanics, LinkMechanics, Mechanics, paper_rig
from estimation.statics import distal_masses_kg, sag_matrix, static_sag
from sensors.plant.mechanics import paper_mechanics
from sensors.plant.plant import FlexiblePlant, PlantConfig

STIFF = 1e15


def rig(EI=8e4, mu=3.0, joint_mass=(8.0, 7.0, 6.0), k=(STIFF,) * 3, payload=5.0):
    mech = Mechanics(links=tuple(LinkMechanics(EI, mu) for _ in range(3)),
                     joints=tuple(JointMechanics(m, kk) for m, kk in zip(joint_mass, k, strict=True)),
                     payload_kg=payload)
    return paper_rig(mech)


def cantilever_slope(x, L, EI, g, mu, loads):
    """Slope of one straight cantilever of length L under uniform load mu g and point masses
    loads = [(position, mass)] (superposition of the textbook cases), clockwise negative."""
    slope = mu * (L**3 - (L - x) ** 3) / 6.0
    for a, m in loads:
        slope += m * (a * x - x**2 / 2.0) if x <= a else m * a**2 / 2.0
    return -g * slope / EI


def test_horizontal_stiff_jointed_arm_is_one_cantilever():
    robot = rig()
    g, EI, mu = robot.gravity_m_s2, 8e4, 3.0
    loads = [(1.5, 7.0), (3.0, 6.0), (4.5, 5.0)]  # motors of joints 2 and 3, the payload
    x_imu = np.cumsum(robot.link_lengths_m) + robot.imu_positions_m[:, 0]
    expected = [cantilever_slope(x, 4.5, EI, g, mu, loads) for x in x_imu]
    np.testing.assert_allclose(static_sag(robot, np.zeros(3)), expected, rtol=1e-9)


def test_joint_springs_turn_each_link_by_the_gravity_torque():
    robot = rig(EI=STIFF, k=(6e4, 4e4, 2.5e4))
    g = robot.gravity_m_s2
    q = np.radians([10.0, -30.0, 45.0])
    Q = np.cumsum(q)
    L, mu = 1.5, 3.0
    # torque about joint j of everything distal of it, from the link angles directly: the
    # three links' centres, the motors of joints 2 and 3, the payload
    ends = np.concatenate([[0.0], np.cumsum(L * np.cos(Q))])  # x of each joint and the tip
    centres = ends[:-1] + L / 2 * np.cos(Q)
    masses = [(centres[i], mu * L) for i in range(3)] + [(ends[1], 7.0), (ends[2], 6.0), (ends[3], 5.0)]
    torque = [-g * sum(m * (x - ends[j]) for i, (x, m) in enumerate(masses)
                       if (i < 3 and i >= j) or (i >= 3 and i - 3 >= j)) for j in range(3)]
    expected = np.cumsum(np.array(torque) / np.array([6e4, 4e4, 2.5e4]))
    np.testing.assert_allclose(static_sag(robot, q), expected, rtol=1e-6)


def test_distal_masses():
    np.testing.assert_allclose(distal_masses_kg(rig()), [7 + 6 + 5 + 2 * 4.5, 6 + 5 + 4.5, 5.0])


@pytest.mark.parametrize("payload", [0.0, 5.0, 12.0])
def test_matches_the_plants_static_equilibrium_to_second_order(payload):
    """The plant (Ritz beams, gravity on the deformed arm) against the first-order closed form
    at random poses: the difference is of second order, the sag [rad] times itself."""
    mech = paper_mechanics(payload)
    robot = paper_rig(mech.to_recording())
    plant = FlexiblePlant(PlantConfig(robot=robot, mechanics=mech), np.zeros(3),
                          np.random.default_rng(0))
    rng = np.random.default_rng(1)
    for q in rng.uniform(-np.pi / 2, np.pi / 2, (5, 3)):
        theta, _ = plant.static_inclinations(q)
        plant_sag = theta - np.cumsum(q)
        closed = static_sag(robot, q)
        second_order = np.abs(plant_sag).max() * np.abs(sag_matrix(robot)).sum(axis=1)
        assert np.all(np.abs(closed - plant_sag) < second_order), (closed, plant_sag)


def test_needs_mechanics():
    with pytest.raises(ValueError, match="mechanics"):
        sag_matrix(paper_rig())
