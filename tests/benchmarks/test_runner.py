"""``flexsag bench`` runner: parallel runs equal sequential ones; JSON and report contents."""

import json
from pathlib import Path

import numpy as np

from benchmarks.runner import ESTIMATORS, bench

DATASETS = Path(__file__).resolve().parents[2] / "datasets"


def test_parallel_equals_sequential_and_report(tmp_path, capsys):
    paths = [DATASETS / "rigid-sim-1s", DATASETS / "rigid-sim-1s-noisy"]
    labels = ["complementary", "accelerometer-only", "vqf-online"]
    serial = bench(paths, labels, jobs=1, progress=False)
    parallel = bench(paths, labels, tmp_path / "b.json", jobs=2, report_dir=tmp_path / "rep",
                     progress=False)
    for a, b in zip(serial, parallel, strict=True):
        assert (a["recording"], a["estimator"]) == (b["recording"], b["estimator"])
        for window in ("settled", "motion"):  # deterministic accuracy (NaN: no settled window)
            np.testing.assert_array_equal(a["inclination_rms_rad"][window],
                                          b["inclination_rms_rad"][window])
    data = json.loads((tmp_path / "b.json").read_text())
    env = data["environment"]
    assert env["flexsag"] and env["vqf"] and env["machine"] and env["cpus"]
    row = data["results"][0]
    assert row["params"]["tau_s"] == 1.0 and row["kind"] == "estimator"
    assert row["streaming_us_per_frame"] > 0
    assert row["speed_vs_vqf_update_batch"]["vqf_link_samples_per_s"] > 0
    assert data["results"][2]["streaming_us_per_frame"] is None  # VQF peer: batch only
    report = (tmp_path / "rep" / "report.md").read_text()
    assert "| rigid-sim-1s | nominal | complementary |" in report
    for line in report.splitlines():
        if line.startswith("!["):
            assert (tmp_path / "rep" / line.split("(")[1].rstrip(")")).is_file()
    assert "vqf-offline" in ESTIMATORS and "complementary-uncompensated" in ESTIMATORS
