import dataclasses
import math

import gtsam
import numpy as np
import pytest

from flexsag.benchmarks import metrics
from flexsag.estimation.smoother import (
    ACC_BIAS,
    BIAS,
    DEFLECTION,
    THETA,
    FactorGraphSmoother,
    SmootherParams,
    SmootherState,
    key,
)


@pytest.fixture(scope="module")
def segment(paper_exp):
    """4 s of rest and the start of the 5 s move of paper-exp-5s."""
    return paper_exp.frame_batch().slice(0, 14000)


def test_fixed_lag_far_end_equals_batch_solution(paper_exp, segment):
    """Online over 6 s (lag 2 s): the oldest keyframe still in the window against the batch
    Levenberg-Marquardt solution of the same keyframes. Huber off: with it the online weights
    stay those at insertion while the batch iterates them."""
    params = SmootherParams(lag_s=2.0, huber_k=0.0)
    online = FactorGraphSmoother(paper_exp.robot, params)
    frames = segment.slice(0, 12000)
    for frame in frames:
        online.update(frame)
    batch = FactorGraphSmoother(paper_exp.robot, params)
    keyframes = batch.keyframes(frames)
    graph, values = batch.graph_builder.batch_graph(keyframes)
    solution = gtsam.LevenbergMarquardtOptimizer(graph, values).optimize()
    window = online.window()
    oldest = min(window)
    assert window[oldest] == keyframes.t[oldest] and keyframes.t[-1] - keyframes.t[oldest] > 1.9
    assert max(window) == len(keyframes) - 1
    estimate = online.window_estimate(oldest)
    for i in range(3):
        for kind in (THETA, BIAS, DEFLECTION, ACC_BIAS):
            assert estimate[i, kind] == pytest.approx(solution.atDouble(key(oldest, i, kind, 3)),
                                                      abs=1e-6), (i, kind)
    with pytest.raises(KeyError, match="not in the fixed-lag window"):
        online.window_estimate(oldest - 1)


def test_restart_from_saved_state_continues_identically(paper_exp, segment):
    frames = list(segment.slice(0, 9000))
    first = FactorGraphSmoother(paper_exp.robot)
    for frame in frames[:6007]:
        first.update(frame)
    saved = first.state
    assert isinstance(saved, SmootherState) and isinstance(saved.graph, str)
    second = FactorGraphSmoother(paper_exp.robot)
    second.state = saved
    for frame in frames[6007:]:
        a, b = first.update(frame), second.update(frame)
        np.testing.assert_allclose(b.deflection, a.deflection, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.inclination, a.inclination, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.deflection_std, a.deflection_std, rtol=0, atol=1e-12)
    with pytest.raises(TypeError):
        second.state = object()


def test_gyro_bias_recovered_within_10_percent_in_20_s_of_rest(paper_exp):
    """Online, a fresh smoother on the 20 s of rest after the move; the simulated STIM300's own
    bias cancels in the difference of two runs."""
    fb = paper_exp.frame_batch()
    rest = np.flatnonzero(metrics.windows(fb.t, fb.qd).motion)[-1] + 1
    sub = fb.slice(rest, int(np.searchsorted(fb.t, fb.t[rest] + 20.0)))
    axial = paper_exp.robot.link_R_imus[:, 2, :]

    def bias_after(injected_rad_s):
        est = FactorGraphSmoother(paper_exp.robot)
        for frame in dataclasses.replace(sub, gyro=sub.gyro + injected_rad_s[None, :, None] * axial[None]):
            est.update(frame)
        return est.diagnostics["gyro_bias_rad_s"]

    injected = np.radians([30.0, -15.0, 24.0]) / 3600.0
    recovered = (bias_after(injected) - bias_after(np.zeros(3))) / injected
    assert np.all(np.abs(recovered - 1.0) < 0.10), recovered


def test_batch_run_outputs(paper_exp_calibrated):
    """On the calibrated arm (the turn-on biases of rig 1 alone leave 31/55/25 mdeg)."""
    rec = paper_exp_calibrated
    out = FactorGraphSmoother(rec.robot).run(rec)
    fb = rec.frame_batch()
    assert out.deflection.shape == (len(fb), 3) and np.isfinite(out.deflection).all()
    assert np.all(out.deflection_std > 0)
    truth = metrics.at_times(fb.t, rec.truth.t_s, rec.truth.static_deflection_rad)
    settled = metrics.windows(fb.t, fb.qd).settled
    assert np.all(metrics.rms(out.deflection - truth, settled) < np.radians(0.02))


def test_invalid_and_nan_samples_never_give_nan(paper_exp, segment):
    fb = segment.slice(0, 3000)
    valid, acc, gyro = fb.valid.copy(), fb.acc.copy(), fb.gyro.copy()
    valid[500:900, 1] = False
    acc[1200:1300, 2] = np.nan
    gyro[1500:1550, 0] = np.inf
    damaged = dataclasses.replace(fb, valid=valid, acc=acc, gyro=gyro)
    est = FactorGraphSmoother(paper_exp.robot)
    online = [est.update(frame) for frame in damaged]
    assert all(np.isfinite(e.deflection).all() and np.isfinite(e.inclination).all() for e in online)
    batch = FactorGraphSmoother(paper_exp.robot).run(damaged)
    assert np.isfinite(batch.deflection).all() and np.isfinite(batch.deflection_std).all()
    # the accelerometer samples not used are counted: 400 flagged on link 2, 100 NaN on link 3
    np.testing.assert_array_equal(est.diagnostics["invalid_samples"], [0, 400, 100])
    # a frame that does not advance time is counted and answered with the last estimate, invalid
    stale = est.update(list(fb.slice(0, 1))[0])
    assert est.diagnostics["rejected_frames"] == 1 and not stale.valid.any()
    np.testing.assert_array_equal(stale.deflection, online[-1].deflection)
    np.testing.assert_array_equal(stale.inclination, online[-1].inclination)
    fresh = FactorGraphSmoother(paper_exp.robot)
    nothing = fresh.update(dataclasses.replace(list(fb.slice(0, 1))[0], t=math.nan))
    assert fresh.diagnostics["rejected_frames"] == 1 and not nothing.valid.any()
    assert np.all(nothing.deflection == 0.0) and np.all(np.isinf(nothing.deflection_std))


@pytest.mark.accuracy
def test_a_ringing_arm_does_not_pull_the_batch_solution_off(ringing_twin):
    """fast-joint3 on rig 122, the arm known: its chain and accelerometer factors weigh the
    ringing by its envelope (``Keyframer.track_ringing``), so the settled deflection stays within
    0.1 deg and 3 of its 1-sigma on every link. Weighed by each keyframe's own bending rate (zero
    where the dynamic deflection peaks) the solve fitted the chain to those peaks, took a gyro
    bias of -122 deg/h, and ended 0.64 deg off at 0.028 deg 1-sigma (23 sigma)."""
    out = FactorGraphSmoother(ringing_twin.robot).run(ringing_twin)
    fb = ringing_twin.frame_batch()
    settled = metrics.windows(fb.t, fb.qd).settled
    truth = metrics.at_times(out.t, ringing_twin.truth.t_s, ringing_twin.truth.static_deflection_rad)
    error = (out.deflection - truth)[settled]
    assert np.degrees(np.abs(error).max()) < 0.1, np.degrees(np.abs(error).max(axis=0))
    assert np.abs(error / out.deflection_std[settled]).max() < 3.0


def test_params_are_checked():
    with pytest.raises(ValueError, match="keyframe_hz"):
        SmootherParams(keyframe_hz=0.0)
    with pytest.raises(ValueError, match="lag_s"):
        SmootherParams(lag_s=-1.0)
