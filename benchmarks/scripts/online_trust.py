"""Whether the smoother's online calibration can make an estimate worse (docs/calibration.md, "When
the online calibration is used").

    python benchmarks/scripts/online_trust.py [--seeds 101-103] [--jobs 2] [--cache DIR] [--json FILE]

1. **Never worse**: the settled static-deflection RMS per link of the smoother's batch run with
   ``online_calibration`` on and off, on the shipped flexible-plant recordings (their robot parts)
   and, per seed, on twins whose robot part is the exact description of their arm (no rig
   departures, no turn-on biases): ``paper-exp-5s`` and ``paper-sim-1s`` (a single move),
   ``fast-joint3`` (an arm still ringing in its rests) and ``paper-sim-1s`` with 10 kg (a heavy
   payload), and on ``random-work`` (eight moves on the rig of the seed, its robot part nominal:
   where the calibration has rests to work with); the worst "on less off" per link, and what the
   calibration decided.
2. **Where it should help**: per rig seed, the online solution of ``calibration-tour`` (the
   smoother's batch run on the tour) and ``flexsag calibrate``'s of the same tour, each used on
   ``paper-exp-5s`` of the same arm and power-on.
3. **Bounded cost**: four ``random-work`` recordings of one arm (rig seed 101) give 36 rests of
   one arm; the time of each rest's review (``OnlineCalibration.add_rests``, in this process)
   against the rests seen, with ``max_rests`` as shipped and unbounded, and the time of one solve
   (``calibrate_rests``) on 16, 36, 72 and 144 of them (the 36 repeated as further recordings):
   what a review without the bound would spend after an hour of work.

Simulations are cached in ``--cache`` (default ``$TMPDIR/flexsag-calibration``, shared with
``benchmarks/scripts/calibration.py``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

from flexsag import estimation
from flexsag.benchmarks.scripts.calibration import cached, experiment, seeds, tour
from flexsag.benchmarks.scripts.online_calibration import settled_rms
from flexsag.benchmarks.scripts.online_calibration import work as random_work
from flexsag.benchmarks.shipped import datasets_dir
from flexsag.estimation.calibration import CalibrationParams, calibrate, calibrate_rests, find_rests
from flexsag.estimation.online_calibration import OnlineCalibration
from flexsag.sensors.models import Stim300Errors
from flexsag.sensors.plant.plant import PlantConfig
from flexsag.sensors.recording import Recording, load
from flexsag.simulation import SHIPPED_SIMULATIONS, simulate, simulate_shipped

MDEG_PER_RAD = math.degrees(1.0) * 1e3
EXACT = PlantConfig(realism=None, imu_errors=Stim300Errors(turn_on_bias=False))
"""A twin's plant: the robot part is its arm's exact description."""
TWINS = ("paper-exp-5s", "paper-sim-1s", "fast-joint3", "paper-sim-1s-payload-10kg")
WORK_RECORDINGS = 4


def twin(cache: Path, folder: str, seed: int) -> Recording:
    return cached(cache, f"exact-{folder}-{seed}", lambda: simulate_shipped(folder, EXACT, seed))


def on_and_off(recording: Recording) -> dict:
    """Settled RMS per link [mdeg] with the online calibration on and off, and its report."""
    fb = recording.frame_batch()
    out = {}
    for label, online in (("on", True), ("off", False)):
        smoother = estimation.create("smoother", recording.robot, online_calibration=online)
        out[label] = (settled_rms(recording, smoother.run(fb)) * MDEG_PER_RAD).tolist()
        if online:
            report = smoother.diagnostics["calibration"]
            out["decision"] = {k: report[k] for k in ("state", "reason", "rests", "ringing_rests",
                                                      "refused", "adopted", "withdrawn")}
    return out


def shipped_row(folder: str) -> dict:
    return {"recording": folder, **on_and_off(load(datasets_dir() / folder))}


def twin_row(cache: Path, folder: str, seed: int) -> dict:
    return {"recording": f"{folder} exact #{seed}", **on_and_off(twin(cache, folder, seed))}


def work_row(cache: Path, seed: int) -> dict:
    return {"recording": f"random-work rig {seed}", **on_and_off(random_work(cache, seed))}


def tour_row(cache: Path, seed: int) -> dict:
    """The online solution of the tour and ``flexsag calibrate``'s, used on paper-exp-5s."""
    rec_tour, rec_exp = tour(cache, seed), experiment(cache, seed)
    smoother = estimation.create("smoother", rec_tour.robot)
    smoother.run(rec_tour.frame_batch())
    robots = {"nominal": rec_exp.robot, "online": smoother.robot,
              "calibrate": calibrate([rec_tour.frame_batch()], [rec_tour.robot], ["tour"]).robot}
    fb = rec_exp.frame_batch()
    row = {"seed": seed, "state": smoother.diagnostics["calibration"]["state"]}
    for label, robot in robots.items():
        est = estimation.create("smoother", robot, online_calibration=False)
        row[label] = (settled_rms(rec_exp, est.run(fb)) * MDEG_PER_RAD).tolist()
    return row


def work(cache: Path, k: int) -> Recording:
    return cached(cache, f"random-work-101-{k}",
                  lambda: simulate("random-work", seed=2101 + 17 * k, rig_seed=101))


def cost_rows(cache: Path) -> dict:
    """Seconds per rest's review against the rests seen, shipped ``max_rests`` and unbounded."""
    recordings = [work(cache, k) for k in range(WORK_RECORDINGS)]
    robot = recordings[0].robot
    rests = [r for k, rec in enumerate(recordings) for r in find_rests(rec.frame_batch(), robot, k)]
    out = {}
    bounds = (("bounded", CalibrationParams()), ("unbounded", CalibrationParams(max_rests=10**6)))
    for label, params in bounds:
        online = OnlineCalibration(robot, params)
        seconds = []
        for rest in rests:
            tic = time.perf_counter()
            online.add_rests([rest])
            seconds.append(time.perf_counter() - tic)
        out[label] = {"seconds": seconds, "state": online.state, "rests_in_solve": len(online.used)}
    repeated = [replace(r, recording=r.recording + WORK_RECORDINGS * j) for j in range(4) for r in rests]
    out["solve_s"] = {}
    for count in (16, 36, 72, 144):
        tic = time.perf_counter()
        calibrate_rests(robot, repeated[:count])
        out["solve_s"][count] = time.perf_counter() - tic
    return out


def _mdeg(v) -> str:
    return "/".join(f"{x:.1f}" for x in v)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=seeds, default=seeds("101-103"))
    parser.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "flexsag-calibration")
    parser.add_argument("--json", type=Path, help="write every figure here")
    args = parser.parse_args(argv)
    args.cache.mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(args.jobs) as pool:
        shipped = pool.map(shipped_row, list(SHIPPED_SIMULATIONS))
        cases = [(args.cache, f, s) for f in TWINS for s in args.seeds]
        twins = pool.map(twin_row, *zip(*cases, strict=True))
        works = pool.map(work_row, [args.cache] * len(args.seeds), args.seeds)
        tours = pool.map(tour_row, [args.cache] * len(args.seeds), args.seeds)
        cost = pool.submit(cost_rows, args.cache)
        rows, tours, cost = list(shipped) + list(twins) + list(works), list(tours), cost.result()
    print("1. settled static-deflection RMS per link [mdeg], smoother batch, online calibration on / off:")
    worst = np.full(3, -np.inf)
    for row in rows:
        diff = np.subtract(row["on"], row["off"])
        worst = np.maximum(worst, diff)
        d = row["decision"]
        print(f"  {row['recording']:34s} on {_mdeg(row['on']):>18s}  off {_mdeg(row['off']):>18s}  "
              f"on-off {_mdeg(diff):>16s}  {d['state']} ({d['rests']} rests, {d['ringing_rests']} ringing)")
    print(f"  worst on-off per link: {_mdeg(worst)} mdeg (target <= 3)")
    print("2. paper-exp-5s of the tour's arm [mdeg]: nominal, the tour's online solution, calibrate's:")
    for row in tours:
        ratio = np.divide(row["online"], row["calibrate"])
        print(f"  rig {row['seed']} ({row['state']}): nominal {_mdeg(row['nominal'])}, online "
              f"{_mdeg(row['online'])}, calibrate {_mdeg(row['calibrate'])}; online / calibrate "
              f"{'/'.join(f'{x:.2f}' for x in ratio)} (target <= 2)")
    print("3. review time per rest [ms] against the rests seen (random-work x4, one arm):")
    for label in ("bounded", "unbounded"):
        c = cost[label]
        s = np.array(c["seconds"]) * 1e3
        groups = [f"{a + 1}-{min(a + 9, s.size)}: {np.mean(s[a:a + 9]):.0f}" for a in range(0, s.size, 9)]
        print(f"  {label:9s} ({c['rests_in_solve']} rests in the last solve, {c['state']}): "
              f"{', '.join(groups)}; total {s.sum() / 1e3:.1f} s")
    print("  one solve: " + ", ".join(f"{k} rests {v:.2f} s" for k, v in cost["solve_s"].items()))
    if args.json:
        args.json.write_text(json.dumps({"rows": rows, "tours": tours, "cost": cost}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
