"""Peer baselines for ``flexsag bench``: VQF orientation filters as inclination sources.

VQF (D. Laidig and T. Seel, "VQF: Highly Accurate IMU Orientation Estimation with Bias
Estimation and Magnetic Disturbance Rejection", Information Fusion 2023; the ``vqf`` package)
fuses each IMU's gyro and accelerometer in 6D; the inclination is the direction of "up" in the
IMU frame rotated into the link plane, as eq (5) reads it from the accelerometer. VQF gets the
specific force with the joint-induced part removed (eqs 7-11), so the comparison is about the
fusion, not the compensation. Deflection: eq (4), then the paper's 0.1 Hz low-pass, as in the
complementary chain. ``online``: ``VQF.updateBatch`` (causal); otherwise ``offlineVQF`` (acausal).
The accelerometer-only baseline is the complementary estimator with ``tau_s=0``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation
from vqf import VQF, offlineVQF

from estimation import filters
from estimation.inclination import inclination
from estimation.interface import Estimates, FrameBatch, as_frame_batch
from estimation.kinematics import imu_specific_force, link_in_plane, unbiased_acc
from estimation.robot import RobotModel


def compensated_acc(robot: RobotModel, fb: FrameBatch) -> np.ndarray:
    """Specific force without the calibrated bias and minus its joint-induced part, in each IMU
    frame (T, n, 3) [m/s^2]."""
    return unbiased_acc(robot, fb.acc) - imu_specific_force(robot, fb.q, fb.qd, fb.qdd, gravity=False)


def up_in_imu(quat_wxyz: np.ndarray) -> np.ndarray:
    """The reference frame's z axis (up) in the IMU frame (T, 3) from VQF quaternions (T, 4)
    that rotate IMU-frame vectors into the reference frame ([w, x, y, z])."""
    return Rotation.from_quat(quat_wxyz[:, [1, 2, 3, 0]]).inv().apply([0.0, 0.0, 1.0])


def vqf_quaternions(gyro: np.ndarray, acc: np.ndarray, sample_period_s: float,
                    online: bool) -> np.ndarray:
    """6D VQF orientation (T, 4) of one IMU from gyro [rad/s] and acc [m/s^2], (T, 3) each."""
    gyro, acc = np.ascontiguousarray(gyro, float), np.ascontiguousarray(acc, float)
    if online:
        return VQF(sample_period_s).updateBatch(gyro, acc)["quat6D"]
    return offlineVQF(gyro, acc, None, sample_period_s)["quat6D"]


class VqfPeer:
    """Inclination from VQF per IMU; deflection by eq (4) and the 0.1 Hz low-pass (batch only)."""

    def __init__(self, robot: RobotModel, online: bool = True,
                 cutoff_hz: float = filters.DEFAULT_CUTOFF_HZ) -> None:
        self.robot = robot
        self.online = online
        self.cutoff_hz = cutoff_hz
        self.params = {"online": online, "cutoff_hz": cutoff_hz, "input": "compensated specific force"}

    def run(self, source) -> Estimates:
        fb = as_frame_batch(source)
        ts = float(np.median(np.diff(fb.t)))
        acc = compensated_acc(self.robot, fb)
        up = np.stack([up_in_imu(vqf_quaternions(fb.gyro[:, k], acc[:, k], ts, self.online))
                       for k in range(self.robot.n_links)], axis=1)
        f = link_in_plane(self.robot, up)
        theta = np.unwrap(inclination(f.real, f.imag), axis=0)
        dq = filters.deflection(theta, fb.q)
        static = np.stack([filters.lowpass(dq[:, k], self.cutoff_hz, ts)
                           for k in range(self.robot.n_links)], axis=1)
        return Estimates(fb.t.copy(), theta, static, None, np.ones_like(fb.valid))
