"""Closed loop on the simulated plant (the building block of the live loop)."""

import math

import numpy as np

from controller.compensation import CompensationParams
from controller.loop import run_closed_loop
from controller.scenarios import SCENARIOS
from estimation import create
from estimation.kinematics import target_position
from sensors.plant.plant import FlexiblePlant, PlantConfig


def settled_reflector_error(compensate: bool) -> tuple[float, float]:
    moves = SCENARIOS["paper-sim-1s"].moves(1)
    plant = FlexiblePlant(PlantConfig(), moves(np.zeros(1))[0][0], np.random.default_rng(3))
    # a 0.02 Hz static low-pass: at 0.1 Hz the first-order filter still passes 5 % of the
    # ~2 Hz first mode, more than its 2 x 1.5 % damping, and the loop rings up
    estimator = create("complementary", plant.robot, cutoff_hz=0.02)
    params = CompensationParams(max_rate_rad_s=math.radians(2.0))
    result = run_closed_loop(plant, moves, 15.0, estimator, compensate=compensate, params=params)
    q = np.stack([np.interp(result.tracker_t_s, result.t_s, result.q_desired_rad[:, j])
                  for j in range(3)], axis=1)
    error = np.linalg.norm(result.tracker_m - target_position(plant.robot, q), axis=1)
    settled = result.tracker_t_s >= moves.end_s + 10.0
    steps = np.abs(np.diff(result.q_command_rad - result.q_desired_rad, axis=0)).max()
    return float(np.sqrt(np.mean(error[settled] ** 2))), float(steps)


def test_compensation_removes_most_of_the_sag_in_closed_loop():
    without, _ = settled_reflector_error(False)
    with_compensation, max_step = settled_reflector_error(True)
    assert without > 0.03  # the rig sags by tens of millimetres at the reflector
    assert with_compensation < 0.2 * without
    assert max_step <= math.radians(2.0) * 0.5e-3 + 1e-12  # slew limit per 0.5 ms step
