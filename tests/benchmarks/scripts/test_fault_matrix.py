"""The short form of the fault matrix (``benchmarks/scripts/fault_matrix.py``; its long form, with the
end deflection against a clean run, is in the closing note): on 2.5 s of ``paper-exp-5s`` at
rest, every fault x the complementary and Kalman estimators, and the faults whose path differs
in the smoother's background process: never a NaN, the fault flagged and counted, the reachable
joints frozen and only they, everything valid again a second after."""

import pytest

from flexsag.benchmarks.scripts.fault_matrix import cases, main, matrix
from flexsag.sensors.recording import load
from tests.conftest import DATASETS

SMOOTHER_FAULTS = ["imu-dropped", "clock-jump", "clock-step", "encoder-glitch"]


@pytest.fixture(scope="module")
def recording():
    return load(DATASETS / "paper-exp-5s")


@pytest.mark.parametrize("estimator", ["complementary", "kalman", "smoother"])
def test_every_fault_is_flagged_frozen_and_recovered(recording, estimator):
    names = SMOOTHER_FAULTS if estimator == "smoother" else None
    cells = matrix(recording, [estimator], 1.2, 0.2, 2.5, names=names, compare=False)
    assert [c.fault for c in cells] == (names or list(cases(3)))
    assert all(not c.failures for c in cells), [(c.fault, c.failures) for c in cells]


def test_the_script_fails_a_cell_whose_fault_goes_unflagged(monkeypatch, capsys):
    from flexsag.benchmarks.scripts import fault_matrix

    monkeypatch.setattr(fault_matrix, "GUARD", None)  # no input check: a stuck IMU goes unseen
    status = main(["--estimators", "complementary", "--start", "1.2", "--length", "0.2",
                   "--duration", "2.5", "--faults", "imu-stuck", str(DATASETS / "paper-exp-5s")])
    out = capsys.readouterr().out
    assert status == 1 and "not flagged" in out and "1 cells, 1 failed" in out


def test_the_kalman_filter_comes_back_from_an_imu_outage_on_a_ringing_arm():
    """The long form's IMU cells for the Kalman filter (issue 37, item 3): link 2's IMU out for
    0.5 s at 5 s of ``paper-sim-1s``, the arm at rest and still ringing by 0.2 deg from its move.
    At the end every link's static deflection is within ``RECOVERY_TOLERANCE_RAD`` (2 mdeg) of
    the run without the fault: the outage is bridged (``kalman_frames.bridge_offset``; 1.2 mdeg
    measured, and 3.9-4.0 while the accelerometer re-anchored theta sample by sample)."""
    imu = ["imu-nan", "imu-stuck", "imu-saturated", "imu-dropped"]
    cells = matrix(load(DATASETS / "paper-sim-1s"), ["kalman"], 5.0, 0.5, 14.9, names=imu)
    assert all(not c.failures for c in cells), [(c.fault, c.failures) for c in cells]
