"""The tests an online calibration's solution must pass before it is used."""

from dataclasses import replace

import numpy as np
import pytest

from flexsag.controller.scenarios import CALIBRATION_TOUR_DEG
from flexsag.estimation.calibration import CalibrationParams, calibrate_rests, find_rests
from flexsag.estimation.calibration_checks import chi2_bound, fit_test, pose_test, prior_test
from tests.estimation.synthetic import nominal_robot, synthetic_tour

PARAMS = CalibrationParams()


@pytest.fixture(scope="module")
def robot():
    return nominal_robot()


@pytest.fixture(scope="module")
def solution(robot):
    """The solution of a noise-free six-rest tour."""
    frames = synthetic_tour(robot, CALIBRATION_TOUR_DEG[:6], rest_s=6.0, move_s=3.0)
    return calibrate_rests(robot, find_rests(frames, robot))


def test_the_tours_solution_passes_every_test(robot, solution):
    assert fit_test(solution, PARAMS) is None
    assert prior_test(solution, robot, PARAMS) is None
    for pose in CALIBRATION_TOUR_DEG[:6]:
        assert pose_test(solution, robot, np.radians(pose), PARAMS) is None


def test_a_fit_beyond_its_chi_square_bound_is_refused(solution):
    bound = chi2_bound(solution.fit_dof, PARAMS)
    assert 0.0 <= solution.fit_chi2 < bound  # noise-free data: far below
    reason = fit_test(replace(solution, fit_chi2=1.01 * bound), PARAMS)
    assert reason is not None and "do not fit one arm" in reason


def test_a_value_far_off_its_prior_is_refused_and_named(robot, solution):
    values = dict(solution.values)
    prior = solution.prior_sigma["imu2.acc_bias_y_m_s2"]
    values["imu2.acc_bias_y_m_s2"] = 22.0 * prior
    reason = prior_test(replace(solution, values=values), robot, PARAMS)
    assert reason is not None and "imu2.acc_bias_y_m_s2 is +22.0 prior sigma off" in reason
    values["imu2.acc_bias_y_m_s2"] = 2.4 * prior  # plausible as a value: other tests decide
    assert prior_test(replace(solution, values=values), robot, PARAMS) is None


def test_a_solution_is_not_used_at_a_pose_where_its_deflection_model_is_undetermined(robot, solution):
    """Two rests pin the mechanics' compliances only where they are: at another pose of the tour
    link 1's static inclination offset is known to 0.7 of its prior (the six rests': 0.38)."""
    frames = synthetic_tour(robot, CALIBRATION_TOUR_DEG[:2], rest_s=6.0, move_s=3.0)
    two = calibrate_rests(robot, find_rests(frames, robot))
    elsewhere = np.radians(CALIBRATION_TOUR_DEG[3])
    reason = pose_test(two, robot, elsewhere, PARAMS)
    assert reason is not None and "link 1's static inclination offset is known to 0.70" in reason, reason
    assert pose_test(solution, robot, elsewhere, PARAMS) is None
