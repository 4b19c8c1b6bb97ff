"""Any arm, end to end: a 2-link and a 4-link robot file simulate, estimate, bench and run in
closed loop; their kinematics against an independent computation."""

from dataclasses import replace

import numpy as np
import pytest

from flexsag.benchmarks.runner import evaluate
from flexsag.controller.loop import LoopConfig, LoopTrace, loop_estimator, make_controller, run_loop
from flexsag.controller.motion import TrajectoryMotion
from flexsag.controller.scenarios import SCENARIOS
from flexsag.estimation.kinematics import deflected_point_pose, equivalent_joint_offsets, target_position
from flexsag.estimation.robot import RobotModel
from flexsag.estimation.statics import imu_deflection, static_shape
from flexsag.robot_cli import starting_point
from flexsag.sensors.plant.plant import PlantConfig
from flexsag.simulation import plant_config, simulate
from tests.conftest import process_pool, simulated_source


def arm(n: int) -> RobotModel:
    data = starting_point(n, length_m=1.2)
    data["mechanics"]["payload_kg"] = 3.0
    return RobotModel.from_json(data)


@pytest.mark.parametrize("n", [2, 4])
def test_kinematics_against_an_independent_chain(n):
    robot = arm(n)
    q = np.random.default_rng(n).uniform(-1.0, 1.0, n)
    angle, p = 0.0, np.zeros(2)
    for j in range(n):  # the DH chain written out: RotZ q_j, TranX l_j
        angle += q[j]
        p = p + robot.link_lengths_m[j] * np.array([np.cos(angle), np.sin(angle)])
    r = robot.target.position_m
    p = p + np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]) @ r[:2]
    np.testing.assert_allclose(target_position(robot, q)[:2], p, atol=1e-14)
    shape = static_shape(robot, q, order=2)
    offsets = equivalent_joint_offsets(robot, q, imu_deflection(robot, shape))
    sagging = deflected_point_pose(robot, q, shape, n, r)[0]
    assert np.abs(target_position(robot, q + offsets) - sagging).max() < 1e-6


@pytest.fixture(scope="module", params=[2, 4])
def arm_recording(request):
    robot = arm(request.param)
    config = PlantConfig.from_robot(robot)
    return simulate("rest", 1, payload_kg=3.0, config=config, rig=f"{request.param}-link test arm")


def test_simulate_estimate_and_bench(arm_recording):
    n = arm_recording.robot.n_links
    assert arm_recording.robot.n_links == len(arm_recording.imus) == n
    calibrated = arm_recording.with_robot(arm_recording.true_robot())  # a perfect calibration
    for name in ("complementary", "kalman", "smoother"):
        row, _ = evaluate(calibrated, name)
        deflection = np.degrees(row["deflection_rms_rad"]["settled"]) * 1e3
        reflector = row["reflector"]
        assert deflection.shape == (n,) and np.all(deflection < 60.0), (name, deflection)
        # the shape model places the reflector better than the rigid arm and the paper's model
        assert reflector["shape_settled_rms_m"] < 0.5 * reflector["rigid_settled_rms_m"], name
        assert reflector["shape_floor_settled_rms_m"] < reflector["paper_floor_settled_rms_m"]


def settled_tracker_error_m(n: int, compensate: bool) -> float:
    """RMS tracker error after 8 s of the n-link arm at rest, 10 s in closed loop (kalman)."""
    robot = arm(n)
    moves = SCENARIOS["rest"].moves(1, n)
    config = replace(plant_config("rest", 3.0, PlantConfig.from_robot(robot)), realism=None)
    source = simulated_source(config, moves, 2)
    trace = LoopTrace()
    estimator = loop_estimator("kalman", source.robot)
    run_loop(source, estimator, TrajectoryMotion(moves), LoopConfig(10.0), trace=trace,
             controller=make_controller(source.robot, estimator, compensate=compensate))
    t = np.array(trace.tracker_t_s)
    desired = target_position(robot, moves(t)[0])
    error = np.linalg.norm(np.array(trace.tracker_m) - desired, axis=1)[t > 8.0]
    return float(np.sqrt(np.mean(error**2)))


@pytest.mark.parametrize("n", [2, 4])
def test_closed_loop_reduces_the_settled_error(n):
    """Without and with compensation (both runs at once, one per core)."""
    with process_pool() as pool:
        without, with_ = pool.map(settled_tracker_error_m, (n, n), (False, True))
    assert without > 1e-3  # the arm sags a millimetre or more
    assert with_ < 0.2 * without, (without, with_)
