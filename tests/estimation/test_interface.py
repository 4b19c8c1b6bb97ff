"""The one contract of every estimator: ``run`` continues from the state, time only forwards."""

import dataclasses
import math

import numpy as np
import pytest

from flexsag.benchmarks import metrics
from flexsag.estimation import available, create
from flexsag.estimation.specs import STIM300

ESTIMATORS = sorted(available())


@pytest.fixture(scope="module")
def frames(paper_exp):
    return paper_exp.frame_batch().slice(0, 4000)  # the first 2 s


@pytest.mark.parametrize("name", ESTIMATORS)
def test_run_continues_from_the_state_or_says_why_not(name, paper_exp, frames):
    whole = create(name, paper_exp.robot).run(frames)
    est = create(name, paper_exp.robot)
    first = est.run(frames.slice(0, 1500))
    assert est.last_time_s == frames.t[1499]
    if name == "smoother":  # an acausal batch: from a fresh state only
        with pytest.raises(ValueError, match=r"acausal.*reset\(\)"):
            est.run(frames.slice(1500))
        est.reset()
        assert est.last_time_s == -np.inf
        return
    second = est.run(frames.slice(1500))
    np.testing.assert_array_equal(np.r_[first.deflection, second.deflection], whole.deflection)
    # after a reset, the same recording from its start
    est.reset()
    np.testing.assert_array_equal(est.run(frames).deflection, whole.deflection)


@pytest.mark.parametrize("name", ESTIMATORS)
def test_time_runs_forward_only(name, paper_exp, frames):
    t = frames.t.copy()
    t[700] = t[698]  # frame 700 is not after frame 699: no batch holds it
    with pytest.raises(ValueError, match="frame 700 at .* not after frame 699"):
        dataclasses.replace(frames, t=t)
    est = create(name, paper_exp.robot)
    for k in range(10):
        est.update(frames.frame(100 + k))
    with pytest.raises(ValueError, match="frame 0 .* not after the state's last frame"):
        est.run(frames.slice(0, 50))  # earlier than the state: refused, not mixed in
    # streaming: an earlier frame is answered with the last estimate, flagged and counted
    answer = est.update(frames.frame(5))
    assert not answer.valid.any() and np.all(np.isfinite(answer.deflection))
    assert est.diagnostics["rejected_frames"] == 1


@pytest.mark.parametrize("name", ESTIMATORS)
def test_start_up_at_rest_under_load_begins_at_the_sag(name, paper_exp_unbiased):
    """paper-exp-5s sags from t = 0 by 0.24-0.79 deg per link (its twin without accelerometer
    bias, so that only the start-up is measured). Streamed, the estimator is within 50 mdeg of
    that by 0.25 s and stays there: no ramp from zero, no first samples carried for seconds.
    (The Kalman's static stage took its first window while theta was still settling from its
    first sample: 86 mdeg off at 0.5 s. The complementary chain carried its first sample through
    eq (6) and the 0.1 Hz low-pass, 0.2-0.7 deg for seconds, until both started with the running
    mean, ``filters.start_gain``.)"""
    rec = paper_exp_unbiased
    fb = rec.frame_batch().slice(0, 9000)  # 4.5 s, the move starts at 5 s
    truth = rec.truth.static_deflection_rad[0]
    assert np.all(np.abs(truth) > np.radians(0.2))
    est = create(name, rec.robot)
    deflection = np.array([est.update(fb.frame(k)).deflection for k in range(len(fb))])
    after = fb.t >= fb.t[0] + 0.25
    error = np.abs(deflection[after] - truth).max(axis=0)
    assert np.all(error < np.radians(0.05)), np.degrees(error) * 1e3


@pytest.fixture(scope="module")
def paper_sim():
    from flexsag.sensors.recording import load
    from tests.conftest import DATASETS

    return load(DATASETS / "paper-sim-1s")


@pytest.mark.parametrize("name", ESTIMATORS)
def test_a_gap_of_a_few_samples_costs_only_what_the_arm_did_in_it(name, paper_sim):
    """Every IMU out for 2 ms (4 samples) 2 s after the 1 s move, the links still ringing (link 2
    by about 0.25 deg): the encoders carry the inclinations through the gap, and 10 s later the
    static deflection is within 1 mdeg of the run without the gap (a coasting noise that grew
    like a random walk, 0.01 rad/sqrt(s), loosened the filters there as if the gyros were lost
    for good)."""
    fb = paper_sim.frame_batch()
    gap = (fb.t >= 5.0) & (fb.t < 5.002)
    gyro, acc = fb.gyro.copy(), fb.acc.copy()
    gyro[gap] = acc[gap] = np.nan
    clean = create(name, paper_sim.robot).run(fb)
    holed = create(name, paper_sim.robot).run(dataclasses.replace(fb, gyro=gyro, acc=acc))
    # valid where the run without the gap is (the gated complementary chain is not while the
    # arm rings: its trust gate keeps the accelerometer out; ``tests/estimation/test_complementary``)
    after = fb.t > 5.1
    np.testing.assert_array_equal(holed.valid[after], clean.valid[after])
    assert clean.valid[after].all() or name == "complementary"
    difference = np.abs(holed.deflection[-1] - clean.deflection[-1])
    assert np.degrees(difference).max() < 1e-3, np.degrees(difference) * 1e3


@pytest.mark.parametrize("name", ESTIMATORS)
def test_samples_dropped_while_the_arm_moves_and_rings_cost_little(name, paper_sim):
    """0.2 % of the IMU samples dropped at random, one at a time (a serial link's CRC errors),
    from the start of paper-sim-1s's move on, six draws: at the end the static deflection is
    within 1 mdeg RMS (over draws and links) of the run without drops. Measured: complementary
    0.33, Kalman 0.48, smoother 0.47; with each lost sample coasted on the encoders alone, which
    lose the link's bending rate, the Kalman gave 5.3 and the smoother 6.0 (up to 13 mdeg on one
    link): ``kalman_frames.coast``, ``Keyframer`` (the held bending rate). The run is
    ``benchmarks/scripts/dropped_samples.py``'s default."""
    from flexsag.benchmarks.scripts.dropped_samples import end_differences

    differences, dropped, frame = end_differences(paper_sim, name, rate=0.002, start_s=2.0, draws=6)
    assert (dropped > 100).all() and (frame == len(paper_sim.frame_batch()) - 1).all()
    rms = np.sqrt(np.mean(np.square(differences)))
    assert np.degrees(rms) < 1e-3, np.degrees(differences) * 1e3


@pytest.mark.parametrize("links", [2, 4])
@pytest.mark.parametrize("name", ESTIMATORS)
def test_a_frame_of_another_arm_is_a_clear_error(name, links, paper_exp, frames):
    """The compiled loops index by the robot's links: a frame or a batch with another number of
    them is refused before it reaches them, and the estimator goes on with its own arm's."""
    def other(x):  # drop link 3, or repeat it as a fourth
        return x[:, :2] if links == 2 else np.concatenate([x, x[:, -1:]], axis=1)

    fields = {f: other(getattr(frames, f)) for f in ("q", "qd", "qdd", "gyro", "acc", "valid")}
    foreign = dataclasses.replace(frames, **fields).slice(1, 20)
    est = create(name, paper_exp.robot)
    est.update(frames.frame(0))
    with pytest.raises(ValueError, match=f"frame: .*{links}"):
        est.update(foreign.frame(0))
    assert est.update(frames.frame(1)).valid.all() and est.last_time_s == frames.t[1]
    with pytest.raises(ValueError, match=f"frame: .*{links}"):  # not after the last: refused too
        est.update(foreign.frame(0))
    assert est.diagnostics["rejected_frames"] == 0
    with pytest.raises(ValueError, match=f"frame: .*{links}"):
        create(name, paper_exp.robot).run(foreign)


@pytest.mark.parametrize("name", ["kalman", "smoother"])
def test_deflection_std_at_rest_is_what_the_turn_on_biases_leave(name, paper_exp):
    """Over the rest before paper-exp-5s's first move, the accelerometer tells inclination plus
    the turn-on bias' projection gamma, so d_i is known to gamma_i - gamma_{i-1}: the datasheet's
    bias repeatability and instability over g (links after the first take two), with the white
    noise averaged over the rest. The last 1-sigma is that within 5 % (the Kalman: 1.5 %)."""
    fb = paper_exp.frame_batch()
    rest = fb.slice(0, int(np.flatnonzero(metrics.windows(fb.t, fb.qd).motion)[0]))
    g = paper_exp.robot.gravity_m_s2
    white = STIM300.acc_vrw_m_s_sqrt_s / math.sqrt(rest.t[-1] - rest.t[0]) / g
    gamma_var = (STIM300.acc_bias_run_to_run_m_s2**2 + STIM300.acc_bias_instability_m_s2**2) / g**2 + white**2
    expected = np.sqrt(gamma_var * np.array([1.0, 2.0, 2.0]))
    out = create(name, paper_exp.robot).run(rest)
    np.testing.assert_allclose(out.deflection_std[-1], expected, rtol=0.05)
