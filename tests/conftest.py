import fcntl
import multiprocessing
import os
import pickle
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from flexsag.benchmarks.shipped import datasets_dir
from flexsag.controller.scenarios import PAPER_Q0_DEG
from flexsag.sensors.recording import load

DATASETS = datasets_dir()
"""The shipped recordings, found as ``flexsag bench`` finds them; every test reads them from here."""
REAL_CAPTURE = Path(__file__).parent / "sensors" / "stim300" / "data" / "stim300-0x93-capture.bin"
"""Raw bytes from a real STIM300 (its provenance: ``tests/sensors/stim300/data/README.md``)."""
PAPER_Q0_RAD = np.radians(PAPER_Q0_DEG)
"""The paper's start pose [rad]."""


def simulated_source(config, moves, seed: int):
    """The simulated plant of ``config`` in this process as a loop source, at the start of
    ``moves``, its noise drawn from ``seed``."""
    from flexsag.sensors.plant.plant import FlexiblePlant
    from flexsag.sensors.plant.sim_source import SimSource

    return SimSource(FlexiblePlant(config, moves(np.zeros(1))[0][0], np.random.default_rng(seed)))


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
    from flexsag.estimation.robot import RobotModel

    calibrated = RobotModel.from_file(DATASETS / "calibrated-rig-1.json")
    return load(DATASETS / "paper-exp-5s").with_robot(calibrated)


def process_pool() -> ProcessPoolExecutor:
    """Two processes, one per core, spawned: a fork of a test worker while another of its threads
    holds a lock (a solver child's reader, a thread pool) copies the lock held, and the child
    waits on it for ever (a full run hung so, its forked children idle in a futex wait)."""
    return ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn"))


def once_per_session(tmp_path_factory, name: str, make):
    """``make()`` computed once per test session however many xdist workers ask for it: the first
    to take the lock computes and pickles it into the session's shared temporary folder, the
    others wait and unpickle it (a simulation here takes tens of seconds; a session fixture is
    otherwise built again in every worker that runs a test using it)."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # the base folder the controller made, shared by its workers
    path = root / f"{name}.pickle"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not path.exists():  # written whole, then renamed: a worker that dies leaves no half
            partial = path.with_suffix(".partial")
            partial.write_bytes(pickle.dumps(make()))
            partial.rename(path)
    return pickle.loads(path.read_bytes())


@pytest.fixture(scope="session")
def paper_exp_unbiased(tmp_path_factory):
    """``paper-exp-5s`` simulated again with the accelerometer biases zeroed after they are drawn
    (``benchmarks.scripts.bias_floor.unbiased_twin``): the same run but for the bias, which at one pose
    no estimator can tell from sag, so a comparison of estimators on it measures them."""
    from flexsag.benchmarks.scripts.bias_floor import unbiased_twin

    return once_per_session(tmp_path_factory, "paper-exp-unbiased",
                            lambda: unbiased_twin("paper-exp-5s").known_arm())


@pytest.fixture(scope="session")
def ringing_twin(tmp_path_factory):
    """``fast-joint3`` simulated again with seed 122 (a rig not in datasets/), the arm known but
    for the accelerometer biases: after the 1 s joint-3 move the arm rings through the rest, with
    the 8 kg payload, for the rest of the recording."""
    from flexsag.simulation import simulate_shipped

    return once_per_session(tmp_path_factory, "ringing-twin",
                            lambda: simulate_shipped("fast-joint3", seed=122).known_arm())


@pytest.fixture(scope="session")
def fresh_paper_sims(tmp_path_factory):
    """Three fresh flexible-plant runs of the paper's 1 s move (seeds not in datasets/), the arm
    known but for the accelerometer biases."""
    def make():
        with process_pool() as pool:
            return list(pool.map(known_paper_sim, (11, 12, 13)))

    return once_per_session(tmp_path_factory, "fresh-paper-sims", make)


def known_paper_sim(seed: int):
    """``paper-sim-1s`` simulated with ``seed``, the arm known but for the accelerometer biases."""
    from flexsag.simulation import simulate

    return simulate("paper-sim-1s", seed=seed).known_arm()
