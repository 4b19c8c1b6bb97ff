import numpy as np
import pytest
from scipy.integrate import quad

from flexsag.estimation import statics
from flexsag.estimation.kinematics import (
    deflected_point_pose,
    deflected_target_position,
    equivalent_joint_offsets,
    point_position,
    rigid_frame_pose,
    target_position,
)
from flexsag.estimation.robot import JointMechanics, LinkMechanics, Mechanics, paper_rig
from flexsag.estimation.statics import (
    StaticShape,
    beam_area_m2,
    beam_displacement_m,
    beam_slope_rad,
    distal_masses_kg,
    fit_shape,
    imu_deflection,
    sag_matrix,
    static_sag,
    static_shape,
)
from flexsag.sensors.plant.mechanics import paper_mechanics
from flexsag.sensors.plant.plant import FlexiblePlant, PlantConfig

STIFF = 1e15
EI, L = 8.1e4, 1.5


def rig(EI=8e4, mu=3.0, joint_mass=(8.0, 7.0, 6.0), k=(STIFF,) * 3, payload=5.0):
    mech = Mechanics(links=tuple(LinkMechanics(EI, mu) for _ in range(3)),
                     joints=tuple(JointMechanics(m, kk) for m, kk in zip(joint_mass, k, strict=True)),
                     payload_kg=payload)
    return paper_rig(mech)


def paper_arm(payload=5.0):
    mech = paper_mechanics(payload)
    return paper_rig(mech), mech


@pytest.mark.parametrize("p, F, M, tip_w, tip_slope", [
    (0.0, -100.0, 0.0, -100.0 * L**3 / (3 * EI), -100.0 * L**2 / (2 * EI)),  # tip force
    (-30.0, 0.0, 0.0, -30.0 * L**4 / (8 * EI), -30.0 * L**3 / (6 * EI)),     # uniform load
    (0.0, 0.0, -50.0, -50.0 * L**2 / (2 * EI), -50.0 * L / EI),              # tip moment
])
def test_cantilever_closed_forms(p, F, M, tip_w, tip_slope):
    assert beam_displacement_m(EI, L, p, F, M, L) == pytest.approx(tip_w, rel=1e-12)
    assert beam_slope_rad(EI, L, p, F, M, L) == pytest.approx(tip_slope, rel=1e-12)
    assert beam_displacement_m(EI, L, p, F, M, 0.0) == 0.0 == beam_slope_rad(EI, L, p, F, M, 0.0)
    # the slope is the displacement's derivative and the area its integral (numerically)
    for x in (0.3, 0.9, 1.4):
        h = 1e-6
        w_plus, w_minus = (beam_displacement_m(EI, L, p, F, M, x + d) for d in (h, -h))
        numeric = (w_plus - w_minus) / (2 * h)
        assert beam_slope_rad(EI, L, p, F, M, x) == pytest.approx(numeric, rel=1e-6)
    area, _ = quad(lambda x: beam_displacement_m(EI, L, p, F, M, x), 0.0, L)
    assert beam_area_m2(EI, L, p, F, M) == pytest.approx(area, rel=1e-10)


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
    # the tip displacement of the whole 4.5 m cantilever, by superposition of the textbook cases
    tip = -g * (mu * 4.5**4 / 8 + sum(m * a**2 * (3 * 4.5 - a) / 6 for a, m in loads)) / EI
    shape = static_shape(robot, np.zeros(3))
    tip_point = deflected_point_pose(robot, np.zeros(3), shape, 3, np.zeros(3))[0]
    # the textbook is linear in the slope; the chain turns each next link by the tip slope exactly
    # (a 30 mrad slope: sin and cos differ from the small angle by ~1e-4 of it)
    assert tip_point[1] == pytest.approx(tip, rel=1e-4)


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
    shape = static_shape(robot, q)
    np.testing.assert_allclose(shape.joint_rad, np.array(torque) / np.array([6e4, 4e4, 2.5e4]), rtol=1e-9)
    np.testing.assert_allclose(static_sag(robot, q), np.cumsum(shape.joint_rad), rtol=1e-6)


def test_distal_masses():
    np.testing.assert_allclose(distal_masses_kg(rig()), [7 + 6 + 5 + 2 * 4.5, 6 + 5 + 4.5, 5.0])


def plant_equilibria(payload, poses=5, seed=1):
    robot, mech = paper_arm(payload)
    plant = FlexiblePlant(PlantConfig(robot=robot, mechanics=mech, realism=None), np.zeros(3),
                          np.random.default_rng(0))
    for q in np.random.default_rng(seed).uniform(-np.pi / 2, np.pi / 2, (poses, 3)):
        theta, y = plant.static_inclinations(q)
        ev = plant.arm.evaluate(y, np.zeros_like(y))
        target = ev.r[plant.arm.station_rows[-1]]
        yield robot, q, np.diff(theta - np.cumsum(q), prepend=0.0), np.array([target.real, target.imag])


@pytest.mark.parametrize("payload", [0.0, 5.0, 12.0])
def test_second_order_shape_is_the_plants_static_equilibrium(payload):
    """The plant (Ritz beams, gravity on the deformed arm) against the iterated closed form: the
    IMU deflections within 0.1 % of the sag (measured: 1e-13) and the reflector within 1 um."""
    for robot, q, plant_deflection, plant_target in plant_equilibria(payload):
        shape = static_shape(robot, q, order=2)
        deflection = imu_deflection(robot, shape)
        assert np.abs(deflection - plant_deflection).max() <= 1e-3 * np.abs(plant_deflection).max()
        target = deflected_point_pose(robot, q, shape, 3, robot.target.position_m)[0]
        assert np.abs(target[:2] - plant_target).max() < 1e-6


@pytest.mark.parametrize("payload", [0.0, 5.0, 12.0])
def test_first_order_shape_differs_from_the_plant_at_second_order(payload):
    """First order (loads on the undeformed pose) is off by the sag times itself: within the
    second-order bound, and twice as stiff an arm halves its relative error."""
    for robot, q, plant_deflection, _ in plant_equilibria(payload):
        plant_sag, first = np.cumsum(plant_deflection), static_sag(robot, q)
        second_order = np.abs(plant_sag).max() * np.abs(sag_matrix(robot)).sum(axis=1)
        assert np.all(np.abs(first - plant_sag) < second_order)
    robot, _ = paper_arm(payload)
    mech = robot.mechanics
    stiff = paper_rig(Mechanics(
        links=tuple(LinkMechanics(m.EI_N_m2 * 2, m.mass_per_length_kg_m) for m in mech.links),
        joints=tuple(JointMechanics(j.mass_kg, j.stiffness_N_m_rad * 2) for j in mech.joints),
        payload_kg=mech.payload_kg))
    q = np.radians([30.0, -60.0, -20.0])

    def relative_error(r):
        exact = imu_deflection(r, static_shape(r, q, order=2))
        return np.abs(imu_deflection(r, static_shape(r, q)) - exact).max() / np.abs(exact).max()

    assert relative_error(stiff) / relative_error(robot) == pytest.approx(0.5, abs=0.02)


def test_sag_matrix_equals_the_shape_at_first_order():
    robot, _ = paper_arm()
    q = np.random.default_rng(3).uniform(-2, 2, (50, 3))
    np.testing.assert_allclose(static_sag(robot, q),
                               np.cumsum(imu_deflection(robot, static_shape(robot, q)), axis=-1),
                               atol=1e-15)


def test_the_sag_error_is_what_the_robot_description_states():
    """No calibration: the estimators' default; a calibration (the shipped one of rig 1): its
    largest 1-sigma among the compliance scales and the payload over its mass; a description of
    the rig as it is: none; a calibration that identified no mechanics: the default."""
    from dataclasses import replace
    from pathlib import Path

    from flexsag.estimation.robot import RobotModel

    robot, _ = paper_arm()
    assert statics.sag_relative_sigma(robot, 0.1) == 0.1
    calibrated = RobotModel.from_file(Path(__file__).parents[2] / "datasets" / "calibrated-rig-1.json")
    sigma = calibrated.calibration["sigma"]
    largest = max([v for k, v in sigma.items() if k.endswith(".compliance")]
                  + [sigma["payload_kg"] / calibrated.mechanics.payload_kg])
    assert statics.sag_relative_sigma(calibrated, 0.1) == largest == sigma["link3.compliance"]
    assert statics.sag_relative_sigma(replace(robot, calibration={"source": "truth"}), 0.1) == 0.0
    imus_only = {"sigma": {"imu1.mount_rad": 1e-4}}
    assert statics.sag_relative_sigma(replace(robot, calibration=imus_only), 0.1) == 0.1


def test_zero_shape_is_rigid_kinematics_to_rounding():
    robot, _ = paper_arm()
    q = np.random.default_rng(4).uniform(-2, 2, (20, 3))
    zero = static_shape(robot, q).scaled(0.0, 0.0)
    for link in (1, 2, 3):
        point = np.array([-0.2, 0.04, 0.02]) if link < 3 else robot.target.position_m
        p, angle = deflected_point_pose(robot, q, zero, link, point)
        np.testing.assert_allclose(p, point_position(robot, q, link, point), rtol=0, atol=1e-15)
        np.testing.assert_allclose(angle, np.cumsum(q, axis=-1)[:, link - 1], atol=1e-15)


def test_point_position_is_the_integral_of_the_slope():
    """A point on link 2 from an independent numerical integration along the bent links: each
    link's section at s is displaced by the integral of its slope, the next link starts at the
    tip along the tip slope."""
    robot, _ = paper_arm()
    q = np.radians([70.0, -50.0, -30.0])
    shape = static_shape(robot, q, order=2)
    def slope(x, j):
        return shape.slope_rad(np.full(3, x))[j]

    L1, s = robot.link_lengths_m[0], robot.link_lengths_m[1] - 0.3
    phi1 = q[0] + shape.joint_rad[0]
    root2 = np.exp(1j * phi1) * (L1 + 1j * quad(slope, 0.0, L1, args=(0,), epsabs=1e-14)[0])
    phi2 = phi1 + slope(L1, 0) + q[1] + shape.joint_rad[1]
    section = root2 + np.exp(1j * phi2) * (s + 1j * quad(slope, 0.0, s, args=(1,), epsabs=1e-14)[0])
    expected = section + np.exp(1j * (phi2 + slope(s, 1))) * 0.05j  # normal offset on the section
    p, angle = deflected_point_pose(robot, q, shape, 2, np.array([-0.3, 0.05, 0.0]))
    assert p[0] == pytest.approx(expected.real, abs=1e-12)
    assert p[1] == pytest.approx(expected.imag, abs=1e-12)


def test_rigid_jacobian_matches_finite_differences():
    robot, _ = paper_arm()
    q = np.radians([60.0, -40.0, -70.0])
    _, _, jac = rigid_frame_pose(robot, q, 3, robot.target.position_m)
    h = 1e-7
    for k in range(3):
        dq = np.eye(3)[k] * h
        p_plus, a_plus, _ = rigid_frame_pose(robot, q + dq, 3, robot.target.position_m)
        p_minus, a_minus, _ = rigid_frame_pose(robot, q - dq, 3, robot.target.position_m)
        np.testing.assert_allclose(jac[:, k], np.r_[(p_plus - p_minus)[:2], a_plus - a_minus] / (2 * h),
                                   atol=1e-7)


@pytest.mark.parametrize("fit", statics.SHAPE_FITS)
def test_every_fit_reproduces_the_measured_deflection(fit):
    robot, _ = paper_arm()
    rng = np.random.default_rng(5)
    q = rng.uniform(-1.5, 1.5, (30, 3))
    model = static_shape(robot, q)
    measured = imu_deflection(robot, model) * rng.uniform(0.7, 1.3, (30, 3)) + rng.normal(0, 1e-4, (30, 3))
    np.testing.assert_allclose(imu_deflection(robot, fit_shape(robot, model, measured, fit)), measured,
                               atol=1e-15)
    # the model's own deflection leaves the model shape unchanged
    same = fit_shape(robot, model, imu_deflection(robot, model), fit)
    np.testing.assert_allclose(same.joint_rad, model.joint_rad, atol=1e-17)
    np.testing.assert_allclose(same.tip_moment_N_m, model.tip_moment_N_m, atol=1e-9)


@pytest.mark.parametrize("fit", statics.SHAPE_FITS)
def test_equivalent_joint_offsets_reproduce_the_target_pose(fit):
    robot, _ = paper_arm()
    rng = np.random.default_rng(6)
    q = rng.uniform(-1.5, 1.5, (20, 3))
    deflection = imu_deflection(robot, static_shape(robot, q, order=2)) * 1.1
    offsets = equivalent_joint_offsets(robot, q, deflection, fit)
    shape = statics.fitted_shape(robot, q, deflection, fit)
    p, angle = deflected_point_pose(robot, q, shape, 3, robot.target.position_m)
    np.testing.assert_allclose(deflected_target_position(robot, q, deflection, fit), p, atol=0)
    assert np.abs(target_position(robot, q + offsets) - p).max() < 1e-6
    assert np.abs(np.sum(q + offsets, axis=-1) - angle).max() < 1e-6


def test_two_link_offsets_match_the_position():
    mech = Mechanics(links=(LinkMechanics(8e4, 3.0),) * 2, joints=(JointMechanics(8.0, 6e4),) * 2,
                     payload_kg=4.0)
    three = paper_rig(mech := Mechanics(mech.links + (LinkMechanics(8e4, 3.0),),
                                        mech.joints + (JointMechanics(6.0, 3e4),), 4.0))
    from flexsag.estimation.robot import RobotModel, TargetMount

    robot = RobotModel(three.link_lengths_m[:2], three.imus[:2], TargetMount(2, np.array([-0.1, 0.04, 0.0])),
                       mechanics=Mechanics(mech.links[:2], mech.joints[:2], 4.0))
    q = np.radians([40.0, -70.0])
    deflection = imu_deflection(robot, static_shape(robot, q))
    offsets = equivalent_joint_offsets(robot, q, deflection)
    expected = deflected_target_position(robot, q, deflection)
    assert np.abs(target_position(robot, q + offsets) - expected).max() < 1e-6


def test_bad_input_is_a_clear_error():
    robot, _ = paper_arm()
    with pytest.raises(ValueError, match="mechanics"):
        static_shape(paper_rig(), np.zeros(3))
    with pytest.raises(ValueError, match=r"q_rad: expected shape \(\.\.\., 3\)"):
        static_shape(robot, np.zeros(2))
    with pytest.raises(ValueError, match="deflection_rad: expected shape"):
        deflected_target_position(robot, np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError, match="not finite"):
        deflected_target_position(robot, np.zeros(3), np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match="fit"):
        equivalent_joint_offsets(robot, np.zeros(3), np.zeros(3), fit="chord")
    with pytest.raises(ValueError, match="order"):
        static_shape(robot, np.zeros(3), order=3)
    assert isinstance(static_shape(robot, np.zeros(3)), StaticShape)
