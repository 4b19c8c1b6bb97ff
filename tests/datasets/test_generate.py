import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "datasets" / "generate.py"


def test_rigid_datasets_regenerate_bit_for_bit():
    out = subprocess.run([sys.executable, str(SCRIPT), "--check", "rigid-sim-1s",
                          "rigid-sim-1s-noisy"], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "identical" in out.stdout
