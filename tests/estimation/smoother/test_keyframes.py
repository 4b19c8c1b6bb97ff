import math

import numpy as np
import pytest

from flexsag.estimation.interface import FrameBatch
from flexsag.estimation.smoother import SmootherParams
from flexsag.estimation.smoother.keyframes import Keyframer
from flexsag.estimation.specs import G0_M_S2

RATE_HZ = 2000.0


def _feed_turning_link(keyframer, seconds, omega_rad_s, theta0_rad, gyro_out=(), out_link=1):
    """Link 1 turns at ``omega_rad_s`` (its gyro and its noise-free accelerometer agree) while the
    joints rest, link 2 rests at theta0 with them; the gyro of link ``out_link`` (0-based, default
    link 2) is invalid at the frames ``gyro_out``. Returns the keyframes and the true
    inclination of link 1 at each."""
    keyframes, truth = [], []
    for j in range(int(seconds * RATE_HZ)):
        t = j / RATE_HZ
        theta = [theta0_rad + omega_rad_s * t, theta0_rad]
        fx = [G0_M_S2 * math.sin(x) for x in theta]  # eq (5): theta = atan2(f_x, f_y)
        fy = [G0_M_S2 * math.cos(x) for x in theta]
        omega = [omega_rad_s, 0.0]
        if j in gyro_out:
            omega[out_link] = math.nan
        kf = keyframer.feed(t, [True, True], omega, fx, fy, [0.0, 0.0], [theta0_rad, 0.0],
                            [0.0, 0.0], [0.0, 0.0])
        if kf is not None:
            keyframes.append(kf)
            truth.append(theta[0])
    return keyframes, np.array(truth)


def test_keyframes_follow_the_gyro_and_the_accelerometer_of_each_interval():
    params = SmootherParams(keyframe_hz=40.0)
    keyframer = Keyframer(2, params, G0_M_S2, 1.0 / RATE_HZ)
    omega = 0.2  # rad/s: 5 mrad per keyframe, the carried-back mean must not lag it
    keyframes, truth = _feed_turning_link(keyframer, 1.0, omega, 0.3, gyro_out={1010, 1011})
    t = np.array([kf.t for kf in keyframes])
    # the first frame is a keyframe of its own, then one per 1 / keyframe_hz
    assert t[0] == 0.0 and np.allclose(np.diff(t), 1.0 / 40.0)
    assert [kf.count[0] for kf in keyframes[:3]] == [1, 50, 50]
    # z is the inclination at the keyframe's end (each sample carried by the gyro), to rounding
    z = np.array([kf.z[0] for kf in keyframes])
    np.testing.assert_allclose(z, truth, rtol=0, atol=1e-12)
    np.testing.assert_allclose([kf.gyro[0] for kf in keyframes[1:]], omega / 40.0, rtol=1e-9)
    # noise-free samples: their variance is the datasheet's floor, no disturbance is tracked
    acc_var = (params.acc_vrw_m_s_sqrt_s**2 * RATE_HZ) / G0_M_S2**2
    assert all(kf.z_var[0] == pytest.approx(acc_var) for kf in keyframes)
    assert max(max(kf.disturbance) for kf in keyframes) < 1e-20
    # two frames without link 2's gyro: coasted on the encoders (at rest: no turn), counted
    coasted = [kf for kf in keyframes if kf.coast_s[1] > 0]
    assert len(coasted) == 1 and coasted[0].coast_s[1] == pytest.approx(2.0 / RATE_HZ)
    assert coasted[0].gyro[1] == 0.0 and keyframer.invalid == [0, 0]


def test_the_ringing_envelope_holds_where_the_bending_rate_passes_zero():
    """Link 1 rings at 2 Hz beyond its resting joints, its bending rate A w cos(w t): a keyframe's
    own mean square of it follows the phase (a 25 ms keyframe is an eighth of a period), nearly
    zero where the dynamic deflection peaks; the envelope over ``ringing_power_s`` stays at the
    mean square (A w)^2 / 2 over every phase."""
    params = SmootherParams(keyframe_hz=40.0)
    keyframer = Keyframer(2, params, G0_M_S2, 1.0 / RATE_HZ)
    w, amplitude = 2 * math.pi * 2.0, 0.01
    keyframes = []
    for j in range(int(7.0 * RATE_HZ)):
        t = j / RATE_HZ
        theta = [0.3 + amplitude * math.sin(w * t), 0.0]
        kf = keyframer.feed(t, [True, True], [amplitude * w * math.cos(w * t), 0.0],
                            [G0_M_S2 * math.sin(x) for x in theta], [G0_M_S2 * math.cos(x) for x in theta],
                            [0.0, 0.0], [0.3, -0.3], [0.0, 0.0], [0.0, 0.0])
        if kf is not None:
            keyframes.append(kf)
    late = [kf for kf in keyframes if kf.t >= 5.0]  # its start (the first keyframe's own) averaged out
    mean_square = (amplitude * w) ** 2 / 2
    own = np.array([kf.bending2[0] for kf in late])
    envelope = np.array([kf.ringing2[0] for kf in late])
    assert own.min() < 0.1 * mean_square and own.max() > 1.8 * mean_square
    np.testing.assert_allclose(envelope, mean_square, rtol=0.15)
    assert max(kf.ringing2[1] for kf in keyframes) == 0.0


def test_a_gyro_gap_keeps_the_link_turning_at_its_last_bending_rate():
    """Link 1 turns 0.2 rad/s beyond its resting joints (bending); its gyro is out for 4 samples:
    the keyframe's gyro integral holds the last rate, fading over ``coast_hold_s`` (20 ms), and
    is within 1 % of the true turn (the encoders alone lose the 4 samples' turn, 8 % of a
    keyframe's); the held rate and the time coasted are the keyframer's state."""
    params = SmootherParams(keyframe_hz=40.0)
    keyframer = Keyframer(2, params, G0_M_S2, 1.0 / RATE_HZ)
    omega = 0.2
    keyframes, truth = _feed_turning_link(keyframer, 1.0, omega, 0.3, gyro_out={1010, 1011, 1012, 1013},
                                          out_link=0)
    coasted = [kf for kf in keyframes if kf.coast_s[0] > 0]
    assert len(coasted) == 1 and coasted[0].coast_s[0] == pytest.approx(4.0 / RATE_HZ)
    turn = omega / 40.0
    assert abs(coasted[0].gyro[0] - turn) < 0.01 * turn
    assert abs(coasted[0].gyro[0] - turn) > 0.001 * turn  # the hold fades: not the gyro itself
    assert keyframer.held_rate[0] == pytest.approx(omega) and keyframer.coasted_s[0] == 0.0


def test_the_bending_acceleration_is_the_change_of_the_mean_bending_rate():
    """Link 1 bends at a rate growing by 0.5 rad/s^2 while the joints rest: from the third
    keyframe on (two intervals with a rate), ``bending_accel2`` is 0.25 (rad/s^2)^2; link 2
    rests, 0. NaN before, and for link 2 across a 30 ms gap in its gyro (longer than the hold:
    its interval's turn is the encoders'); a restart forgets it."""
    keyframer = Keyframer(2, SmootherParams(keyframe_hz=40.0), G0_M_S2, 1.0 / RATE_HZ)
    accel = 0.5
    keyframes = []
    for j in range(560):
        t = j / RATE_HZ
        theta = [0.3 + 0.5 * accel * t * t, 0.3]
        fx = [G0_M_S2 * math.sin(x) for x in theta]
        fy = [G0_M_S2 * math.cos(x) for x in theta]
        omega = [accel * t, math.nan if 300 <= j < 360 else 0.0]
        kf = keyframer.feed(t, [True, True], omega, fx, fy, [0.0, 0.0], [0.3, 0.0], [0.0, 0.0], [0.0, 0.0])
        if kf is not None:
            keyframes.append(kf)
    assert all(math.isnan(x) for kf in keyframes[:2] for x in kf.bending_accel2)
    # the gyro integral is a sum over samples (the rectangle rule), so to rounding of that
    np.testing.assert_allclose([kf.bending_accel2[0] for kf in keyframes[2:]], accel**2, rtol=1e-6)
    gapped = [k for k, kf in enumerate(keyframes) if math.isnan(kf.bending_accel2[1])]
    # keyframe k > 0 holds frames 50 k - 49 .. 50 k: the gap (frames 300-359) coasts keyframe 7
    # longer than the hold and keyframe 8 too (its frames to 359 are 30 ms after the last gyro
    # sample); keyframe 9 follows one without a rate; keyframe 6 ends 0.5 ms into the gap
    assert gapped == [0, 1, 7, 8, 9]
    assert all(kf.bending_accel2[1] == 0.0 for k, kf in enumerate(keyframes) if k not in gapped)
    keyframer.restart()
    assert keyframer.bending_prev is None


def test_a_jump_of_the_accelerometer_is_tracked_as_disturbance_and_a_restart_forgets_it():
    keyframer = Keyframer(2, SmootherParams(keyframe_hz=40.0), G0_M_S2, 1.0 / RATE_HZ)
    _feed_turning_link(keyframer, 0.5, 0.0, 0.3)
    theta = 0.31  # 10 mrad off the gyro's account
    kf = None
    for j in range(1000, 1101):  # two keyframes of it
        kf = keyframer.feed(j / RATE_HZ, [True, False], [0.0, 0.0],
                            [G0_M_S2 * math.sin(theta), 0.0], [G0_M_S2 * math.cos(theta), 0.0],
                            [0.0, 0.0], [0.3, 0.0], [0.0, 0.0], [0.0, 0.0]) or kf
    assert kf is not None and kf.disturbance[0] > 1e-6 and kf.z[1] is None
    assert keyframer.invalid == [0, 101]  # link 2 flagged invalid: its accelerometer not used
    keyframer.restart()
    assert keyframer.interval is None and keyframer.disturbance == [0.0, 0.0]


def _damaged(frames, seed):
    """``frames`` with IMU samples flagged invalid, NaN gyros, a zero specific force and stamps
    jittered by up to 20 us."""
    rng = np.random.default_rng(seed)
    fields = (frames.t, frames.q, frames.qd, frames.qdd, frames.gyro, frames.acc, frames.valid)
    fb = FrameBatch(*(np.array(x) for x in fields))
    fb.valid[rng.random(fb.valid.shape) < 0.01] = False
    fb.gyro[rng.integers(0, len(fb.t), 40), 1, 2] = np.nan
    fb.acc[rng.integers(0, len(fb.t), 5), 2] = 0.0
    fb.t[1:] += rng.uniform(-2e-5, 2e-5, fb.t.size - 1)
    return fb


def test_batch_keyframing_equals_feeding_the_frames_one_by_one(paper_exp):
    """``Keyframer.batch`` over 2.5 s of rest and move on damaged frames: every keyframe field to
    rounding, the invalid counts exactly, and the same open interval and disturbance tracker
    after, so that the next keyframe fed after the batch is the streaming one too."""
    from flexsag.estimation.link_signals import LinkSignals

    robot = paper_exp.robot
    fb = _damaged(paper_exp.frame_batch().slice(7000, 12021), seed=3)
    signals = LinkSignals(robot, True).batch(fb)
    columns = [fb.valid, *signals, fb.q, fb.qd, fb.qdd]
    params = SmootherParams()
    batch, stream = (Keyframer(3, params, robot.gravity_m_s2, 1.0 / RATE_HZ) for _ in range(2))
    split = 5000
    keyframes = batch.batch(fb.t[:split], *(x[:split] for x in columns))
    fed = [kf for j in range(split)
           if (kf := stream.feed(float(fb.t[j]), *(x[j].tolist() for x in columns))) is not None]
    assert len(keyframes) == len(fed) == 100
    for k, expected in enumerate(fed):
        got = keyframes.keyframe(k)
        assert got.t == expected.t and got.count == expected.count and got.q == expected.q
        assert [z is None for z in got.z] == [z is None for z in expected.z]
        for name in ("dt", "gyro", "coast_s", "z_var", "a_joint2", "bending2", "ringing2", "disturbance",
                     "bending_accel2", "speed2_dt", "speed2_max", "accel2"):
            np.testing.assert_allclose(getattr(got, name), getattr(expected, name), rtol=1e-9, atol=1e-15,
                                       err_msg=f"keyframe {k}, {name}")
        np.testing.assert_allclose([z or 0.0 for z in got.z], [z or 0.0 for z in expected.z],
                                   rtol=0, atol=1e-12)
    assert batch.invalid == stream.invalid and sum(batch.invalid) > 100
    assert batch.t_prev == stream.t_prev and batch.interval.samples == stream.interval.samples > 0
    np.testing.assert_allclose(batch.disturbance, stream.disturbance, rtol=1e-9)
    np.testing.assert_allclose(batch.ringing, stream.ringing, rtol=1e-9)
    np.testing.assert_allclose(batch.held_rate, stream.held_rate, rtol=1e-12)
    np.testing.assert_allclose(batch.coasted_s, stream.coasted_s, rtol=1e-9, atol=1e-15)
    after = [[keyframer.feed(float(fb.t[j]), *(x[j].tolist() for x in columns))
              for j in range(split, len(fb))] for keyframer in (batch, stream)]
    last = [next(kf for kf in reversed(run) if kf is not None) for run in after]
    assert last[0].t == last[1].t
    np.testing.assert_allclose(last[0].z, last[1].z, rtol=0, atol=1e-12)
    np.testing.assert_allclose(last[0].gyro, last[1].gyro, rtol=1e-9)


def test_batch_keyframing_starts_a_new_graph():
    keyframer = Keyframer(2, SmootherParams(), G0_M_S2, 1.0 / RATE_HZ)
    _feed_turning_link(keyframer, 0.01, 0.0, 0.3)
    columns = [np.ones((3, 2), bool), *[np.zeros((3, 2))] * 7]
    with pytest.raises(ValueError, match="restart"):
        keyframer.batch(np.arange(3) / RATE_HZ + 1.0, *columns)
    keyframer.restart()
    assert len(keyframer.batch(np.zeros(0), *[c[:0] for c in columns])) == 0
