"""Hardware-in-the-loop: plant process, three STIM300 emulators on pseudo-terminals, encoders
and commands over 127.0.0.1, the real driver and the live loop — 10 s in real time."""

import time

import numpy as np

from controller.hil import HilSource
from controller.loop import run_loop
from controller.scenarios import SCENARIOS, plant_config
from estimation import create
from sensors.recorder import Recorder
from sensors.recording import load


def test_hil_runs_ten_seconds_in_real_time_and_reports_deadline_misses(tmp_path):
    moves = SCENARIOS["paper-exp-5s"].moves(1)
    source = HilSource(plant_config("paper-exp-5s"), moves(np.zeros(1))[0][0], 1, 10.0, moves)
    estimator = create("complementary", source.robot, lowpass_stages=2)
    recorder = Recorder(tmp_path / "hil", source.robot,
                        (*source.streams, "reference", "commands", "estimates"), source="simulated")
    wall = time.monotonic()
    report = run_loop(source, estimator, moves, 10.0, realtime=True, recorder=recorder)
    wall = time.monotonic() - wall
    print(report.summary(), source.imu_stats)
    assert report.periods == 10000
    assert wall < 11.0  # real time: the loop does not fall behind for good
    assert 0 <= report.deadline_misses <= report.periods
    assert "deadline misses" in report.summary()
    assert report.worst_lateness_s < 1.0
    # 2 kHz datagrams from three emulators through the pseudo-terminals, the plant keeping up
    # (benchmarks/speed_hil.py, 10 runs with the one-pass plant: 19 885 - 20 079 frames)
    assert report.frames > 0.9 * 20000
    assert source.process.returncode is not None  # the plant process ended with the loop
    rec = load(tmp_path / "hil")
    assert len(rec.imus) == 3 and all(imu.t_s.size > 0.9 * 20000 for imu in rec.imus)
    assert rec.encoders.t_s.size > 0.9 * 10000
    # the arm moved as commanded over the socket (the move ends at 10 s)
    q_end = rec.encoders.q_rad[-1]
    q_cmd_end = rec.commands.q_rad[np.searchsorted(rec.commands.t_s, rec.encoders.t_s[-1]) - 1]
    assert np.all(np.abs(q_end - q_cmd_end) < np.radians(0.2))
    assert abs(q_end[1] - moves(np.zeros(1))[0][0][1]) > np.radians(40.0)
