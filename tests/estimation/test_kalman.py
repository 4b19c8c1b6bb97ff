import dataclasses

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter, rts_smoother

from flexsag import estimation
from flexsag.benchmarks import metrics
from flexsag.benchmarks.scripts.honest_sigma import rest_windows, settled_normalised_errors
from flexsag.estimation import statics
from flexsag.estimation.interface import Estimates
from flexsag.estimation.kalman import (
    KalmanEstimator,
    KalmanParams,
    KalmanState,
    rts_random_walk,
)
from flexsag.estimation.specs import G0_M_S2
from flexsag.sensors.faults import imu_outage
from flexsag.sensors.recording import load
from tests.conftest import DATASETS, once_per_session
from tests.estimation.test_complementary import damaged

FLEXIBLE = ["paper-exp-5s", "paper-sim-1s", "paper-sim-1s-payload-10kg", "joint3-2s",
            "fast-joint3", "random-slow"]


def test_run_equals_streaming_on_damaged_frames(paper_exp):
    fb = damaged(paper_exp.frame_batch().slice(0, 12000))
    batch = KalmanEstimator(paper_exp.robot).run(fb)
    est = KalmanEstimator(paper_exp.robot)
    stream = Estimates.stack([est.update(f) for f in fb])
    for field in ("inclination", "deflection", "deflection_std"):
        np.testing.assert_allclose(getattr(batch, field), getattr(stream, field), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(batch.valid, stream.valid)
    assert np.isfinite(batch.deflection).all() and np.isfinite(batch.deflection_std).all()
    assert est.diagnostics["invalid_samples"].sum() > 0


def test_state_round_trip_continues_identically(paper_exp):
    fb = paper_exp.frame_batch().slice(0, 8000)
    whole = KalmanEstimator(paper_exp.robot).run(fb)
    first = KalmanEstimator(paper_exp.robot)
    first.run(fb.slice(0, 4321))
    second = KalmanEstimator(paper_exp.robot)
    second.state = first.state
    rest = second.run(fb.slice(4321, len(fb)))
    np.testing.assert_array_equal(rest.deflection, whole.deflection[4321:])
    np.testing.assert_array_equal(rest.deflection_std, whole.deflection_std[4321:])
    with pytest.raises(ValueError, match="state.coef"):
        second.state = dataclasses.replace(first.state, coef=np.zeros((2, 6)))
    with pytest.raises(TypeError):
        second.state = object()
    assert isinstance(first.state, KalmanState)


def test_gyro_bias_recovered_within_10_percent_in_20_s_of_rest(paper_exp):
    """A fresh estimator on the 20 s of rest after the 5 s move (ringing included); the bias the
    simulated STIM300 already has cancels in the difference of two runs."""
    fb = paper_exp.frame_batch()
    rest = np.flatnonzero(metrics.windows(fb.t, fb.qd).motion)[-1] + 1
    sub = fb.slice(rest, int(np.searchsorted(fb.t, fb.t[rest] + 20.0)))
    axial = paper_exp.robot.link_R_imus[:, 2, :]  # the in-plane rate's axis in each IMU frame

    def bias_after(injected_rad_s):
        est = KalmanEstimator(paper_exp.robot)
        est.run(dataclasses.replace(sub, gyro=sub.gyro + injected_rad_s[None, :, None] * axial[None]))
        return est.diagnostics["gyro_bias_rad_s"]

    injected = np.radians([30.0, -15.0, 24.0]) / 3600.0
    recovered = (bias_after(injected) - bias_after(np.zeros(3))) / injected
    assert np.all(np.abs(recovered - 1.0) < 0.10), recovered


def test_accelerometer_burst_moves_settled_estimate_less_than_3_sigma(paper_exp):
    fb = paper_exp.frame_batch()
    k0, k1 = np.searchsorted(fb.t, [22.0, 22.2])
    acc = fb.acc.copy()
    acc[k0:k1] += 5.0 * G0_M_S2 * np.array([0.6, 0.0, 0.8])
    reference = KalmanEstimator(paper_exp.robot)
    base = reference.run(fb)
    est = KalmanEstimator(paper_exp.robot)
    hit = est.run(dataclasses.replace(fb, acc=acc))
    moved = np.abs(hit.deflection[k0:] - base.deflection[k0:]).max(axis=0)
    assert np.all(moved < 3.0 * base.deflection_std[k0]), moved / base.deflection_std[k0]
    # the first burst sample is gated; the measured disturbance then takes the weight of the rest
    burst = k1 - k0
    counted = est.diagnostics["gated_samples"] + est.diagnostics["downweighted_samples"]
    added = counted - reference.diagnostics["gated_samples"] - reference.diagnostics["downweighted_samples"]
    assert np.all(est.diagnostics["gated_samples"] > 0)
    assert np.all(added >= burst), (added, burst)


def test_invalid_frames_never_give_nan_and_are_counted(paper_exp):
    fb = paper_exp.frame_batch().slice(0, 6000)
    valid, acc = fb.valid.copy(), fb.acc.copy()
    valid[1000:1400, 1] = False
    acc[2000:2100, 2] = np.nan
    est = KalmanEstimator(paper_exp.robot)
    out = est.run(dataclasses.replace(fb, valid=valid, acc=acc))
    assert np.isfinite(out.deflection).all() and np.isfinite(out.deflection_std).all()
    assert not out.valid[1000:1400, 1].any() and not out.valid[2000:2100, 2].any()
    np.testing.assert_array_equal(est.diagnostics["invalid_samples"], [0, 400, 100])
    stale = est.update(list(fb.slice(len(fb) - 1, len(fb)))[0])
    assert est.diagnostics["rejected_frames"] == 1 and not stale.valid.any()


def test_params_are_checked():
    with pytest.raises(ValueError, match="static_block_s"):
        KalmanParams(static_block_s=0.0)
    with pytest.raises(ValueError, match="gate_probability"):
        KalmanParams(gate_probability=1.0)
    with pytest.raises(ValueError, match="colored_time_s"):
        KalmanParams(colored_time_s=-1.0)


def test_rts_random_walk_equals_filterpy_rts_smoother():
    """The static stage's backward pass against filterpy's (no control input in this model)."""
    rng = np.random.default_rng(3)
    m, steps = 4, 60
    kf = KalmanFilter(dim_x=m, dim_z=1)
    kf.x, kf.P, kf.F, kf.R = np.zeros((m, 1)), np.eye(m) * 0.1, np.eye(m), np.array([[0.01]])
    means, covs, predicted, Fs, Qs = [], [], [], [], []
    for _ in range(steps):
        kf.Q = np.eye(m) * rng.uniform(1e-5, 1e-3)
        kf.predict()
        predicted.append(kf.P.copy())
        kf.H = rng.normal(size=(1, m))
        kf.update(np.array([[rng.normal()]]))
        means.append(kf.x.ravel().copy())
        covs.append(kf.P.copy())
        Fs.append(np.eye(m))
        Qs.append(kf.Q.copy())
    # filterpy's smoother takes Q_{k+1} for the step k -> k+1
    ours_x, ours_P = rts_random_walk(np.array(means), np.array(covs), np.array(predicted))
    ref_x, ref_P, _, _ = rts_smoother(np.array(means)[..., None], np.array(covs), np.array(Fs),
                                      np.array(Qs[1:] + [Qs[-1]]))
    np.testing.assert_allclose(ours_x, ref_x[..., 0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ours_P, ref_P, rtol=1e-9, atol=1e-14)


def test_smoothing_lowers_the_error_and_its_sigma(paper_exp_unbiased):
    """On the bias-free twin of paper-exp-5s: with the accelerometer bias in, the backward pass
    carries the later rest's bias floor back to the earlier poses, and which of the two is
    lower on a link is the bias's projection, not the smoother's doing (issue 4's note)."""
    rec = paper_exp_unbiased
    fb = rec.frame_batch()
    truth = metrics.at_times(fb.t, rec.truth.t_s, rec.truth.static_deflection_rad)
    forward = KalmanEstimator(rec.robot).run(fb)
    smoothed = KalmanEstimator(rec.robot).run(fb, smooth=True)
    before = fb.t < 9.0  # rest before and during the move: the smoother knows the later rest
    rms = lambda e: np.sqrt(np.mean((e.deflection[before] - truth[before]) ** 2, axis=0))  # noqa: E731
    assert np.all(rms(smoothed) < rms(forward)), (rms(smoothed), rms(forward))
    # (forward holds var S over a block, the smoother evaluates it per frame.) Settled, both have
    # absorbed the bias at the pose; before, the forward 1-sigma is the actual error's of an
    # estimate that has not yet absorbed all of it (``kalman_frames.error_update``, 0.3-3 % and at
    # the first window a third below the smoothed one, which the later poses' bias enters)
    settled = metrics.windows(fb.t, fb.qd).settled
    assert np.all(smoothed.deflection_std[settled] <= forward.deflection_std[settled] * (1 + 1e-3))
    np.testing.assert_array_equal(smoothed.inclination, forward.inclination)


def test_without_mechanics_the_estimator_learns_the_sag_at_rest(paper_exp):
    robot = dataclasses.replace(paper_exp.robot, mechanics=None)
    fb = paper_exp.frame_batch().slice(0, 9000)  # 4.5 s of rest
    out = KalmanEstimator(robot).run(fb)
    truth = metrics.at_times(fb.t, paper_exp.truth.t_s, paper_exp.truth.static_deflection_rad)
    error = np.abs(out.deflection[-1] - truth[-1])
    assert np.all(error < 3.0 * out.deflection_std[-1]) and np.all(error < np.radians(0.1))


@pytest.mark.accuracy
@pytest.mark.parametrize("name", FLEXIBLE)
def test_motion_error_lower_than_complementary_on_every_link(name, tmp_path_factory):
    """On each flexible recording's accelerometer-bias-free twin (``bias_floor.unbiased_twin``),
    where the ordering measures the estimators: on the shipped recordings the turn-on biases,
    which no estimator can tell from sag at one pose, decide it link by link (the complementary
    chain, started from the running mean, came below the Kalman filter on one link of
    paper-exp-5s and joint3-2s)."""
    from flexsag.benchmarks.scripts.bias_floor import unbiased_twin

    rec = once_per_session(tmp_path_factory, f"unbiased-{name}", lambda: unbiased_twin(name).known_arm())
    fb = rec.frame_batch()
    win = metrics.windows(fb.t, fb.qd)
    errors = {}
    for estimator in ("kalman", "complementary"):
        out = estimation.create(estimator, rec.robot).run(fb)
        errors[estimator] = metrics.deflection_errors(out, rec.truth.t_s,
                                                      rec.truth.static_deflection_rad, win)["motion"]
    assert np.all(errors["kalman"] < errors["complementary"]), errors


@pytest.mark.accuracy
def test_deflection_std_is_consistent_over_seeds(fresh_paper_sims):
    """RMS of error / sigma over the settled windows of three fresh simulated runs."""
    z = np.concatenate([settled_normalised_errors(KalmanEstimator(rec.robot).run(rec), rec)
                        for rec in fresh_paper_sims])
    nees = np.sqrt(np.mean(z**2, axis=0))
    assert np.all((nees > 0.5) & (nees < 2.0)), nees


def test_the_pose_walk_covers_the_second_order_change_of_the_shipped_moves():
    """What the pose walk stands for (``KalmanParams.static_pose_rad_sqrt_s``): the change, from
    the first pose of each shipped flexible recording to its last, of the small-deflection
    model's second-order error (the static shape with its loads on the deflected arm against the
    first-order one, ``statics.static_shape``) on each deflection, against the 1-sigma the walk
    opens over the recording's motion. Measured: 0-11 mdeg against 6-19, at most 1.08 sigma
    (``paper-exp-5s``: the walk grows with the speed, the change does not). Within 2 sigma
    everywhere, and the walk not so loose that even the largest change is below half of it
    (before issue 37 each S walked on its own, twice as fast: 12-53 mdeg per deflection)."""
    def second_order(robot, q):
        exact, linear = (statics.static_shape(robot, q, order=k) for k in (2, 1))
        return statics.imu_deflection(robot, exact) - statics.imu_deflection(robot, linear)

    ratios = []
    for name in FLEXIBLE:
        recording = load(DATASETS / name)
        robot, fb = recording.robot, recording.frame_batch()
        change = second_order(robot, fb.q[-1]) - second_order(robot, fb.q[0])
        speed2_dt = np.sum(np.sum(fb.qd[1:] ** 2, axis=1) * np.diff(fb.t))
        walk = KalmanParams().static_pose_rad_sqrt_s * np.sqrt(robot.n_links * speed2_dt)
        ratios.append(np.abs(change) / walk)
    ratios = np.array(ratios)
    assert np.all(ratios <= 2.0) and ratios.max() >= 0.5, dict(zip(FLEXIBLE, ratios.round(2), strict=True))


@pytest.mark.accuracy
def test_after_a_fast_move_the_sigma_is_the_error_s_not_the_prior_s(ringing_twin):
    """At rest after fast-joint3's move (rig 122, the arm known): the 1-sigma stays below 0.1 deg
    and covers the error (within 3 sigma at every frame). With the prior of an unknown description
    and the pose walk of the smoother's size (until issue 37) it said 1.5-2.2 deg, above the
    compensation's ``max_std_rad`` (0.5 deg), while the estimate was 0.04 deg off; and the
    coefficients that the first rest left open followed the ringing, 0.55 deg off."""
    out = KalmanEstimator(ringing_twin.robot).run(ringing_twin)
    after = rest_windows(ringing_twin)["after move"] & out.valid.all(axis=1)
    truth = metrics.at_times(out.t, ringing_twin.truth.t_s, ringing_twin.truth.static_deflection_rad)
    std = out.deflection_std[after]
    z = (out.deflection - truth)[after] / std
    assert np.degrees(std.max()) < 0.1, np.degrees(std.max(axis=0))
    assert np.abs(z).max() < 3.0, np.abs(z).max(axis=0)


def test_a_long_imu_outage_while_moving_or_ringing_is_recovered():
    """Link 2's IMU out for 0.5 s at 2.5 s (the end of paper-sim-1s's move), 5, 6, 8 or 10 s (the
    links ringing by up to 0.25 deg): theta comes back off by its coasting error, which the
    accelerometer corrects only slowly while the arm rings. The static stage does not take the
    coasted theta in as deflection (``COAST_VAR``: that left 30 mdeg RMS, 42 after the outage at
    8 s), and until theta is corrected it takes the accelerometer's own inclination instead: at
    the end the static deflection is within 3 mdeg RMS of the run without the outage (measured
    1.2 with the outages at rest bridged, 2.1 before; waiting on theta alone left 33, the outage
    at 2.5 s 73 mdeg off)."""
    recording = load(DATASETS / "paper-sim-1s")
    fb = recording.frame_batch()
    clean = KalmanEstimator(recording.robot).run(fb)
    differences = []
    for start_s in (2.5, 5.0, 6.0, 8.0, 10.0):
        holed = KalmanEstimator(recording.robot).run(imu_outage(fb, 2, start_s, start_s + 0.5))
        assert holed.valid[-1].all()
        differences.append(holed.deflection[-1] - clean.deflection[-1])
    rms = np.sqrt(np.mean(np.square(np.array(differences)[:, 1:])))  # links 2 and 3 (eq 4)
    assert np.degrees(rms) < 3e-3, (np.degrees(rms) * 1e3, np.degrees(differences) * 1e3)


def test_an_imu_outage_at_rest_is_bridged_and_keeps_the_ringing_out_of_theta():
    """Link 2's IMU out for 0.5 s at 5 s of paper-sim-1s, the arm at rest and ringing by 0.2
    deg: the ringing's continuity measures the coasting error (``kalman_frames.bridge_offset``),
    counted in ``bridged_outages``, and from the window after the outage on theta is within 3
    mdeg of the run without it (2.1 measured; the accelerometer re-anchoring theta sample by
    sample left it 100-170 mdeg off for seconds)."""
    recording = load(DATASETS / "paper-sim-1s")
    fb = recording.frame_batch()
    clean = KalmanEstimator(recording.robot).run(fb)
    est = KalmanEstimator(recording.robot)
    holed = est.run(imu_outage(fb, 2, 5.0, 5.5))
    assert list(est.diagnostics["bridged_outages"]) == [0, 1, 0]
    assert list(est.diagnostics["unbridged_outages"]) == [0, 0, 0]
    after = fb.t >= 6.0
    off = np.abs(holed.inclination - clean.inclination)[after]
    assert np.degrees(off.max()) < 3e-3, np.degrees(off.max(axis=0)) * 1e3


def test_an_imu_outage_the_joints_move_in_is_not_bridged():
    """Link 2's IMU lost 0.2 s before random-slow's second move starts: the pose, and with it the
    deflection, changes under the outage, so the bridge gives up (``unbridged_outages``) and
    the accelerometer corrects the coast; the settled deflection at the end within 5 mdeg of the
    run without the outage (2.9 measured)."""
    recording = load(DATASETS / "random-slow")
    fb = recording.frame_batch()
    onsets = np.flatnonzero(np.diff(metrics.windows(fb.t, fb.qd).motion.astype(int)) == 1) + 1
    clean = KalmanEstimator(recording.robot).run(fb)
    est = KalmanEstimator(recording.robot)
    holed = est.run(imu_outage(fb, 2, fb.t[onsets[1]] - 0.2, fb.t[onsets[1]] + 0.3))
    assert list(est.diagnostics["unbridged_outages"]) == [0, 1, 0]
    assert list(est.diagnostics["bridged_outages"]) == [0, 0, 0]
    off = holed.deflection[-1] - clean.deflection[-1]
    assert np.degrees(np.abs(off).max()) < 5e-3, np.degrees(off) * 1e3
