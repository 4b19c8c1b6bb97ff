import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks.scenarios import SHIPPED_SIMULATIONS, simulate_shipped

SCRIPT = Path(__file__).resolve().parents[2] / "datasets" / "generate.py"


def test_rigid_datasets_regenerate_bit_for_bit():
    out = subprocess.run([sys.executable, str(SCRIPT), "--check", "rigid-sim-1s",
                          "rigid-sim-1s-noisy"], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "identical" in out.stdout


def test_every_shipped_simulation_is_a_dataset_folder():
    folders = SCRIPT.parent
    for name in SHIPPED_SIMULATIONS:
        assert (folders / name / "recording.json").is_file(), name
    with pytest.raises(ValueError, match="unknown shipped recording"):
        simulate_shipped("no-such-recording")
