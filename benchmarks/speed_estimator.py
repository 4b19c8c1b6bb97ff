"""Speed of an estimator: streaming ``update`` per 3-link frame and ``run`` frames/s.

    python benchmarks/speed_estimator.py [--estimator complementary] [--seconds 30] [--repeats 5]

Targets: complementary (issue 2) streaming <= 30 us per frame, run >= 2 M frames/s with
compensation on; kalman (issue 4) streaming <= 100 us per frame, run >= 20 k frames/s; smoother
(issue 5) streaming <= 250 us per frame, the batch run over 60 s of 2 kHz data in <= 10 s
(>= 12 k frames/s; use ``--seconds 60``).
Reports the best of ``--repeats`` runs (the machine is shared; medians vary by up to ~1.7x).
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from pathlib import Path

import numpy as np

import estimation
from controller.scenarios import paper_move
from estimation.interface import FrameBatch
from estimation.kinematics import imu_angular_rate, imu_specific_force
from sensors.plant.mechanics import paper_mechanics
from sensors.recording import load


def paper_frames(seconds: float, rate_hz: float = 2000.0, seed: int = 0) -> FrameBatch:
    """The paper's 1 s move inside ``seconds`` of 2 kHz frames (rigid arm), white sensor noise."""
    robot = estimation.paper_rig()
    t = np.arange(int(seconds * rate_hz)) / rate_hz
    q, qd, qdd = paper_move(t, 1.0, 1.0)
    rng = np.random.default_rng(seed)
    gyro = imu_angular_rate(robot, qd) + rng.normal(0, 2e-3, (t.size, 3, 3))
    acc = imu_specific_force(robot, q, qd, qdd) + rng.normal(0, 0.05, (t.size, 3, 3))
    return FrameBatch(t, q, qd, qdd, gyro, acc, np.ones(q.shape, bool))


TARGETS = {"complementary": (30.0, 2e6), "kalman": (100.0, 2e4), "smoother": (250.0, 1.2e4)}
"""Per estimator: streaming update [us/frame] at most, run [frames/s] at least."""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--estimator", default="complementary", choices=estimation.available())
    parser.add_argument("--seconds", type=float, default=30.0, help="recording length [s]")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--stream-seconds", type=float, default=10.0,
                        help="length of the streamed part [s] (the smoother's cost grows until "
                        "its lag window is full)")
    parser.add_argument("--recording", type=Path, help="time a recording instead (its robot, "
                        "all its frames) - e.g. datasets/paper-exp-5s, with ringing")
    args = parser.parse_args(argv)
    if args.recording:
        rec = load(args.recording)
        robot, batch = rec.robot, rec.frame_batch()
    else:
        robot = estimation.paper_rig(paper_mechanics().to_recording())
        batch = paper_frames(args.seconds)
    stream = int(np.searchsorted(batch.t, batch.t[0] + args.stream_seconds))
    frames = list(batch.slice(0, max(1, stream)))
    est = estimation.create(args.estimator, robot)
    stream_target, run_target = TARGETS.get(args.estimator, (math.nan, math.nan))
    stream_us, run_fps = [], []
    for _ in range(args.repeats):
        est.reset()
        start = time.perf_counter()
        for frame in frames:
            est.update(frame)
        stream_us.append((time.perf_counter() - start) / len(frames) * 1e6)
        est.reset()
        start = time.perf_counter()
        est.run(batch)
        run_fps.append(len(batch) / (time.perf_counter() - start))
    print(f"{args.estimator} update: best {min(stream_us):.1f} us/frame, "
          f"median {statistics.median(stream_us):.1f} us/frame (target <= {stream_target:g})")
    print(f"{args.estimator} run:    best {max(run_fps) / 1e3:.1f} k frames/s, "
          f"median {statistics.median(run_fps) / 1e3:.1f} k frames/s "
          f"(target >= {run_target / 1e3:g} k), {len(batch)} frames")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
