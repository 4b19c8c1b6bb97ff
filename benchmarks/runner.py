"""``flexsag bench``: every estimator on every recording, with the DESIGN.md metrics and speed."""

from __future__ import annotations

import json
import platform
import time
from dataclasses import asdict
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np

import estimation
from benchmarks import metrics
from sensors.recording import Recording, load

ESTIMATORS: dict[str, tuple[str, dict[str, Any]]] = {
    "complementary": ("complementary", {}),
    "complementary-uncompensated": ("complementary", {"compensate": False}),
}
"""Benchmark labels -> (estimator name, params)."""

DEFAULT_DATASETS = Path(__file__).resolve().parent.parent / "datasets"


def discover(paths: list[Path]) -> list[Path]:
    """Recording folders: each path that holds ``recording.json``, or the folders below it that do."""
    found: list[Path] = []
    for path in paths:
        if (path / "recording.json").is_file():
            found.append(path)
        elif path.is_dir():
            found.extend(sorted(p.parent for p in path.rglob("recording.json")))
        else:
            raise FileNotFoundError(f"{path}: not a recording folder or a folder of recordings")
    return found


def evaluate(recording: Recording, label: str) -> dict[str, Any]:
    """Run one benchmark estimator on one recording; metrics in SI units (rad, m)."""
    name, params = ESTIMATORS[label]
    est = estimation.create(name, recording.robot, **params)
    frames = recording.frame_batch()
    start = time.perf_counter()
    estimates = est.run(frames)
    elapsed = time.perf_counter() - start
    win = metrics.windows(frames.t, frames.qd)
    row: dict[str, Any] = {
        "recording": str(recording.path), "estimator": label, "name": name,
        "params": asdict(est.params), "frames": len(frames),
        "batch_frames_per_s": len(frames) / elapsed if elapsed > 0 else float("inf"),
        "settled_s": float(np.sum(win.settled) / recording.robot.imus[0].rate_hz),
        "motion_s": float(np.sum(win.motion) / recording.robot.imus[0].rate_hz),
    }
    if (truth := recording.truth) is not None:
        row["deflection_rms_rad"] = {
            k: v.tolist() for k, v in metrics.deflection_errors(
                estimates, truth.t_s, truth.static_deflection_rad, win).items()}
        row["inclination_rms_rad"] = {
            k: v.tolist() for k, v in metrics.inclination_errors(
                estimates, truth.t_s, truth.inclination_rad, win).items()}
    if recording.tracker is not None and recording.robot.target is not None:
        row["reflector"] = metrics.reflector_errors(
            recording.robot, frames, estimates, recording.tracker.t_s,
            recording.tracker.base_p_target_m, win)
    return row


def environment() -> dict[str, Any]:
    """Version and machine, for the JSON."""
    return {"flexsag": version("flexsag"), "python": platform.python_version(),
            "numpy": np.__version__, "machine": platform.machine(),
            "processor": platform.processor(), "system": platform.platform()}


def _mdeg(values: Any) -> str:
    return "/".join("  n/a" if not np.isfinite(v) else f"{np.degrees(v) * 1e3:5.1f}" for v in values)


def _mm(value: float | None) -> str:
    return "n/a" if value is None or not np.isfinite(value) else f"{value * 1e3:.2f}"


def table(rows: list[dict[str, Any]]) -> str:
    """The readable summary: deflection errors in mdeg per link, reflector errors in mm."""
    header = ("recording", "estimator", "defl settled mdeg", "defl motion mdeg",
              "incl motion mdeg", "refl settled mm", "refl motion mm", "rigid settled mm",
              "frames/s")
    lines = []
    for r in rows:
        d = r.get("deflection_rms_rad", {})
        i = r.get("inclination_rms_rad", {})
        f = r.get("reflector", {})
        nan3 = [float("nan")] * 3
        lines.append((Path(r["recording"]).name, r["estimator"], _mdeg(d.get("settled", nan3)),
                      _mdeg(d.get("motion", nan3)), _mdeg(i.get("motion", nan3)),
                      _mm(f.get("compensated_settled_rms_m")), _mm(f.get("compensated_motion_rms_m")),
                      _mm(f.get("rigid_settled_rms_m")), f"{r['batch_frames_per_s'] / 1e6:.2f} M"))
    widths = [max(len(h), *(len(line[k]) for line in lines)) for k, h in enumerate(header)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join([fmt.format(*header), fmt.format(*("-" * w for w in widths))]
                     + [fmt.format(*line) for line in lines])


def bench(paths: list[Path], labels: list[str], json_path: Path | None = None) -> list[dict]:
    """Run ``labels`` on every recording under ``paths``; print the table, write the JSON."""
    unknown = sorted(set(labels) - set(ESTIMATORS))
    if unknown:
        raise ValueError(f"unknown estimator(s) {unknown}; available: {sorted(ESTIMATORS)}")
    rows = []
    for folder in discover(paths):
        recording = load(folder)
        rows.extend(evaluate(recording, label) for label in labels)
    print(table(rows))
    if json_path is not None:
        json_path.write_text(json.dumps({"environment": environment(), "results": rows},
                                        indent=2, default=float) + "\n")
    return rows
