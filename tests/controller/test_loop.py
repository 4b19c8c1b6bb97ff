"""The live loop on the simulated plant: closed-loop accuracy against the tracker, estimator
faults, the recorder under kill -9."""

import os
import signal
import subprocess
import sys
import time
import warnings
from dataclasses import replace

import numpy as np
import pytest

from flexsag.controller.compensation import CompensationParams
from flexsag.controller.loop import LoopConfig, LoopTrace, loop_estimator, make_controller, run_loop
from flexsag.controller.motion import TrajectoryMotion
from flexsag.controller.scenarios import JOINT_LIMITS_DEG, SCENARIOS
from flexsag.estimation import available, create
from flexsag.estimation.kinematics import target_position
from flexsag.sensors.faults import FaultySource, ImuFault
from flexsag.sensors.plant.plant import FlexiblePlant
from flexsag.sensors.plant.sim_source import SimSource
from flexsag.sensors.recording import TruncatedRowWarning, load
from flexsag.simulation import plant_config
from tests.conftest import PAPER_Q0_RAD, process_pool, simulated_source


def closed_loop(scenario: str, estimator: str, compensate: bool, duration_s: float | None = None,
                faults=()):
    sc = SCENARIOS[scenario]
    moves = sc.moves(1)
    config = replace(plant_config(scenario), realism=None)  # the loop's mechanics, on the ideal rig
    plant = FlexiblePlant(config, moves(np.zeros(1))[0][0], np.random.default_rng(3))
    source = SimSource(plant)
    if faults:
        source = FaultySource(source, list(faults))
    est = loop_estimator(estimator, source.robot)
    trace = LoopTrace()
    report = run_loop(source, est, TrajectoryMotion(moves), LoopConfig(duration_s or sc.duration_s),
                      trace=trace, controller=make_controller(source.robot, est, compensate=compensate))
    return report, trace.arrays(), plant.robot, moves


def settled_reflector_rms(trace, robot, moves) -> float:
    """RMS of tracker - FK(q_desired) >= 10 s after the move [m]."""
    q = np.stack([np.interp(trace["tracker_t_s"], trace["t_s"], trace["q_desired_rad"][:, j])
                  for j in range(3)], axis=1)
    error = np.linalg.norm(trace["tracker_m"] - target_position(robot, q), axis=1)
    settled = trace["tracker_t_s"] >= moves.end_s + 10.0
    return float(np.sqrt(np.mean(error[settled] ** 2)))


def paper_exp_loop(estimator: str | None):
    """``paper-exp-5s`` in closed loop with ``estimator`` compensating (None: the complementary
    chain, uncompensated)."""
    return closed_loop("paper-exp-5s", estimator or "complementary", estimator is not None)


@pytest.fixture(scope="module")
def paper_exp_loops():
    """The uncompensated run and one per estimator, two at a time (one per core), the longest
    first: the same runs as one after the other, in about half the time."""
    runs = sorted(available(), key=lambda name: name != "smoother") + [None]
    with process_pool() as pool:
        return dict(zip(runs, pool.map(paper_exp_loop, runs), strict=True))


@pytest.fixture(scope="module")
def uncompensated(paper_exp_loops):
    _, trace, robot, moves = paper_exp_loops[None]
    return settled_reflector_rms(trace, robot, moves)


@pytest.mark.parametrize("estimator", sorted(available()))
def test_compensation_removes_90_percent_of_the_sag(estimator, uncompensated, paper_exp_loops):
    report, trace, robot, moves = paper_exp_loops[estimator]
    compensated = settled_reflector_rms(trace, robot, moves)
    assert uncompensated > 0.03  # the rig sags by tens of millimetres at the reflector
    assert compensated <= 0.1 * uncompensated
    params = CompensationParams()
    steps = np.abs(np.diff(trace["correction_rad"], axis=0)).max()
    assert steps <= params.max_rate_rad_s * report.period_s + 1e-12
    limits = np.radians(JOINT_LIMITS_DEG)
    q_cmd = trace["q_command_rad"]
    assert np.all((q_cmd >= limits[:, 0]) & (q_cmd <= limits[:, 1]))
    assert report.periods == int(round(SCENARIOS["paper-exp-5s"].duration_s / report.period_s))


def test_estimator_faults_freeze_that_joint_and_the_loop_keeps_running():
    faults = [ImuFault(2, 3.0, 3.5, "nan"), ImuFault(3, 4.0, 4.5, "invalid"),
              ImuFault(1, 5.0, 5.5, "silent")]
    # the paper's chain: the gated one holds every joint's correction while this arm rings
    report, trace, _, _ = closed_loop("paper-sim-1s", "complementary-paper", True, 6.5, faults)
    t, frozen, correction = trace["t_s"], trace["frozen"], trace["correction_rad"]
    assert report.periods == 6500
    for fault in faults:
        k = fault.link - 1
        inside = (t > fault.start_s + 0.002) & (t < fault.stop_s)
        assert frozen[inside, k].all(), fault
        others = np.delete(frozen[inside], k, axis=1)
        assert not others.any(), fault  # only the faulty joint freezes
        held = correction[inside, k]
        assert np.ptp(held) <= CompensationParams().max_rate_rad_s * 1e-3 * inside.sum() + 1e-12
        after = (t > fault.stop_s + 0.002) & (t < fault.stop_s + 0.4)
        assert not frozen[after, k].any(), fault
    assert report.freeze_count.tolist() == frozen.sum(axis=0).tolist()
    assert np.all(np.isfinite(correction))


def test_recorder_survives_kill_9(tmp_path):
    folder = tmp_path / "run"
    process = subprocess.Popen(
        [sys.executable, "-m", "flexsag", "run", "--plant", "sim", "--fast", "--estimator",
         "complementary", "--duration", "60", "--record", str(folder), "--block", "0.1"],
        stdout=subprocess.PIPE, text=True)
    reached = 0.0
    for line in process.stdout:
        if line.startswith("t ="):
            reached = float(line.split()[2])
            if reached >= 3.0:
                break
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    process.stdout.close()
    assert reached >= 3.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TruncatedRowWarning)  # a row cut mid-write is allowed
        rec = load(folder)
    # all but the last block: everything up to the progress line (printed after that period's
    # block) is on disk; the run continued a little before the kill
    block = 0.1
    for stream in (rec.encoders, rec.reference, rec.commands, rec.tracker, rec.estimates, *rec.imus):
        assert stream.t_s[-1] >= reached - block - 2e-3
        assert stream.t_s[0] < 0.01
    assert rec.extra["loop"]["estimator"] == "complementary"
    frames = rec.frame_batch()
    assert len(frames) > 0.9 * reached * 2000


def test_controller_refuses_one_lowpass_section_that_would_ring_the_arm_up():
    from flexsag.controller.compensation import ResonanceError, ResonanceWarning
    from flexsag.controller.loop import make_controller

    plant = FlexiblePlant(plant_config("paper-sim-1s"), PAPER_Q0_RAD,
                          np.random.default_rng(0))
    robot = SimSource(plant).robot
    with pytest.raises(ResonanceError, match="twice its damping"):
        make_controller(robot, create("complementary", robot), None)
    with pytest.warns(ResonanceWarning, match="twice its damping"):
        make_controller(robot, create("complementary", robot), None, force=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        own_lowpass = make_controller(robot, loop_estimator("complementary", robot), None)
        make_controller(robot, create("complementary", robot), None, compensate=False)
    # the tool mode low-passes an estimate's residual unless the estimator low-passes itself
    assert own_lowpass.params.residual_cutoff_hz is None
    assert make_controller(robot, create("kalman", robot), None).params.residual_cutoff_hz == 0.1


class SlowEvery:
    """An estimator's stand-in that takes ``delay_s`` on every ``every``-th frame (else passes
    the wrapped estimator's estimate through)."""

    def __init__(self, estimator, every: int, delay_s: float) -> None:
        self.estimator, self.every, self.delay_s, self.count = estimator, every, delay_s, 0

    def update(self, frame):
        self.count += 1
        if self.count % self.every == 0:
            time.sleep(self.delay_s)
        return self.estimator.update(frame)

    def __getattr__(self, name):
        return getattr(self.estimator, name)


def test_real_time_counts_every_period_that_overran_its_deadline():
    moves = SCENARIOS["paper-exp-5s"].moves(1)
    config = replace(plant_config("paper-exp-5s"), realism=None)
    source = simulated_source(config, moves, 3)
    # two frames per period: every 200th frame is one 3 ms stall per 100 periods
    estimator = SlowEvery(loop_estimator("complementary", source.robot), 200, 3e-3)
    report = run_loop(source, estimator, TrajectoryMotion(moves), LoopConfig(1.0, realtime=True))
    stalls = estimator.count // 200
    assert stalls >= 9
    # a 3 ms stall in a 1 ms period misses that deadline and at least the next (the loop
    # catches up, it does not skip periods); lateness is measured, not assumed
    assert report.deadline_misses >= 2 * stalls
    assert report.worst_lateness_s >= 2e-3
    assert report.budget_max_s >= 3e-3 and report.periods == 1000


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs 2 usable cores")
def test_a_loop_on_a_core_of_its_own_gives_it_back(paper_exp):
    """``own_core``: during the run the loop's process has the first core alone and calls BLAS on
    one thread; after it, its affinity and its BLAS threads are what they were."""
    from threadpoolctl import threadpool_info

    from flexsag.sensors.source import ReplaySource

    def blas_threads():
        return [pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"]

    before, threads = os.sched_getaffinity(0), blas_threads()
    assert threads and max(threads) > 1, "a BLAS pool of more than one thread to limit"
    source = ReplaySource(paper_exp)
    seen = []
    run_loop(source, loop_estimator("complementary", paper_exp.robot), TrajectoryMotion(source.desired),
             LoopConfig(0.05, own_core=True),
             progress=lambda t, report: seen.append((os.sched_getaffinity(0), blas_threads())))
    assert seen == [({min(before)}, [1] * len(threads))]
    assert os.sched_getaffinity(0) == before and blas_threads() == threads
