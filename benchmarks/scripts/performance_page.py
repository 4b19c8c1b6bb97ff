"""The docs site's performance and accuracy page, made from benchmark JSON.

    python benchmarks/scripts/performance_page.py [--results docs/results] [--out docs/performance.md]
                                                  [--check]

Reads what ``flexsag bench --json``, ``benchmarks/scripts/real_arm.py --json`` and
``benchmarks/scripts/shaping.py --json`` wrote (each with its command and machine,
``benchmarks.runner.write_json``) and writes one page whose every table says which command wrote
it and on what CPU. ``--check``: exit 1 when the page on disk is not what the JSON gives.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "docs" / "results"
PAGE = ROOT / "docs" / "performance.md"


def _source(env: dict) -> str:
    return (f"Written by `{env['command']}` on {env['cpu']} ({env['cpus']} cores, {env['system']}), "
            f"flexsag {env['flexsag']}, Python {env['python']}, numpy {env['numpy']}.")


def _mdeg(values) -> str:
    return " / ".join("n/a" if v is None or not math.isfinite(v) else f"{math.degrees(v) * 1e3:.1f}"
                      for v in values)


def _mm(value) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{value * 1e3:.2f}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *("| " + " | ".join(row) + " |" for row in rows)]


def accuracy_section(bench: dict) -> list[str]:
    rows = [r for r in bench["results"] if "deflection_rms_rad" in r or "reflector" in r]
    out = ["## Accuracy on the shipped recordings", "", _source(bench["environment"]), "",
           "Static deflection against the simulated truth, RMS per link over the settled windows (at "
           "rest, 10 s after the last move) and in motion [mdeg]; the reflector's settled prediction "
           "against the laser tracker by the arm's static shape and by the paper's FK(q + Δq) [mm], "
           "and the rigid arm's FK(q) [mm].", ""]
    table = []
    for r in rows:
        d, f = r.get("deflection_rms_rad", {}), r.get("reflector", {})
        table.append([Path(r["recording"]).name, r["estimator"], r.get("robot", "nominal"),
                      _mdeg(d.get("settled", [])) or "-", _mdeg(d.get("motion", [])) or "-",
                      _mm(f.get("shape_settled_rms_m")), _mm(f.get("paper_settled_rms_m")),
                      _mm(f.get("rigid_settled_rms_m"))])
    return out + _table(["recording", "estimator", "robot", "settled mdeg", "motion mdeg",
                         "shape mm", "paper mm", "rigid mm"], table) + [""]


def speed_section(bench: dict) -> list[str]:
    out = ["## Speed", "", _source(bench["environment"]), "",
           "Per estimator, the median over the shipped recordings: frames per second through `run` "
           "(batch), microseconds per `update` of one frame (streaming), and link-samples per second "
           "against VQF's `updateBatch` timed in the same process.", ""]
    table = []
    labels = dict.fromkeys(r["estimator"] for r in bench["results"])
    for label in labels:
        rows = [r for r in bench["results"] if r["estimator"] == label]
        batch = np.median([r["batch_frames_per_s"] for r in rows])
        stream = [r["streaming_us_per_frame"] for r in rows if r.get("streaming_us_per_frame") is not None]
        ratio = [r["speed_vs_vqf_update_batch"]["ratio"] for r in rows if "speed_vs_vqf_update_batch" in r]
        table.append([label, f"{batch / 1e3:,.0f} k", f"{np.median(stream):.1f}" if stream else "-",
                      f"{np.median(ratio):.2f}" if ratio else "-"])
    return out + _table(["label", "batch frames/s", "update µs/frame", "× VQF updateBatch"], table) + [""]


def real_arm_section(real: dict) -> list[str]:
    r = real["results"]
    out = ["## The real-arm path", "", _source(real["environment"]), "",
           "`flexsag run --rig` against `flexsag rig serve` (the simulated arm as a separate process "
           "behind the rig link, its tracker registered), in real time on this machine: settled "
           "tracker error with the compensation against the same move without.", ""]
    table = []
    for key, what in (("compensated", "a trajectory, tool compensation"),
                      ("follow", "the rig's own motion program (--follow-rig)"),
                      ("clock", "the rig's clock 1000 s ahead and 100 ppm fast")):
        if key in r:
            c = r[key]
            table.append([what, f"{c['settled_mm']:.3f}", f"{c.get('uncompensated_mm', float('nan')):.2f}"
                          if "uncompensated_mm" in c else "-", f"{100 * c['reduction']:.2f} %"])
    out += _table(["run", "settled mm", "uncompensated mm", "removed"], table) + [""]
    if "clock" in r:
        c = r["clock"]
        out += [f"- Clock: the estimate of the rig's clock within {c['worst_clock_error_us']:.1f} µs after "
                "the first second; the settled estimates moved by "
                + " / ".join(f"{v:.2f}" for v in c["settled_estimates_mdeg"]) + " mdeg against the run "
                "without offset."]
    if "observe" in r:
        o = r["observe"]
        out += [f"- Observe: {o['commands_received']} commands reached the rig; {o['estimates']} estimates "
                "recorded; frames without an IMU sample per link "
                + " / ".join(str(v) for v in o["frames_without_a_sample"]) + "."]
    if "watchdog" in r:
        out += [f"- The rig's watchdog held the arm {r['watchdog']['hold_after_ms']:.1f} ms after the last "
                "command when the loop's process was stopped."]
    return out + [""]


def shaping_section(shaping: dict) -> list[str]:
    res = shaping["results"]
    runs = [r for r in res["runs"] if r["scale"] == 1.0]
    plain = {r["scenario"]: r for r in runs if r["variant"] == "plain"}
    out = ["## Shaped moves", "", _source(shaping["environment"]), "",
           f"{res['shaper'].upper()} shaper, {res['estimator']} estimator, tool compensation, the ideal "
           "rig, the loop settled before the move. From each run's own move end: the RMS over 5 s of "
           "the reflector's vibration (high-passed at half the first mode), when it stays within 1 mm of "
           "its final position, the static error (the mean error over the run's last 10 s), and the "
           "shaper's delay beside the first mode's damped period at the end pose.", ""]
    table = []
    for r in runs:
        p = plain[r["scenario"]]
        table.append([r["scenario"], r["variant"], f"{r['vibration5_m'] * 1e3:.3f}",
                      f"{p['vibration5_m'] / r['vibration5_m']:.1f}", f"{r['settle_s']:.2f}",
                      f"{p['settle_s'] / max(r['settle_s'], 1e-3):.1f}", f"{r['static_m'] * 1e3:.3f}",
                      f"{r.get('delay_s', 0.0):.3f}", f"{r['damped_period_s']:.3f}"])
    out += _table(["scenario", "variant", "vibration mm", "× less", "settle s", "× sooner", "static mm",
                   "delay s", "damped period s"], table) + [""]
    sweep = [r for r in res["runs"] if r["scale"] != 1.0]
    if sweep:
        out += ["The shaper designed on the model's first frequency scaled by (1 + error):", ""]
        out += _table(["scenario", "variant", "error", "vibration × less", "settle × sooner"],
                      [[r["scenario"], r["variant"], f"{100 * (r['scale'] - 1):+.0f} %",
                        f"{plain[r['scenario']]['vibration5_m'] / r['vibration5_m']:.1f}",
                        f"{plain[r['scenario']]['settle_s'] / max(r['settle_s'], 1e-3):.1f}"] for r in sweep])
        out += [""]
    return out


def page(results: Path) -> str:
    """The page's markdown from the JSON in ``results`` (a section per file present)."""
    lines = ["# Performance and accuracy", "",
             "<!-- generated by benchmarks/scripts/performance_page.py from docs/results/*.json: "
             "rerun the benchmarks and the script, do not edit -->", "",
             "Every figure on this page was measured by the command named above its table, on the "
             "machine named there; [development](development.md#the-performance-page) says how to "
             "rerun them. The shipped recordings are simulated ([recordings](recordings.md)).", ""]
    sections = (("bench.json", (accuracy_section, speed_section)), ("real_arm.json", (real_arm_section,)),
                ("shaping.json", (shaping_section,)))
    for name, makers in sections:
        path = results / name
        if path.is_file():
            data = json.loads(path.read_text())
            for make in makers:
                lines += make(data)
    return "\n".join(lines).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--out", type=Path, default=PAGE)
    parser.add_argument("--check", action="store_true", help="compare with the page on disk")
    args = parser.parse_args(argv)
    text = page(args.results)
    if args.check:
        if not args.out.is_file() or args.out.read_text() != text:
            print(f"{args.out}: not what {args.results} gives; rerun {Path(__file__).name}", file=sys.stderr)
            return 1
        return 0
    args.out.write_text(text)
    print(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
