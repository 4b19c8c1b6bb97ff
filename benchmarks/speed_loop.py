"""Compute per control period of ``flexsag run``, every estimator and compensation mode.

    python benchmarks/speed_loop.py [--scenario paper-exp-5s] [--duration 15] [--repeats 2]
                                    [--estimators LIST] [--modes tool,paper] [--realtime] [--twin]

Runs ``python -m flexsag run --plant sim`` (``--fast`` unless ``--realtime``) as a user would,
each estimator x mode ``--repeats`` times into a scratch folder, and prints the compute per
period it reports (mean, 99th percentile, max over the run's periods [us]) and, per cell, the
worst of the repeats against issue 16's target (p99 <= 300 us, max <= 1 ms). The compute is
what the loop does between reading the plant's frames and sending the command: the input check,
the estimator, the controller, handing rows to the recorder. ``--twin`` runs each repeat once
more with ``--shared-cores`` right after it (the loop without a core of its own), on a separate
line: the same work, so the difference is what the core costs.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import estimation

P99_TARGET_US, MAX_TARGET_US = 300.0, 1000.0
SUMMARY = re.compile(r"compute per period mean (\d+) us, p99 (\d+) us, max (\d+) us")


def one_run(estimator: str, mode: str, scenario: str, duration_s: float, realtime: bool,
            folder: Path, shared_cores: bool = False) -> tuple[float, float, float]:
    """(mean, p99, max) [us] of one ``flexsag run``."""
    command = [sys.executable, "-m", "flexsag", "run", "--plant", "sim", "--scenario", scenario,
               "--estimator", estimator, "--compensation", mode, "--duration", str(duration_s),
               "--record", str(folder), *([] if realtime else ["--fast"]),
               *(["--shared-cores"] if shared_cores else [])]
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    match = SUMMARY.search(done.stdout)
    if done.returncode != 0 or match is None:
        raise RuntimeError(f"{' '.join(command)} failed ({done.returncode}): {done.stderr[-2000:]}")
    return tuple(float(x) for x in match.groups())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper-exp-5s")
    parser.add_argument("--duration", type=float, default=15.0)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--estimators", default=",".join(sorted(estimation.available())))
    parser.add_argument("--modes", default="tool,paper")
    parser.add_argument("--realtime", action="store_true", help="paced at real time (no --fast)")
    parser.add_argument("--twin", action="store_true",
                        help="each repeat also with --shared-cores, right after it")
    args = parser.parse_args(argv)
    estimators, modes = args.estimators.split(","), args.modes.split(",")
    unknown = sorted(set(estimators) - set(estimation.available()))
    if unknown:
        parser.error(f"--estimators: unknown {unknown}; known: {sorted(estimation.available())}")
    if sorted(set(modes) - {"tool", "paper"}):
        parser.error(f"--modes: expected tool and/or paper, got {args.modes!r}")
    if args.repeats < 1 or not args.duration > 0:
        parser.error("--repeats: at least 1; --duration: a positive time")
    print(f"flexsag run --plant sim --scenario {args.scenario} --duration {args.duration:g}"
          f"{'' if args.realtime else ' --fast'}: compute per period [us], mean / p99 / max per run")
    failed = 0
    variants = (False, True) if args.twin else (False,)
    with tempfile.TemporaryDirectory() as tmp:
        for estimator in estimators:
            for mode in modes:
                runs = {shared: [] for shared in variants}
                for k in range(args.repeats):
                    for shared in variants:
                        folder = Path(tmp) / f"{estimator}-{mode}-{k}-{shared}"
                        runs[shared].append(one_run(estimator, mode, args.scenario, args.duration,
                                                    args.realtime, folder, shared))
                for shared in variants:
                    worst_p99, worst_max = max(r[1] for r in runs[shared]), max(r[2] for r in runs[shared])
                    ok = worst_p99 <= P99_TARGET_US and worst_max <= MAX_TARGET_US
                    failed += not ok and not shared
                    cells = "   ".join(f"{m:4.0f} / {p:4.0f} / {x:5.0f}" for m, p, x in runs[shared])
                    label = "shared" if shared else mode
                    print(f"  {estimator:14s} {label:6s} {cells}   target {'met' if ok else 'NOT met'}")
    return 0 if not failed else 1


if __name__ == "__main__":
    raise SystemExit(main())
