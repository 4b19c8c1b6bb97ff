"""Accuracy suite: every registered estimator on every shipped flexible-plant recording, against
the simulated laser tracker and the truth, below thresholds measured with margin; through the
pytest plugin's own code (``flexsag.testing``: its limits file, its figures, its one-line failures).

Each recording is taken with its arm known but for the accelerometer biases
(``Recording.known_arm``: the true IMU mounts and mechanics of the simulated rig), so what is
measured is the estimator with the turn-on bias it cannot see at rest (``benchmarks/scripts/bias_floor.py``
separates the two); ``tests/benchmarks/test_calibrated.py`` checks the calibrated arm.

Thresholds (``tests/accuracy-limits.toml``): the settled static deflection per link and the paper
model's settled reflector error measured on the datasets regenerated with the realistic rig, and
the shape model's settled reflector error measured on the same datasets, each times 1.4 rounded up.
The datasets are seeded, so a failure means the code changed what it computes.
"""

import math
from pathlib import Path

import numpy as np
import pytest

from flexsag import estimation
from flexsag.benchmarks.metrics import accuracy
from flexsag.sensors.recording import load
from flexsag.testing import check, read_limits
from tests.conftest import DATASETS

pytestmark = pytest.mark.accuracy

LIMITS = read_limits(Path(__file__).resolve().parents[1] / "accuracy-limits.toml",
                     set(estimation.available()))
CASES = sorted((estimator, recording) for recording, per in LIMITS.recordings.items() for estimator in per)


@pytest.mark.parametrize("estimator, recording", CASES)
def test_settled_errors_below_measured_thresholds(estimator, recording):
    rec = load(DATASETS / recording).known_arm()
    estimates = estimation.create(estimator, rec.robot).run(rec)
    figures, failure = check(rec, estimator, estimates, LIMITS.limit(recording, estimator))
    assert failure is None, failure
    # compensation is the point: the estimate beats the rigid model by far at rest
    rigid_mm = accuracy(rec, estimates)["reflector"]["rigid_settled_rms_m"] * 1e3
    assert figures["paper_mm"] < 0.35 * rigid_mm and figures["tracker_mm"] < figures["paper_mm"]


def test_the_smoother_on_the_heavy_payload_within_its_carried_floor_and_own_share():
    """Issue 37's restatement of the payload-10kg smoother guard (a fixed [15, 38, 126] mdeg
    until then): the smoother carries the first rest's accelerometer-bias projection across the
    move (``bias_floor.carried_floor``), so its settled error per link is at most that draw's
    carried floor plus what it leaves without the bias, its error on the bias-free twin (the RMS
    of a sum is at most the sum of the RMS), with issue 14's 3 mdeg. Measured: 12.4 / 38.7 / 99.2
    against 7.1 + 5.4 / 36.6 + 2.8 / 93.3 + 6.9 mdeg."""
    from flexsag.benchmarks.scripts.bias_floor import measure

    m = measure("paper-sim-1s-payload-10kg", ["smoother"])
    bound = m["carried floor"] + m["smoother unbiased"] + math.radians(3e-3)
    assert np.all(m["smoother"] <= bound), np.degrees([m["smoother"], bound]) * 1e3


def test_every_registered_estimator_has_thresholds():
    flexible = sorted(p.name for p in DATASETS.iterdir() if (p / "recording.json").is_file()
                      and load(p).source == "simulated" and load(p).extra.get("plant"))
    for name in estimation.available():
        assert sorted(r for e, r in CASES if e == name) == flexible, name
