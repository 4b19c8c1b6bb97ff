"""Calibration from ordinary motion: the stream's rests, the solve after each, and the smoother
that runs on it (issue 14, item 4)."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flexsag.controller.scenarios import CALIBRATION_TOUR_DEG
from flexsag.estimation import create
from flexsag.estimation.calibration import CalibrationParams, Rest, calibrate_rests, find_rests
from flexsag.estimation.interface import FrameBatch
from flexsag.estimation.online_calibration import OnlineCalibration, RestCollector, prune
from flexsag.sensors.recording import load
from tests.conftest import DATASETS
from tests.estimation.synthetic import TRUE_BIAS, TRUE_MOUNT, nominal_robot, synthetic_tour, true_inclinations

POSES_DEG = CALIBRATION_TOUR_DEG[:6]
SMOOTHER = {"keyframe_hz": 10.0}
"""Smoother settings of these tests: fewer keyframes than the default 40 Hz, for speed."""


@pytest.fixture(scope="module")
def robot():
    return nominal_robot()


@pytest.fixture(scope="module")
def tour(robot):
    return synthetic_tour(robot, POSES_DEG, rest_s=6.0, move_s=3.0)


def damaged(frames: FrameBatch, seed: int) -> FrameBatch:
    """The frames with 2 % of the IMU samples NaN or flagged invalid, a rest held for 25 s."""
    rng = np.random.default_rng(seed)
    gyro, acc, valid = frames.gyro.copy(), frames.acc.copy(), frames.valid.copy()
    hit = rng.random(valid.shape) < 0.02
    gyro[hit & (rng.random(valid.shape) < 0.5)] = np.nan
    acc[hit & (rng.random(valid.shape) < 0.5)] = np.nan
    valid[hit & (rng.random(valid.shape) < 0.5)] = False
    held = np.flatnonzero(frames.t < 25.0)  # stretch the first rest: beyond max_rest_s
    t = np.r_[frames.t[held], frames.t + 25.0]
    pick = np.r_[np.zeros(held.size, int), np.arange(len(frames))]
    return FrameBatch(t, frames.q[pick], frames.qd[pick], frames.qdd[pick], gyro[pick], acc[pick],
                      valid[pick])


def test_a_stream_finds_the_rests_the_whole_recording_has(robot, tour):
    frames = damaged(tour, 1)
    batch = find_rests(frames, robot)
    collector = RestCollector(robot, chunk=37)
    for k in range(len(frames)):
        collector.add(frames.frame(k))
    collector.flush()
    assert len(batch) == len(POSES_DEG) and len(collector.rests) == len(batch)
    assert batch[0].t1_s - batch[0].t0_s == pytest.approx(10.0 - 1.5, abs=0.02)  # max_rest_s
    for a, b in zip(batch, collector.rests, strict=True):
        for name in ("t0_s", "t1_s", "t_mean_s", "q_rad", "f_link_m_s2", "effective_s", "gyro_angle_rad"):
            np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=1e-12, atol=1e-12,
                                       err_msg=name)
        assert np.all(np.isfinite(a.f_link_m_s2)) and np.all(np.isfinite(a.gyro_angle_rad))


def test_the_solve_after_each_rest_says_after_how_many_moves_a_value_is_determined(robot, tour):
    online = OnlineCalibration(robot)
    for k in range(len(tour)):
        online.add(tour.frame(k))
    online.finish()
    report = online.report()
    assert report["rests"] == len(POSES_DEG) and report["moves"] == len(POSES_DEG) - 1
    assert report["solves"] == len(POSES_DEG) - 1
    after = report["determined_after_moves"]
    for i in range(3):  # the biases and mounts of every IMU are determined within these moves
        for name in ("acc_bias_x_m_s2", "acc_bias_y_m_s2", "mount_rad"):
            assert after[f"imu{i + 1}.{name}"] is not None, (i, name, after)
        for name, true in (("mount_rad", TRUE_MOUNT[i]), ("acc_bias_x_m_s2", TRUE_BIAS[i, 0]),
                           ("acc_bias_y_m_s2", TRUE_BIAS[i, 1])):
            key = f"imu{i + 1}.{name}"
            assert abs(online.latest.values[key] - true) < 3 * online.latest.sigma[key], key
    # a value is determined once only: later solves never move it to an earlier move count
    assert all(1 <= m <= report["moves"] for m in after.values() if m is not None)
    # rests where links 1 and 2 keep their inclination (joint 3 moves) determine neither bias
    # nor mount of their IMUs, and the report says so
    alike = OnlineCalibration(robot)
    frames = synthetic_tour(robot, [POSES_DEG[0], np.add(POSES_DEG[0], (0.0, 0.0, 30.0))])
    for k in range(len(frames)):
        alike.add(frames.frame(k))
    alike.finish()
    assert alike.report()["moves"] == 1
    assert all(alike.report()["determined_after_moves"][f"imu{i}.mount_rad"] is None for i in (1, 2))


def test_a_background_solve_gives_what_the_callers_solve_gives(robot):
    frames = synthetic_tour(robot, POSES_DEG[:3])
    results = []
    for background in (False, True):
        online = OnlineCalibration(robot, background=background)
        for k in range(len(frames)):
            online.add(frames.frame(k))
        results.append(online.finish())
        online.close()
    assert results[1].values == pytest.approx(results[0].values, rel=1e-12, abs=1e-15)
    assert results[1].undetermined == results[0].undetermined


def static_deflection(robot, poses_deg):
    """The true static deflection dq (rests, n) of the synthetic arm at its rests [rad]."""
    poses = np.radians(poses_deg)
    theta = true_inclinations(robot, poses)
    return np.diff(theta, axis=1, prepend=0.0) - poses


def last_rest_error(smoother, frames, truth, stream: bool) -> np.ndarray:
    """RMS static-deflection error over the stream's last 2 s (inside its last rest) [rad]."""
    if stream:
        deflection = np.array([smoother.update(frames.frame(k)).deflection for k in range(len(frames))])
    else:
        deflection = smoother.run(frames).deflection
    last = frames.t > frames.t[-1] - 2.0
    return np.sqrt(np.mean((deflection[last] - truth) ** 2, axis=0))


@pytest.fixture(scope="module")
def exact_robot(robot, tour):
    """The exact calibration of the synthetic arm (noise-free data, priors widened away)."""
    return calibrate_rests(robot, find_rests(tour, robot), CalibrationParams(prior_widening=1e5)).robot


@pytest.fixture(scope="module")
def exact(robot, tour, exact_robot):
    """The smoother's error in the last rest on the exact calibration, streamed: what the
    online calibration is to reach [rad]."""
    truth = static_deflection(robot, POSES_DEG)[-1]
    return last_rest_error(create("smoother", exact_robot, **SMOOTHER), tour, truth, stream=True)


def test_the_smoother_calibrates_itself_from_ordinary_motion(robot, tour, exact):
    truth = static_deflection(robot, POSES_DEG)[-1]
    errors = {}
    for online in (False, True):
        smoother = create("smoother", robot, online_calibration=online, online_background=False, **SMOOTHER)
        errors[online] = last_rest_error(smoother, tour, truth, stream=True)
        report = smoother.diagnostics.get("calibration")
    # nominal: the mounts (0.15-0.3 deg) and biases are read as deflection
    assert np.all(errors[False] > np.radians(0.15)), np.degrees(errors[False])
    # online: a twentieth of that, as far as the exact calibration takes this smoother on a
    # stream without dynamics (its absolute accuracy: benchmarks/scripts/online_calibration.py)
    assert np.all(errors[True] < 0.05 * errors[False]), np.degrees([errors[True], errors[False]])
    assert np.all(errors[True] < 0.05 * errors[False].min() + exact), np.degrees([errors[True], exact])
    # in a stream the last rest is still open at its end: its own solve has not come yet; the
    # newest solution waits for a rest it was not solved on, the one before is in use
    assert report["moves"] == len(POSES_DEG) - 2
    assert report["state"] == "adopted" and report["in_use_after_moves"] == len(POSES_DEG) - 3


def test_batch_runs_on_the_whole_recordings_calibration_and_a_calibrated_robot_is_left_alone(
        robot, tour, exact_robot):
    truth = static_deflection(robot, POSES_DEG)[-1]
    smoother = create("smoother", robot, **SMOOTHER)
    error = last_rest_error(smoother, tour, truth, stream=False)
    calibration = smoother.diagnostics["calibration"]
    assert calibration["moves"] == len(POSES_DEG) - 1  # the last solution has no rest to confirm it
    assert calibration["state"] == "adopted" and calibration["in_use_after_moves"] == len(POSES_DEG) - 2
    assert np.all(error < np.radians(0.15)), np.degrees(error)  # nominal: 0.2-0.5 deg
    exact_batch = last_rest_error(create("smoother", exact_robot, **SMOOTHER), tour, truth, stream=False)
    assert np.all(error < exact_batch + np.radians(3e-3)), np.degrees([error, exact_batch])
    calibrated = replace(robot, calibration={"nominal": robot.to_json()})
    assert "calibration" not in create("smoother", calibrated).diagnostics


def test_state_round_trips_with_the_online_calibration(robot):
    frames = synthetic_tour(robot, POSES_DEG[:3], rest_s=6.0, move_s=3.0)
    cut = int(np.searchsorted(frames.t, 20.0))  # inside the third rest, after the first solve
    a = create("smoother", robot, online_background=False, **SMOOTHER)
    for k in range(cut):
        a.update(frames.frame(k))
    b = create("smoother", robot, online_background=False, **SMOOTHER)
    b.state = a.state
    for k in range(cut, len(frames)):
        ea, eb = a.update(frames.frame(k)), b.update(frames.frame(k))
        # the window's graph is saved linearised (as in test_smoother): equal to rounding
        np.testing.assert_allclose(eb.deflection, ea.deflection, rtol=0, atol=1e-12)
    assert a.diagnostics["calibration"] == b.diagnostics["calibration"]


def test_a_stream_after_a_batch_run_keeps_calibrating_on_its_own_gyro_origin(robot, tour):
    cut = int(np.searchsorted(tour.t, 26.0))  # in the move after the third rest
    smoother = create("smoother", robot, online_background=False, **SMOOTHER)
    smoother.run(tour.slice(0, cut))
    assert smoother.diagnostics["calibration"]["rests"] == 3
    for k in range(cut, len(tour)):
        smoother.update(tour.frame(k))
    report = smoother.diagnostics["calibration"]
    assert report["rests"] == 5 and report["in_use_after_moves"] == 3
    for i in range(3):  # the rests of the stream join those of the batch, not its gyro angles
        key = f"imu{i + 1}.mount_rad"
        assert abs(report["values"][key] - TRUE_MOUNT[i]) < 3 * report["sigma"][key], key


def test_a_solve_that_fails_is_counted_and_the_stream_goes_on(robot, tour, monkeypatch):
    import flexsag.estimation.online_calibration as online_module

    def failing(*args):
        raise RuntimeError("static_shape: second-order iteration did not converge")

    monkeypatch.setattr(online_module, "calibrate_rests", failing)
    smoother = create("smoother", robot, online_background=False, **SMOOTHER)
    estimates = [smoother.update(tour.frame(k)) for k in range(len(tour))]
    report = smoother.diagnostics["calibration"]
    assert report["failed_solves"] == report["moves"] > 0 and report["solves"] == 0
    assert report["in_use_after_moves"] is None  # the nominal robot, still estimating
    assert np.all(np.isfinite([e.deflection for e in estimates]))


def test_a_frame_of_another_arm_reaches_no_online_calibration(robot, tour):
    """A 4-link frame is refused before the online calibration takes it: the rests of the
    frames after it are collected as before (it had waited in the collector's buffer, and the
    next chunk of good frames failed to stack)."""
    foreign = tour.frame(100)
    foreign = replace(foreign, **{f: np.concatenate([getattr(foreign, f), getattr(foreign, f)[-1:]])
                                  for f in ("q", "qd", "qdd", "gyro", "acc", "valid")})
    clean = create("smoother", robot, online_background=False, **SMOOTHER)
    fed = create("smoother", robot, online_background=False, **SMOOTHER)
    stop = int(np.searchsorted(tour.t, 20.0))  # three rests
    for k in range(stop):
        if k == 100:
            with pytest.raises(ValueError, match="frame: 4 joints for a 3-link estimator"):
                fed.update(foreign)
        a, b = clean.update(tour.frame(k)), fed.update(tour.frame(k))
        np.testing.assert_allclose(b.deflection, a.deflection, rtol=0, atol=1e-12)  # GTSAM's rounding
    report, clean_report = fed.diagnostics["calibration"], clean.diagnostics["calibration"]
    for count in ("rests", "in_use_after_moves"):
        assert report[count] == clean_report[count], count
    for key, value in clean_report["values"].items():
        assert report["values"][key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
    assert clean_report["rests"] >= 2


def knocked(frames: FrameBatch, robot, link: int, t_s: float, angle_rad: float) -> FrameBatch:
    """The frames with IMU ``link`` (0-based) turned by a further ``angle_rad`` about its joint
    axis from ``t_s`` on (an IMU knocked in a move: the gyro does not see the turn)."""
    R = robot.link_R_imus[link]
    turn = R.T @ Rotation.from_rotvec([0.0, 0.0, -angle_rad]).as_matrix() @ R
    after = frames.t >= t_s
    acc, gyro = frames.acc.copy(), frames.gyro.copy()
    acc[after, link] = acc[after, link] @ turn.T
    gyro[after, link] = gyro[after, link] @ turn.T
    return replace(frames, acc=acc, gyro=gyro)


def test_a_rest_that_contradicts_the_solution_in_use_withdraws_it(robot):
    poses = CALIBRATION_TOUR_DEG[:8]
    frames = synthetic_tour(robot, poses, rest_s=6.0, move_s=3.0)
    knock_s = 4 * 9.0 - 1.0  # in the move before the fifth rest
    online = OnlineCalibration(robot)
    for k in range(len(frames)):
        online.add(knocked(frames, robot, 1, knock_s, np.radians(1.0)).frame(k))
        if frames.t[k] == knock_s:  # before the knock: confirmed and in use
            assert online.state == "adopted" and online.latest is not None
            mount_before = online.latest.values["imu2.mount_rad"]
    online.finish()
    report = online.report()
    assert report["withdrawn"] == 1, report["reason"]
    # the solves started again from the contradicting rest: the later rests confirm a solution
    # of the knocked arm, its second mount 1 deg on
    assert report["state"] == "adopted" and online.latest_moves >= 5
    assert abs(mount_before - TRUE_MOUNT[1]) < 1e-3
    assert online.latest.values["imu2.mount_rad"] - mount_before == pytest.approx(np.radians(1.0), abs=0.05)


def test_the_withdrawal_says_which_rest_and_imu_contradicted(robot):
    frames = synthetic_tour(robot, CALIBRATION_TOUR_DEG[:5], rest_s=6.0, move_s=3.0)
    online = OnlineCalibration(robot)
    rests = find_rests(knocked(frames, robot, 2, 3 * 9.0 - 1.0, np.radians(0.5)), robot)
    online.add_rests(rests[:4])  # the fourth rest is the first after the knock
    assert online.state == "withdrawn" and online.latest is None
    assert "IMU 3" in online.reason and "t = 28.5" in online.reason, online.reason


def test_a_single_move_between_two_rests_is_not_used_and_the_report_says_why():
    """The shipped paper-exp-5s (one move between two rests, a realistic rig): its solution has
    no rest it was not solved on, so the smoother runs on the description it was given."""
    recording = load(DATASETS / "paper-exp-5s")
    fb = recording.frame_batch()
    on = create("smoother", recording.robot, keyframe_hz=10.0)
    estimates = on.run(fb)
    report = on.diagnostics["calibration"]
    assert report["rests"] == 2 and report["solves"] == 1
    assert report["state"] == "waiting" and not report["in_use"] and report["in_use_after_moves"] is None
    assert "waits for a rest it was not solved on" in report["reason"]
    off = create("smoother", recording.robot, keyframe_hz=10.0, online_calibration=False).run(fb)
    np.testing.assert_array_equal(estimates.deflection, off.deflection)


def test_a_rest_where_the_arm_still_rings_is_left_out():
    """The shipped fast-joint3: the rest after the fast move still swings by about 1.3 deg."""
    recording = load(DATASETS / "fast-joint3")
    smoother = create("smoother", recording.robot, keyframe_hz=10.0)
    smoother.run(recording.frame_batch())
    report = smoother.diagnostics["calibration"]
    assert report["rests"] == 2 and report["ringing_rests"] == 1 and report["solves"] == 0
    assert "still rang there" in report["reason"] and not report["in_use"]


def test_the_solves_use_at_most_max_rests_rests(robot, tour):
    online = OnlineCalibration(robot, CalibrationParams(max_rests=4))
    for k in range(len(tour)):
        online.add(tour.frame(k))
    online.finish()
    report = online.report()
    assert report["rests"] == len(POSES_DEG) and report["rests_in_solve"] == 4
    assert report["state"] == "adopted" and len(online.latest.rests) == 4
    assert online.latest.rests[-1].t0_s == online.collector.rests[-2].t0_s  # the newest stays


def test_prune_drops_the_older_of_the_two_nearest_poses():
    def rest(t0, q_deg):
        return Rest(0, t0, t0 + 5.0, t0 + 2.5, np.radians(q_deg), np.zeros((3, 2)), 1.0, np.zeros(3))
    rests = [rest(0, (0, 0, 0)), rest(10, (30, 0, 0)), rest(20, (31, 0, 0)), rest(30, (60, 0, 0))]
    assert [r.t0_s for r in prune(rests, 3)] == [0, 20, 30]
    assert [r.t0_s for r in prune(rests, 2)] == [0, 30]
    assert prune(rests, 8) == rests
