"""Shaped moves on the simulated rig: how much less the arm vibrates after a move shaped from its
modal model, with and without the IMU damping, and how robust the shaper is to a wrong model.

    python benchmarks/scripts/shaping.py [--shaper zvd] [--estimator kalman] [--jobs N]
                                          [--scenarios paper-sim-1s,fast-joint3,joint3-2s,payload-10kg]
                                          [--sweep paper-sim-1s,fast-joint3] [--errors -30,-20,-10,10,20,30]

Every run is the closed loop (``closed_loop.closed_loop_trace``) on the ideal rig with the tool
compensation, as fast as possible: plain, damped (``controller.damping``), shaped
(``controller.shaping``, designed on the robot's mechanics), and shaped plus damped, per scenario
(``payload-10kg``: paper-sim-1s with 10 kg), its moves ``PREROLL_S`` later so that the loop has
settled before them. From the simulated tracker against FK of the desired angles, from each
run's own move end (a shaped move ends later by the shaper's delay): ``vibration 5 s``, the RMS
over the 5 s after it of the reflector's vibration (a zero-phase high-pass at half the first
natural frequency); ``settle 1 mm``, when the reflector stays within 1 mm of its final position
(the mean of its last second); and the static error, the length of the mean error over the run's
last ``STATIC_S`` (its vibration averaged out), which shaping must not change. The shaper's delay
is set beside the first mode's damped period at the end pose, what it rings with. The sweep
designs the shaper from the model's first frequencies scaled by each error, shaped and shaped plus
damped.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import scipy.signal

from flexsag.benchmarks.runner import write_json
from flexsag.benchmarks.scripts.closed_loop import Rig, closed_loop_trace, tracker_error
from flexsag.benchmarks.scripts.damping import settling
from flexsag.controller.damping import DampingParams
from flexsag.controller.scenarios import SCENARIOS
from flexsag.estimation.modal import linear_arm, natural_frequencies_hz

VARIANTS = ("plain", "damped", "shaped", "both")
PAYLOADS = {"payload-10kg": ("paper-sim-1s", 10.0)}
"""Benchmark cases that are a scenario with another payload."""


PREROLL_S = 20.0
"""The scenario's moves start this much later: the closed loop (the estimator, the compensation's
ramp) has settled before the move, so what follows it is the move's own."""
AFTER_S = 40.0
"""Each run lasts this long after its move."""
STATIC_S = 10.0
"""The static error is the mean error over the run's last this many seconds."""


def case(scenario: str, variant: str, shaper: str, estimator: str, scale: float = 1.0) -> dict:
    name, payload = PAYLOADS.get(scenario, (scenario, None))
    shaping = (shaper, scale) if variant in ("shaped", "both") else None
    damping = DampingParams() if variant in ("damped", "both") else None
    end = SCENARIOS[name].moves(1).end_s + PREROLL_S
    trace, robot, moves = closed_loop_trace(name, estimator, "tool", False, 1, rig=Rig(ideal=True),
                                            damping=damping, duration_s=end + 1.0 + AFTER_S, shaping=shaping,
                                            payload_kg=payload, preroll_s=PREROLL_S)
    t, error = tracker_error(trace, robot)
    q_end = moves(np.array([moves.end_s]))[0][0]
    metrics = settling(t, error, moves.end_s, robot, q_end)
    mode = linear_arm(robot, q_end).modes()
    f1, z1 = float(mode.frequencies_hz[0]), float(mode.damping_ratios[0])
    out = {"scenario": scenario, "variant": variant, "scale": scale, "end_s": moves.end_s, **metrics,
           "vibration5_m": vibration_rms(t, error, moves.end_s, robot, q_end),
           "static_m": float(np.linalg.norm(error[t >= t[-1] - STATIC_S].mean(axis=0))),
           "damped_period_s": 1.0 / (f1 * np.sqrt(1.0 - z1**2))}
    if shaping is not None:
        out["delay_s"] = moves.shaper.delay_s
    return out


def vibration_rms(t: np.ndarray, error_m: np.ndarray, end_s: float, robot, q_end: np.ndarray,
                  window_s: float = 5.0) -> float:
    """RMS [m] over ``window_s`` after the move's end of the reflector's vibration: what a
    zero-phase high-pass at half the first natural frequency (``estimation.modal``) leaves of the
    tracker error (``damping.settling``'s vibration)."""
    rate = 1.0 / np.median(np.diff(t))
    sos = scipy.signal.butter(2, 0.5 * natural_frequencies_hz(robot, q_end)[0], "highpass", fs=rate,
                              output="sos")
    vibration = np.linalg.norm(scipy.signal.sosfiltfilt(sos, error_m, axis=0), axis=1)
    window = (t >= end_s) & (t < end_s + window_s)
    return float(np.sqrt(np.mean(vibration[window] ** 2)))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shaper", default="zvd", choices=("zv", "zvd", "ei"))
    parser.add_argument("--estimator", default="kalman")
    parser.add_argument("--scenarios", default="paper-sim-1s,fast-joint3,joint3-2s,payload-10kg")
    parser.add_argument("--sweep", default="paper-sim-1s,fast-joint3")
    parser.add_argument("--errors", default="-30,-20,-10,10,20,30", help="model frequency errors [%%]")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--json", type=Path, help="write every run's figures as JSON")
    args = parser.parse_args(argv)
    scenarios = args.scenarios.split(",")
    for s in scenarios + args.sweep.split(","):
        if s not in SCENARIOS and s not in PAYLOADS:
            parser.error(f"unknown scenario {s!r}")
    errors = [float(e) for e in args.errors.split(",") if e]
    jobs = [(s, v, args.shaper, args.estimator, 1.0) for s in scenarios for v in VARIANTS]
    jobs += [(s, v, args.shaper, args.estimator, 1.0 + e / 100.0) for s in args.sweep.split(",")
             for e in errors for v in ("shaped", "both")]
    with ProcessPoolExecutor(args.jobs) as pool:
        rows = list(pool.map(case, *zip(*jobs, strict=True)))
    print(f"{args.shaper.upper()} shaper, {args.estimator}, tool compensation, ideal rig; from each run's "
          "move end")
    print(f"{'scenario':14s} {'variant':8s} {'vibration 5 s mm':>16s} {'x less':>7s} {'settle 1 mm s':>13s} "
          f"{'x sooner':>8s} {'static mm':>9s} {'delay s':>8s} {'damped period s':>15s}")
    plain = {r["scenario"]: r for r in rows if r["variant"] == "plain"}
    for r in rows:
        if r["scale"] != 1.0:
            continue
        p = plain[r["scenario"]]
        print(f"{r['scenario']:14s} {r['variant']:8s} {r['vibration5_m'] * 1e3:16.3f} "
              f"{p['vibration5_m'] / r['vibration5_m']:7.1f} {r['settle_s']:13.2f} "
              f"{p['settle_s'] / max(r['settle_s'], 1e-3):8.1f} "
              f"{r['static_m'] * 1e3:9.3f} {r.get('delay_s', 0.0):8.3f} {r['damped_period_s']:15.3f}")
    if args.json:
        write_json(args.json, {"shaper": args.shaper, "estimator": args.estimator, "runs": rows})
    print("robustness: the shaper designed on the model's frequencies scaled by (1 + error)")
    for r in rows:
        if r["scale"] == 1.0:
            continue
        p = plain[r["scenario"]]
        print(f"{r['scenario']:14s} {r['variant']:8s} error {100 * (r['scale'] - 1):+5.0f} %  vibration 5 s "
              f"{p['vibration5_m'] / r['vibration5_m']:6.1f} x less, settle 1 mm "
              f"{p['settle_s'] / max(r['settle_s'], 1e-3):6.1f} x sooner")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

