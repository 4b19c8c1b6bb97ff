import json
import math
import shutil

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from controller.scenarios import CALIBRATION_TOUR_DEG
from estimation.calibration import (
    CalibrationError,
    CalibrationParams,
    RestModel,
    calibrate,
    gyro_covariance,
    kabsch,
    mechanics_vector,
    scaled_mechanics,
)
from estimation.interface import FrameBatch
from estimation.robot import paper_rig
from sensors.plant.mechanics import paper_mechanics
from sensors.recording import RecordingError, load
from sensors.specs import STIM300

RATE_HZ = 100.0
TRUE_C = np.array([1.2, 0.85, 1.1, 0.9, 1.25, 1.05, 6.0])  # compliance scales, payload kg
TRUE_BIAS = np.array([[3e-3, -2e-3], [-4e-3, 1e-3], [2.5e-3, 3.5e-3]])  # nominal link frames
TRUE_MOUNT = np.radians([0.2, -0.3, 0.15])
TRUE_GYRO_BIAS = np.radians([4.0, -3.0, 2.0]) / 3600.0


def nominal_robot(payload_kg=5.0):
    return paper_rig(paper_mechanics(payload_kg).to_recording())


def synthetic_tour(robot, poses_deg, rest_s=8.0, move_s=4.0, c=TRUE_C):
    """Noise-free frames of rests at ``poses_deg`` joined by moves, for the arm of ``robot``'s
    mechanics scaled by ``c``, with TRUE_BIAS, TRUE_MOUNT and TRUE_GYRO_BIAS: the accelerometer
    reads eq (5)'s specific force at the static shape's inclinations, and the gyro integrates
    (trapezoid) to each move's change of inclination exactly."""
    poses = np.radians(poses_deg)
    theta = RestModel(robot, poses).evaluate(c)[0]
    h = 1.0 / RATE_HZ
    t, q, qd, omega, incl = [], [], [], [], []
    now = 0.0
    for r, pose in enumerate(poses):
        k = int(round(rest_s * RATE_HZ))
        t += [now + h * j for j in range(k)]
        q += [pose] * k
        qd += [np.zeros(3)] * k
        omega += [np.zeros(3)] * k
        incl += [theta[r]] * k
        now += k * h
        if r + 1 < len(poses):
            k = int(round(move_s * RATE_HZ))
            s = (np.arange(k) + 1) / (k + 1)
            t += [now + h * j for j in range(k)]
            q += list(pose + np.outer(s, poses[r + 1] - pose))
            qd += [(poses[r + 1] - pose) / move_s] * k
            omega += [(theta[r + 1] - theta[r]) / (h * k)] * k
            incl += list(theta[r] + np.outer(s, theta[r + 1] - theta[r]))
            now += k * h
    t, q, qd, omega, incl = map(np.array, (t, q, qd, omega, incl))
    g, zeros = robot.gravity_m_s2, np.zeros_like(incl)
    f = np.stack([g * np.sin(incl), g * np.cos(incl), zeros], axis=-1)  # link frame at the IMU
    gyro_link = np.stack([zeros, zeros, omega + TRUE_GYRO_BIAS], axis=-1)
    imu_R_link = np.transpose(true_link_R_imu(robot), (0, 2, 1))
    bias_imu = np.einsum("kji,kj->ki", robot.link_R_imus, np.c_[TRUE_BIAS, np.zeros(3)])
    acc = np.einsum("kij,tkj->tki", imu_R_link, f) + bias_imu
    gyro = np.einsum("kij,tkj->tki", imu_R_link, gyro_link)
    return FrameBatch(t, q, qd, np.zeros_like(q), gyro, acc, np.ones(q.shape, bool))


WIDE = CalibrationParams(prior_widening=1e5)


def true_link_R_imu(robot):
    """The IMUs as mounted: each turned by TRUE_MOUNT about its joint axis (link z)."""
    return np.stack([Rotation.from_rotvec([0.0, 0.0, d]).as_matrix() @ R
                     for d, R in zip(TRUE_MOUNT, robot.link_R_imus, strict=True)])


def test_noise_free_tour_recovers_biases_mounts_and_mechanics():
    robot = nominal_robot()
    frames = synthetic_tour(robot, CALIBRATION_TOUR_DEG)
    cal = calibrate([frames], [robot], ["tour"], params=WIDE)
    v = cal.values
    for i in range(3):
        assert v[f"imu{i + 1}.acc_bias_x_m_s2"] == pytest.approx(TRUE_BIAS[i, 0], abs=1e-6 * 3.7e-3)
        assert v[f"imu{i + 1}.acc_bias_y_m_s2"] == pytest.approx(TRUE_BIAS[i, 1], abs=1e-6 * 3.7e-3)
        assert v[f"imu{i + 1}.mount_rad"] == pytest.approx(TRUE_MOUNT[i], abs=1e-6 * 3.5e-3)
        assert v[f"imu{i + 1}.gyro_bias_rad_s"] == pytest.approx(TRUE_GYRO_BIAS[i], abs=1e-6 * 1.9e-5)
    got = np.array([v[f"link{i}.compliance"] for i in (1, 2, 3)]
                   + [v[f"joint{i}.compliance"] for i in (1, 2, 3)]
                   + [v["payload_kg"]])
    np.testing.assert_allclose(got, TRUE_C, rtol=1e-6)
    assert cal.residuals["by_type"]["accelerometer"]["rms_whitened"] < 1e-3
    # the calibrated robot file carries them: its rotations are the true mounts, and mapping a
    # reading less its bias through them gives the link-frame specific force
    np.testing.assert_allclose(cal.robot.link_R_imus, true_link_R_imu(robot), atol=1e-8)
    f_link = np.einsum("kij,kj->ki", cal.robot.link_R_imus, frames.acc[0] - cal.robot.acc_biases_m_s2)
    incl = np.arctan2(f_link[:, 0], f_link[:, 1])
    first_rest = RestModel(robot, np.radians(CALIBRATION_TOUR_DEG[:1])).evaluate(TRUE_C)[0][0]
    np.testing.assert_allclose(incl, first_rest, atol=1e-9)
    np.testing.assert_allclose(cal.robot.mechanics.links[0].EI_N_m2,
                               robot.mechanics.links[0].EI_N_m2 / TRUE_C[0], rtol=1e-6)


def test_a_single_rest_leaves_bias_and_mount_undetermined_a_tour_determines_them():
    robot = nominal_robot()
    single = calibrate([synthetic_tour(robot, CALIBRATION_TOUR_DEG[:1], rest_s=20.0)], [robot], ["one rest"])
    for i in (1, 2, 3):
        assert f"imu{i}.mount_rad" in single.undetermined
        assert {f"imu{i}.acc_bias_x_m_s2", f"imu{i}.acc_bias_y_m_s2"} & set(single.undetermined)
    assert single.weak_combinations
    tour = calibrate([synthetic_tour(robot, CALIBRATION_TOUR_DEG)], [robot], ["tour"])
    instability = STIM300.acc_bias_instability_m_s2 / 0.617  # what no averaging removes
    for i in (1, 2, 3):
        for name in ("mount_rad", "acc_bias_x_m_s2", "acc_bias_y_m_s2"):
            assert f"imu{i}.{name}" not in tour.undetermined
        assert tour.sigma[f"imu{i}.mount_rad"] < 0.1 * tour.prior_sigma[f"imu{i}.mount_rad"]
        assert tour.sigma[f"imu{i}.acc_bias_x_m_s2"] < 1.5 * instability


def test_a_nominal_payload_fifty_percent_off_is_corrected():
    truth = np.r_[np.ones(6), 5.0]
    nominal = nominal_robot(payload_kg=7.5)
    frames = synthetic_tour(nominal_robot(), CALIBRATION_TOUR_DEG, c=truth)
    cal = calibrate([frames], [nominal], ["tour"])
    assert cal.values["payload_kg"] == pytest.approx(5.0, abs=3 * cal.sigma["payload_kg"])
    assert cal.sigma["payload_kg"] < 0.5
    assert "payload_kg" not in cal.undetermined


def test_recordings_of_different_arms_or_without_rests_are_rejected():
    robot = nominal_robot()
    frames = synthetic_tour(robot, CALIBRATION_TOUR_DEG[:3])
    with pytest.raises(CalibrationError, match="different arms"):
        calibrate([frames, frames], [robot, nominal_robot(payload_kg=8.0)], ["a", "b"])
    moving = FrameBatch(frames.t, frames.q, np.full(frames.q.shape, 0.1), frames.qdd, frames.gyro,
                        frames.acc, frames.valid)
    with pytest.raises(CalibrationError, match="no rest"):
        calibrate([moving], [robot], ["moving"])
    with pytest.raises(CalibrationError, match="no tracker"):
        calibrate([frames], [robot], ["a"], trackers=[None])


def test_a_tracker_in_an_unknown_frame_is_rejected(tmp_path, paper_exp):
    folder = tmp_path / "rec"
    shutil.copytree(paper_exp.path, folder)
    meta = json.loads((folder / "recording.json").read_text())
    meta["tracker"]["frame"] = "world"
    (folder / "recording.json").write_text(json.dumps(meta))
    with pytest.raises(RecordingError, match="tracker.frame is 'world'"):
        load(folder)


def test_gyro_covariance_is_that_of_weighted_window_means_of_a_wiener_process():
    from estimation.calibration import Rest, rest_weights

    rng = np.random.default_rng(3)
    rests = [Rest(0, a, a + 2.0, a + 1.0, np.zeros(3), np.zeros((3, 2)), 1, np.zeros(3))
             for a in (0.5, 4.0, 9.0)]
    h = 0.01
    t = np.arange(0, 11.0, h)
    walks = np.cumsum(rng.normal(0, math.sqrt(h), (4000, t.size)), axis=1)
    means = np.stack([walks @ rest_weights(t, r.t0_s, r.t1_s) for r in rests], axis=1)
    empirical = np.cov(np.diff(means, axis=1).T)
    np.testing.assert_allclose(gyro_covariance(rests, 1.0), empirical, rtol=0.1, atol=0.03)


def test_kabsch_recovers_a_rigid_transform():
    rng = np.random.default_rng(0)
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Rotation.random(random_state=1).as_matrix(), [5.0, 1.0, 3.0]
    p = rng.normal(size=(10, 3))
    np.testing.assert_allclose(kabsch(p, p @ T[:3, :3].T + T[:3, 3]), T, atol=1e-12)


def test_scaled_mechanics_round_trip():
    m = nominal_robot().mechanics
    c = mechanics_vector(m)
    assert scaled_mechanics(m, c) == m
