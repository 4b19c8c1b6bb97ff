"""Accuracy suite: every registered estimator on every shipped flexible-plant recording, against
the simulated laser tracker and the truth, below thresholds measured with margin.

Thresholds: the values ``flexsag bench`` measured on 2026-12-12 (in the comments, settled static
deflection RMS per link in mdeg and settled reflector prediction RMS in mm) times about 1.4,
rounded up. The datasets are seeded, so a failure means the code changed what it computes.
"""

from pathlib import Path

import numpy as np
import pytest

from benchmarks.runner import evaluate
from sensors.recording import load

pytestmark = pytest.mark.accuracy
DATASETS = Path(__file__).resolve().parents[2] / "datasets"

THRESHOLDS = {
    # (estimator, recording): (settled deflection mdeg per link, settled reflector mm)
    ("complementary", "paper-exp-5s"): ((13.0, 9.0, 9.0), 7.0),  # 8.9/6.2/6.4, 4.80
    ("complementary", "paper-sim-1s"): ((3.0, 60.0, 39.0), 5.6),  # 1.6/42.7/27.7, 3.95
    ("complementary", "paper-sim-1s-payload-10kg"): ((29.0, 70.0, 39.0), 8.4),  # 20.7/49.4/27.4, 5.97
    ("complementary", "joint3-2s"): ((8.0, 9.0, 10.0), 7.0),  # 5.7/6.3/6.9, 4.92
    ("complementary", "fast-joint3"): ((22.0, 441.0, 1043.0), 47.0),  # 15.2/314.8/744.6, 33.18
    ("complementary", "random-slow"): ((30.0, 23.0, 12.0), 4.0),  # 21.2/16.0/8.0, 2.83
    ("kalman", "paper-exp-5s"): ((8.0, 7.0, 7.0), 6.6),  # 5.6/4.7/5.0, 4.67
    ("kalman", "paper-sim-1s"): ((8.0, 11.0, 12.0), 7.0),  # 5.4/7.7/8.5, 4.95
    ("kalman", "paper-sim-1s-payload-10kg"): ((51.0, 69.0, 17.0), 9.4),  # 36.1/49.3/11.6, 6.71
    ("kalman", "joint3-2s"): ((3.0, 11.0, 16.0), 7.0),  # 2.0/7.3/10.9, 4.94
    ("kalman", "fast-joint3"): ((22.0, 16.0, 16.0), 20.8),  # 15.1/11.2/11.3, 14.81
    ("kalman", "random-slow"): ((31.0, 32.0, 3.0), 3.9),  # 21.5/22.8/2.1, 2.76
    ("smoother", "paper-exp-5s"): ((11.0, 5.0, 7.0), 6.7),  # 7.8/3.2/4.9, 4.78
    ("smoother", "paper-sim-1s"): ((2.0, 1.0, 12.0), 6.6),  # 1.3/0.4/7.9, 4.70
    ("smoother", "paper-sim-1s-payload-10kg"): ((48.0, 51.0, 5.0), 9.6),  # 33.6/36.3/3.1, 6.86
    ("smoother", "joint3-2s"): ((10.0, 6.0, 2.0), 7.6),  # 6.6/3.9/1.3, 5.36
    ("smoother", "fast-joint3"): ((19.0, 35.0, 27.0), 20.1),  # 13.2/24.6/18.6, 14.32
    ("smoother", "random-slow"): ((27.0, 20.0, 14.0), 4.0),  # 18.8/13.8/9.3, 2.80
}


@pytest.mark.parametrize("estimator, recording", sorted(THRESHOLDS))
def test_settled_errors_below_measured_thresholds(estimator, recording):
    rec = load(DATASETS / recording)
    row, _ = evaluate(rec, estimator)
    deflection_mdeg = np.degrees(row["deflection_rms_rad"]["settled"]) * 1e3
    reflector_mm = row["reflector"]["paper_settled_rms_m"] * 1e3
    limit_deflection, limit_reflector = THRESHOLDS[estimator, recording]
    assert np.all(deflection_mdeg <= limit_deflection), deflection_mdeg
    assert reflector_mm <= limit_reflector, reflector_mm
    # compensation is the point: the estimate beats the rigid model by far at rest
    assert reflector_mm < 0.35 * row["reflector"]["rigid_settled_rms_m"] * 1e3


def test_every_registered_estimator_has_thresholds():
    import estimation

    flexible = sorted(p.name for p in DATASETS.iterdir() if (p / "recording.json").is_file()
                      and load(p).source == "simulated" and load(p).extra.get("plant"))
    for name in estimation.available():
        assert sorted(r for e, r in THRESHOLDS if e == name) == flexible, name
