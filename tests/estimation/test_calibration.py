import json
import math
import shutil
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flexsag.controller.scenarios import CALIBRATION_TOUR_DEG
from flexsag.estimation.calibration import (
    CalibrationError,
    CalibrationParams,
    calibrate,
    gyro_covariance,
    kabsch,
    mechanics_vector,
    physical_mechanics,
    scaled_mechanics,
)
from flexsag.estimation.interface import FrameBatch
from flexsag.estimation.robot import RobotModel
from flexsag.estimation.specs import STIM300
from flexsag.sensors.recording import RecordingError, load
from tests.estimation.synthetic import (
    TRUE_BIAS,
    TRUE_C,
    TRUE_GYRO_BIAS,
    TRUE_MOUNT,
    nominal_robot,
    synthetic_tour,
    true_inclinations,
    true_link_R_imu,
)

WIDE = CalibrationParams(prior_widening=1e5)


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
    first_rest = true_inclinations(robot, np.radians(CALIBRATION_TOUR_DEG[:1]))[0]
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
    from flexsag.estimation.calibration import Rest, rest_weights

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

    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Rotation.random(random_state=1).as_matrix(), [5.0, 1.0, 3.0]
    p = rng.normal(size=(10, 3))
    np.testing.assert_allclose(kabsch(p, p @ T[:3, :3].T + T[:3, 3]), T, atol=1e-12)


def test_scaled_mechanics_round_trip():
    m = nominal_robot().mechanics
    c = mechanics_vector(m)
    assert scaled_mechanics(m, c) == m


def test_a_payload_the_data_put_below_zero_is_written_as_zero():
    """An arm without payload whose links are lighter than the robot file says: the data ask for
    less load than none, the Gaussian prior lets the payload's estimate go below zero; the robot
    file carries zero (a negative payload is refused on load) and the report says so."""
    robot = nominal_robot(payload_kg=0.0)
    m = robot.mechanics
    lighter = replace(robot, mechanics=replace(m, links=tuple(
        replace(link, mass_per_length_kg_m=0.8 * link.mass_per_length_kg_m) for link in m.links)))
    frames = synthetic_tour(lighter, CALIBRATION_TOUR_DEG[:4], c=np.r_[np.ones(6), 0.0])
    cal = calibrate([frames], [robot], ["light"])
    assert cal.values["payload_kg"] < -cal.sigma["payload_kg"]
    assert cal.robot.mechanics.payload_kg == 0.0
    assert cal.robot.calibration["payload_kg_estimate"] == cal.values["payload_kg"]
    assert "below zero" in cal.report()
    assert RobotModel.from_json(cal.robot.to_json()).mechanics.payload_kg == 0.0


def test_a_compliance_the_data_put_at_or_below_zero_is_a_clear_error():
    with pytest.raises(CalibrationError, match="link2.compliance at or below zero"):
        physical_mechanics(np.r_[1.0, -0.2, 1.0, 1.0, 1.0, 1.0, 5.0], 3)
    np.testing.assert_array_equal(physical_mechanics(np.r_[np.ones(6), -0.1], 3), np.r_[np.ones(6), 0.0])


def test_the_ringing_of_a_rest_is_its_largest_swing_in_the_gyro_angle():
    from flexsag.estimation.calibration import Rest, rest_ringing

    params = CalibrationParams()
    t = np.arange(0.0, 8.0, 1e-3)
    angle = np.zeros((t.size, 3))
    angle[:, 1] = 1e-6 * t + np.radians(0.5) * np.sin(2 * np.pi * 2.1 * t)  # a gyro bias, a swing
    amplitude, hz = rest_ringing(t, angle, params)
    assert amplitude == pytest.approx(np.radians(0.5), rel=0.15) and hz == pytest.approx(2.1, abs=0.13)

    def rest(swing_rad):
        return Rest(0, 0.0, 8.0, 4.0, np.zeros(3), np.zeros((3, 2)), 1.0, np.zeros(3), ringing_rad=swing_rad)
    bound = 2 * np.sqrt(params.rest_floor_m_s2 / 9.81)  # g a^2 / 4 = the rest floor
    assert rest(1.1 * bound).rings(params, 9.81) and not rest(0.9 * bound).rings(params, 9.81)
