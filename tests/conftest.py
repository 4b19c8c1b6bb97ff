from concurrent.futures import ProcessPoolExecutor

import pytest

from benchmarks.shipped import datasets_dir
from sensors.recording import load

DATASETS = datasets_dir()
"""The shipped recordings, found as ``flexsag bench`` finds them; every test reads them from here."""


@pytest.fixture(scope="session")
def rigid_exact():
    return load(DATASETS / "rigid-sim-1s")


@pytest.fixture(scope="session")
def rigid_noisy():
    return load(DATASETS / "rigid-sim-1s-noisy")


@pytest.fixture(scope="session")
def paper_exp():
    """``paper-exp-5s`` with the arm known but for the accelerometer biases
    (``Recording.known_arm``: its true mounts and mechanics), as the estimator tests take it."""
    return load(DATASETS / "paper-exp-5s").known_arm()


@pytest.fixture(scope="session")
def paper_exp_calibrated():
    """``paper-exp-5s`` with its rig's shipped calibration (``datasets/calibrated-rig-1.json``):
    mounts, biases and mechanics as ``flexsag calibrate`` found them on a tour of the same rig."""
    from flexsag.cli import load_robot

    return load(DATASETS / "paper-exp-5s").with_robot(load_robot(DATASETS / "calibrated-rig-1.json"))


@pytest.fixture(scope="session")
def paper_exp_unbiased():
    """``paper-exp-5s`` simulated again with the accelerometer biases zeroed after they are drawn
    (``benchmarks.bias_floor.unbiased_twin``): the same run but for the bias, which at one pose
    no estimator can tell from sag, so a comparison of estimators on it measures them."""
    from benchmarks.bias_floor import unbiased_twin

    return unbiased_twin("paper-exp-5s").known_arm()


@pytest.fixture(scope="session")
def fresh_paper_sims():
    """Three fresh flexible-plant runs of the paper's 1 s move (seeds not in datasets/), the arm
    known but for the accelerometer biases."""
    with ProcessPoolExecutor(max_workers=2) as pool:  # one per core
        return list(pool.map(known_paper_sim, (11, 12, 13)))


def known_paper_sim(seed: int):
    """``paper-sim-1s`` simulated with ``seed``, the arm known but for the accelerometer biases."""
    from benchmarks.scenarios import simulate

    return simulate("paper-sim-1s", seed=seed).known_arm()
