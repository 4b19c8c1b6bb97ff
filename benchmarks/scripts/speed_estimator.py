"""Speed of every estimator: streaming ``update`` per 3-link frame, ``run`` frames/s, and ``run``
against VQF's ``updateBatch`` per link-sample, timed alternately in the same process.

    python benchmarks/scripts/speed_estimator.py [--estimator kalman ...] [--seconds 30] [--compile]
                                                 [--bridge]

Targets (issues 2, 4, 5 and 16): complementary update <= 30 us, run >= 2 x VQF; kalman update
<= 15 us, run >= 1 x VQF (about 1 M frames/s here); smoother update <= 250 us, run >= 120 k
frames/s. ``--compile`` measures the Kalman recursion's first call in a fresh Python, once with
an empty numba cache (the compile) and once with the cache it left (every later process).
``--bridge`` times the Kalman filter's frames through an IMU outage at rest on the shipped
``paper-sim-1s``: the frame that resolves the outage bridge (``kalman_frames.bridge_offset``)
against the median frame.
Best of the alternating rounds (``benchmarks.runner.best_times``): the machine is shared.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from flexsag import estimation
from flexsag.benchmarks.runner import best_times, vqf_update_batch
from flexsag.benchmarks.shipped import datasets_dir
from flexsag.controller.scenarios import paper_move
from flexsag.estimation.interface import FrameBatch
from flexsag.estimation.kinematics import imu_angular_rate, imu_specific_force
from flexsag.sensors.faults import imu_outage
from flexsag.sensors.plant.mechanics import paper_mechanics
from flexsag.sensors.recording import load


def paper_frames(seconds: float, rate_hz: float = 2000.0, seed: int = 0) -> FrameBatch:
    """The paper's 1 s move inside ``seconds`` of 2 kHz frames (rigid arm), white sensor noise."""
    robot = estimation.paper_rig()
    t = np.arange(int(seconds * rate_hz)) / rate_hz
    q, qd, qdd = paper_move(t, 1.0, 1.0)
    rng = np.random.default_rng(seed)
    gyro = imu_angular_rate(robot, qd) + rng.normal(0, 2e-3, (t.size, 3, 3))
    acc = imu_specific_force(robot, q, qd, qdd) + rng.normal(0, 0.05, (t.size, 3, 3))
    return FrameBatch(t, q, qd, qdd, gyro, acc, np.ones(q.shape, bool))


TARGETS = {"complementary": (30.0, 2.0, None), "kalman": (15.0, 1.0, None),
           "smoother": (250.0, None, 1.2e5)}
"""Per estimator: streaming update [us/frame] at most; run at least this ratio to VQF
``updateBatch`` per link-sample; run [frames/s] at least (None: no target)."""


def streaming_us(est, frames: list) -> float:
    """Mean wall time of ``update`` per frame [us] over ``frames`` from a reset state."""
    est.reset()
    start = time.perf_counter()
    for frame in frames:
        est.update(frame)
    return (time.perf_counter() - start) / len(frames) * 1e6


def compile_seconds() -> tuple[float, float]:
    """Wall time [s] of building the Kalman estimator (it loads or compiles its loop) and its
    first ``run`` on 10 frames in a fresh Python: with an empty numba cache, then with the cache
    that run left."""
    code = ("import time; from flexsag import estimation; "
            "from flexsag.benchmarks.scripts.speed_estimator import paper_frames; "
            "fb = paper_frames(0.005); robot = estimation.paper_rig(); t = time.perf_counter(); "
            "estimation.create('kalman', robot).run(fb); print(time.perf_counter() - t)")
    with tempfile.TemporaryDirectory() as cache:
        env = os.environ | {"NUMBA_CACHE_DIR": cache}
        return tuple(float(subprocess.run([sys.executable, "-c", code], env=env, check=True,
                                          capture_output=True, text=True).stdout) for _ in range(2))


def bridge_frame_us(rounds: int = 3) -> tuple[float, float, int]:
    """The Kalman filter's streaming ``update`` on the shipped ``paper-sim-1s`` with link 2's
    IMU out for 0.5 s at 5 s (the arm at rest, ringing), best of ``rounds`` per frame: the
    median frame's wall time and the slowest frame's [us], and the outages one run bridged."""
    rec = load(datasets_dir() / "paper-sim-1s")
    frames = list(imu_outage(rec.frame_batch(), 2, 5.0, 5.5))
    best = np.full(len(frames), np.inf)
    for _ in range(rounds):
        est = estimation.create("kalman", rec.robot)
        for k, frame in enumerate(frames):
            start = time.perf_counter()
            est.update(frame)
            best[k] = min(best[k], time.perf_counter() - start)
    bridged = int(est.diagnostics["bridged_outages"].sum())
    return float(np.median(best)) * 1e6, float(best.max()) * 1e6, bridged


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--estimator", nargs="+", default=sorted(estimation.available()),
                        choices=estimation.available())
    parser.add_argument("--seconds", type=float, default=30.0, help="recording length [s]")
    parser.add_argument("--stream-seconds", type=float, default=10.0,
                        help="length of the streamed part [s] (the smoother's cost grows until "
                        "its lag window is full)")
    parser.add_argument("--recording", type=Path, help="time a recording instead (its robot, "
                        "all its frames) - e.g. datasets/paper-exp-5s, with ringing")
    parser.add_argument("--compile", action="store_true",
                        help="also measure the Kalman recursion's compile and cached first call")
    parser.add_argument("--bridge", action="store_true",
                        help="also time the Kalman filter's frame that bridges an IMU outage")
    args = parser.parse_args(argv)
    if args.recording:
        rec = load(args.recording)
        robot, batch = rec.robot, rec.frame_batch()
    else:
        robot = estimation.paper_rig(paper_mechanics())
        batch = paper_frames(args.seconds)
    stream = int(np.searchsorted(batch.t, batch.t[0] + args.stream_seconds))
    frames = list(batch.slice(0, max(1, stream)))
    vqf = vqf_update_batch(robot, batch)
    print(f"{len(batch)} frames of {robot.n_links} links; streaming over the first {len(frames)}")
    for name in args.estimator:
        est = estimation.create(name, robot)
        est.run(batch.slice(0, 10))  # the first call compiles or warms up; not timed

        def run(est=est):
            est.reset()
            est.run(batch)

        run_s, vqf_s = best_times(run, vqf)
        update_us = min(streaming_us(est, frames) for _ in range(2))
        max_us, min_ratio, min_fps = TARGETS.get(name, (None, None, None))
        print(f"{name:14s} update {update_us:7.1f} us/frame (target <= {max_us})   "
              f"run {len(batch) / run_s / 1e3:8.1f} k frames/s (target >= {min_fps}), "
              f"{vqf_s / run_s:5.2f} x VQF updateBatch per link-sample (target >= {min_ratio}; "
              f"VQF {robot.n_links * len(batch) / vqf_s / 1e6:.2f} M link-samples/s)")
    if args.compile:
        cold, warm = compile_seconds()
        print(f"kalman built and first run in a fresh Python: {cold:.2f} s with an empty numba "
              f"cache (compile), {warm:.2f} s with the cache")
    if args.bridge:
        median_us, max_us, bridged = bridge_frame_us()
        print(f"kalman through an IMU outage at rest ({bridged} bridged): median frame "
              f"{median_us:.1f} us, the frame that resolves the bridge {max_us:.0f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
