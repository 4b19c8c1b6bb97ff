"""Is ``deflection_std`` honest? The NEES table of every estimator that reports a 1-sigma.

    python benchmarks/scripts/honest_sigma.py [--recordings LIST] [--seeds 101-105]
                                              [--estimators kalman,smoother] [--arm known|nominal]
                                              [--jobs N] [--cache DIR] [--json PATH]

Each shipped flexible recording (``--recordings``, default all six: two with only two rests,
``paper-sim-1s`` and ``paper-exp-5s``; the ringing arm after a fast joint-3 move,
``fast-joint3``; the heavy payload, ``paper-sim-1s-payload-10kg``) is simulated again from its
scenario with each seed (fresh seeds, not the shipped ones), on the realistic rig: mounts,
mechanics, tracker frame and turn-on biases drawn per seed. ``--arm known`` gives the estimators
that rig but for the accelerometer biases (``Recording.known_arm``: what a calibration of mounts
and mechanics leaves; the biases, the noise and the ringing are what ``deflection_std`` must
cover); ``nominal`` gives them the robot file a user writes down, whose mount errors no 1-sigma of
an estimator covers. Per estimator, recording and link, the RMS of the normalised error
(estimate - truth) / deflection_std over the frames flagged valid in two windows of every seed:
*after a move* (at rest, within ``metrics.SETTLE_S`` of the last motion: the ringing, the window
a controller acts in first) and *settled* (later). 1 is honest; below 1 the 1-sigma is too
large, above too small; issue 37 asks 0.5-2 per link everywhere. Over 5 seeds the settled figure
is the RMS of few independent draws (the turn-on biases, one per seed): an honest sigma scores
below 0.5 about one time in sixteen per link (chi-square with 5 degrees of freedom below 1.25).
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from pathlib import Path

import numpy as np

from flexsag.benchmarks import metrics
from flexsag.benchmarks.scripts.calibration import seeds
from flexsag.estimation import available, create
from flexsag.estimation.interface import Estimates, estimator_class
from flexsag.sensors.recording import Recording, load, save
from flexsag.simulation import SHIPPED_SIMULATIONS, simulate_shipped

WINDOWS = ("after move", "settled")


def rest_windows(recording: Recording) -> dict[str, np.ndarray]:
    """Masks over the recording's frames: at rest after a move (within ``metrics.SETTLE_S`` of
    the last motion) and settled."""
    fb = recording.frame_batch()
    win = metrics.windows(fb.t, fb.qd)
    moved = np.maximum.accumulate(win.motion)
    return {"after move": moved & ~win.motion & ~win.settled, "settled": win.settled}


def normalised_errors(estimates: Estimates, recording: Recording, mask: np.ndarray) -> np.ndarray:
    """(estimate - truth) / sigma over the masked frames; NaN where the estimate is not valid."""
    truth = metrics.at_times(estimates.t, recording.truth.t_s, recording.truth.static_deflection_rad)
    z = (estimates.deflection - truth) / estimates.deflection_std
    return np.where(estimates.valid, z, np.nan)[mask]


def settled_normalised_errors(estimates: Estimates, recording: Recording) -> np.ndarray:
    """(estimate - truth) / sigma over the settled windows, (samples, n)."""
    return normalised_errors(estimates, recording, rest_windows(recording)["settled"])


def recording(folder: str, seed: int, arm: str, cache: Path | None) -> Recording:
    """The shipped recording ``folder`` simulated again with ``seed`` (kept in ``cache``)."""
    path = cache / f"{folder}-{seed}" if cache else None
    if path is not None and path.exists():
        rec = load(path)
    else:
        rec = simulate_shipped(folder, seed=seed)
        if path is not None:
            save(rec, path)
    return rec.known_arm() if arm == "known" else rec


def sums(folder: str, seed: int, estimators: list[str], arm: str, cache: Path | None) -> dict:
    """Per estimator and window: the sum of z^2 and the count of valid frames per link."""
    rec = recording(folder, seed, arm, cache)
    masks = rest_windows(rec)
    out = {}
    for name in estimators:
        estimates = create(name, rec.robot).run(rec)
        for window, mask in masks.items():
            z = normalised_errors(estimates, rec, mask)
            out[name, window] = (np.nansum(z**2, axis=0), np.sum(np.isfinite(z), axis=0))
    return out


def table(folders: list[str], seeds_: list[int], estimators: list[str], arm: str, jobs: int,
          cache: Path | None) -> dict:
    """NEES RMS per (folder, estimator, window) and link over the seeds."""
    tasks = [(folder, seed) for folder in folders for seed in seeds_]
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        runs = list(pool.map(partial(_sums, estimators=estimators, arm=arm, cache=cache), tasks))
    rows = {}
    for folder in folders:
        for name in estimators:
            for window in WINDOWS:
                parts = [run[name, window] for (f, _), run in zip(tasks, runs, strict=True) if f == folder]
                total, count = (np.sum([p[k] for p in parts], axis=0) for k in (0, 1))
                with np.errstate(invalid="ignore", divide="ignore"):
                    rows[folder, name, window] = np.sqrt(total / count).tolist()
    return rows


def _sums(task: tuple[str, int], **kwargs) -> dict:
    return sums(*task, **kwargs)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recordings", default=",".join(SHIPPED_SIMULATIONS))
    parser.add_argument("--seeds", default="101-105", type=seeds)
    parser.add_argument("--estimators", default="kalman,smoother")
    parser.add_argument("--arm", choices=("known", "nominal"), default="known")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--cache", type=Path, help="keep the simulated recordings here")
    parser.add_argument("--json", type=Path, help="also write the table here")
    args = parser.parse_args(argv)
    names = args.estimators.split(",")
    with_std = sorted(name for name in available() if estimator_class(name).provides_std)
    unknown = sorted(set(names) - set(with_std))
    if unknown:
        parser.error(f"--estimators: {unknown} report no deflection_std; those that do: {with_std}")
    folders = args.recordings.split(",")
    unknown = sorted(set(folders) - set(SHIPPED_SIMULATIONS))
    if unknown:
        parser.error(f"--recordings: unknown {unknown}; shipped: {sorted(SHIPPED_SIMULATIONS)}")
    if args.jobs < 1:
        parser.error(f"--jobs: {args.jobs} is not a number of processes")
    if args.cache:
        args.cache.mkdir(parents=True, exist_ok=True)
    rows = table(folders, args.seeds, names, args.arm, args.jobs, args.cache)
    print(f"NEES RMS per link, seeds {args.seeds[0]}-{args.seeds[-1]}, {args.arm} arm "
          f"(honest: 1; issue 37 asks 0.5-2)")
    print(f"| recording | estimator | {' | '.join(WINDOWS)} |\n|---|---|---|---|")
    for folder in folders:
        for name in names:
            cells = [" / ".join(f"{v:.2f}" for v in rows[folder, name, w]) for w in WINDOWS]
            print(f"| {folder} | {name} | {' | '.join(cells)} |", flush=True)
    if args.json:
        args.json.write_text(json.dumps({"seeds": args.seeds, "arm": args.arm,
                                         "rows": [{"recording": f, "estimator": e, "window": w, "nees": v}
                                                  for (f, e, w), v in rows.items()]}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
