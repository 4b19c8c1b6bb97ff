"""Peer baselines: VQF as an inclination source, and the accelerometer-only complementary."""


import numpy as np

import estimation
from benchmarks.peers import VqfPeer, compensated_acc, up_in_imu
from estimation.inclination import inclination
from estimation.kinematics import link_angles, link_in_plane
from sensors.recording import load
from tests.conftest import DATASETS


def test_up_in_imu_known_rotations():
    identity = np.array([[1.0, 0.0, 0.0, 0.0]])
    np.testing.assert_allclose(up_in_imu(identity), [[0.0, 0.0, 1.0]], atol=1e-15)
    # IMU rotated +90 deg about the reference x axis: its y axis points up
    half = np.sqrt(0.5)
    np.testing.assert_allclose(up_in_imu(np.array([[half, half, 0.0, 0.0]])), [[0.0, 1.0, 0.0]],
                               atol=1e-15)


def test_vqf_inclination_follows_rigid_links():
    rec = load(DATASETS / "rigid-sim-1s")  # exact rigid data: the inclination is q1 + .. + qi
    fb = rec.frame_batch()
    for online in (True, False):
        est = VqfPeer(rec.robot, online=online).run(fb)
        error = np.degrees(np.abs(est.inclination - link_angles(fb.q)))
        assert error[fb.t > 0.5].max() < 0.05, online  # VQF's own convergence at the start
        assert np.abs(np.degrees(est.deflection[fb.t > 4.0])).max() < 0.05


def test_accelerometer_only_is_eq5_of_the_compensated_force():
    rec = load(DATASETS / "rigid-sim-1s-noisy")
    fb = rec.frame_batch()
    est = estimation.create("complementary", rec.robot, tau_s=0.0).run(fb)
    f = link_in_plane(rec.robot, compensated_acc(rec.robot, fb))
    theta = np.unwrap(inclination(f.real, f.imag), axis=0)
    np.testing.assert_allclose(est.inclination, theta, atol=1e-12)
