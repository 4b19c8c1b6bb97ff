from pathlib import Path

import pytest

from sensors.recording import load

DATASETS = Path(__file__).resolve().parent.parent / "datasets"


@pytest.fixture(scope="session")
def rigid_exact():
    return load(DATASETS / "rigid-sim-1s")


@pytest.fixture(scope="session")
def rigid_noisy():
    return load(DATASETS / "rigid-sim-1s-noisy")
