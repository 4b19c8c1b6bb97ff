"""Whether a calibration solved from the rests of ordinary motion may be used (the tests of
``estimation.online_calibration``; docs/calibration.md, "When the online calibration is used").

A solution (``calibrate_rests``) is the MAP estimate of the rests so far: with few rests, or rests
that do not fit the model, it can be far from the arm and still look precise. It is used only
when it passes four tests, each a chi-square test at ``CalibrationParams.test_level`` (the
normalised-innovation tests of Bar-Shalom, Li and Kirubarajan, "Estimation with Applications to
Tracking and Navigation", ch. 5) or a ratio of 1-sigmas:

1. **fit** (``fit_test``): twice the solved problem's cost, every factor whitened, is a
   chi-square of the factor rows less the unknowns if the noise models hold; above its bound
   some rest disagrees with the others beyond the noise (a rest that was no rest, a changed arm);
2. **prior** (``prior_test``): the values' Mahalanobis distance from their priors (the nominal
   description, the data sheet's turn-on spreads), a chi-square of as many degrees of freedom as
   values: a solution of 22 sigma in one accelerometer bias is implausible whatever its fit;
3. **prediction** (``prediction_test``): the accelerometers' means at a rest the solution was not
   solved on, against what the solution predicts there, with the prediction's covariance (the
   solution's posterior through the rest's model, plus the rest's white noise and the bias
   instability), a chi-square of 2 n degrees of freedom. A solution is adopted only once a later
   rest confirms it; one in use is withdrawn when a later rest contradicts it;
4. **determined at the pose** (``pose_test``): at the pose where it is to be used, each term of
   eq (4) that the calibration changes, per link the static inclination offset sum_j<=i dq_j of
   the mechanics and the accelerometer's correction d_i + (b_x cos theta_i - b_y sin theta_i) / g
   (its mount and in-plane bias read as an angle at the inclination theta_i), has a posterior
   1-sigma at most r / sqrt(1 + r^2) of its prior's (r = ``undetermined_ratio``: the data's
   information at least 1 / r^2 times the prior's).

Each test returns None when it passes, else the reason, in words a user can act on.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

from flexsag.estimation.calibration import (
    Calibration,
    CalibrationParams,
    Rest,
    RestModel,
    mechanics_vector,
)
from flexsag.estimation.robot import RobotModel

STEP = 1e-6
"""Central-difference step of the mechanics' Jacobians (compliance scales of order 1, kg)."""
NEGLIGIBLE_RAD = 1e-6
"""A term of eq (4) whose prior 1-sigma is below this cannot matter: it needs no data."""


def chi2_bound(dof: int, params: CalibrationParams) -> float:
    """The chi-square value a consistent statistic of ``dof`` degrees of freedom exceeds with
    probability ``test_level``."""
    return float(stats.chi2.isf(params.test_level, dof))


def _parts(x: np.ndarray, n: int):
    """A values vector (``Calibration.values`` order) -> in-plane biases (n, 2) [m/s^2], mounts
    (n,) [rad], mechanics vector (``mechanics_vector`` layout)."""
    per_imu = x[:4 * n].reshape(n, 4)
    return per_imu[:, :2], per_imu[:, 2], x[4 * n:4 * n + 2 * n + 1]


def _vector(calibration: Calibration) -> np.ndarray:
    return np.array(list(calibration.values.values()), dtype=float)


def fit_test(calibration: Calibration, params: CalibrationParams) -> str | None:
    """Test 1 (module docstring)."""
    bound = chi2_bound(calibration.fit_dof, params)
    if calibration.fit_chi2 <= bound:
        return None
    return (f"the rests do not fit one arm: chi-square {calibration.fit_chi2:.1f} over "
            f"{calibration.fit_dof} degrees of freedom (bound {bound:.1f})")


def prior_test(calibration: Calibration, robot: RobotModel, params: CalibrationParams) -> str | None:
    """Test 2 (module docstring): ``robot`` is the nominal description (the priors' means)."""
    n = robot.n_links
    mean = np.r_[np.zeros(4 * n), mechanics_vector(robot.mechanics)]
    x = _vector(calibration)[:mean.size]
    prior = np.array(list(calibration.prior_sigma.values()))[:mean.size]
    z = (x - mean) / prior
    distance, bound = float(z @ z), chi2_bound(z.size, params)
    if distance <= bound:
        return None
    names = list(calibration.values)
    worst = int(np.argmax(np.abs(z)))
    return (f"implausible against the nominal description and the data sheet: chi-square "
            f"{distance:.1f} over {z.size} values (bound {bound:.1f}); {names[worst]} is "
            f"{z[worst]:+.1f} prior sigma off")


def _inclinations(robot: RobotModel, q_rad: np.ndarray, c: np.ndarray) -> np.ndarray:
    """The IMU sections' static inclinations (n,) [rad] at ``q_rad`` for mechanics vector ``c``."""
    return RestModel(robot, np.asarray(q_rad, float)[None]).evaluate(c)[0][0]


def _inclination_jacobian(robot: RobotModel, q_rad: np.ndarray, c: np.ndarray) -> np.ndarray:
    """d theta / d c (n, len(c)): central differences."""
    cols = []
    for k in range(c.size):
        step = np.zeros_like(c)
        step[k] = STEP * max(1.0, abs(c[k]))
        cols.append((_inclinations(robot, q_rad, c + step) - _inclinations(robot, q_rad, c - step))
                    / (2 * step[k]))
    return np.stack(cols, axis=1)


def _force_model(robot: RobotModel, calibration: Calibration, q_rad: np.ndarray):
    """At a rest at ``q_rad``: the in-plane specific force (n, 2) [m/s^2] the solution predicts
    (the acc factor without its bias-instability state) and its Jacobian (2 n, values)."""
    n, g = robot.n_links, robot.gravity_m_s2
    x = _vector(calibration)
    b, d, c = _parts(x, n)
    theta = _inclinations(robot, q_rad, c)
    angle = theta + d
    force = g * np.stack([np.sin(angle), np.cos(angle)], axis=1) + b
    d_force = g * np.stack([np.cos(angle), -np.sin(angle)], axis=1)  # per unit of angle
    J = np.zeros((n, 2, x.size))
    dtheta = _inclination_jacobian(robot, q_rad, c)
    for i in range(n):
        J[i, :, 4 * i:4 * i + 2] = np.eye(2)
        J[i, :, 4 * i + 2] = d_force[i]
        J[i, :, 4 * n:4 * n + c.size] = np.outer(d_force[i], dtheta[i])
    return force, J.reshape(2 * n, x.size)


def prediction_test(calibration: Calibration, robot: RobotModel, rest: Rest,
                    params: CalibrationParams) -> str | None:
    """Test 3 (module docstring) at ``rest``, a rest the solution was not solved on."""
    n, spec = robot.n_links, params.imu
    force, J = _force_model(robot, calibration, rest.q_rad)
    noise = (math.hypot(spec.acc_vrw_m_s_sqrt_s / math.sqrt(rest.effective_s), params.rest_floor_m_s2) ** 2
             + (spec.acc_bias_instability_m_s2 / 0.617) ** 2)
    cov = J @ calibration.covariance @ J.T + noise * np.eye(2 * n)
    e = (rest.f_link_m_s2 - force).ravel()
    distance, bound = float(e @ np.linalg.solve(cov, e)), chi2_bound(2 * n, params)
    if distance <= bound:
        return None
    worst = int(np.argmax(np.abs(e) / np.sqrt(np.diag(cov)))) // 2
    return (f"it does not predict the rest at t = {rest.t0_s:.1f}-{rest.t1_s:.1f} s: chi-square "
            f"{distance:.1f} over {2 * n} (bound {bound:.1f}), IMU {worst + 1}'s specific force "
            f"{np.linalg.norm(rest.f_link_m_s2[worst] - force[worst]) * 1e3:.2f} mm/s^2 off")


def eq4_terms(robot: RobotModel, calibration: Calibration, q_rad: np.ndarray) -> np.ndarray:
    """The Jacobian (2 n, values) of the terms of eq (4) the calibration changes at ``q_rad``:
    per link the static inclination offset theta_i - Q_i of the mechanics, and the accelerometer's
    correction d_i + (b_x cos theta_i - b_y sin theta_i) / g (pose_test)."""
    n, g = robot.n_links, robot.gravity_m_s2
    x = _vector(calibration)
    _, _, c = _parts(x, n)
    theta = _inclinations(robot, q_rad, c)
    J = np.zeros((n, 2, x.size))
    J[:, 0, 4 * n:4 * n + c.size] = _inclination_jacobian(robot, q_rad, c)
    for i in range(n):
        J[i, 1, 4 * i:4 * i + 3] = [math.cos(theta[i]) / g, -math.sin(theta[i]) / g, 1.0]
    return J.reshape(2 * n, x.size)


def pose_test(calibration: Calibration, robot: RobotModel, q_rad: np.ndarray,
              params: CalibrationParams) -> str | None:
    """Test 4 (module docstring) at the encoder angles ``q_rad``."""
    J = eq4_terms(robot, calibration, q_rad)
    prior = np.array(list(calibration.prior_sigma.values()))
    posterior = np.sqrt(np.einsum("ij,jk,ik->i", J, calibration.covariance, J))
    before = np.sqrt((J * prior) ** 2 @ np.ones(prior.size))
    r = params.undetermined_ratio
    ratio = np.divide(posterior, before, out=np.zeros_like(before), where=before > NEGLIGIBLE_RAD)
    bad = np.flatnonzero(ratio > r / math.sqrt(1.0 + r * r))
    if not bad.size:
        return None
    terms = ("static inclination offset", "accelerometer correction")
    worst = int(bad[np.argmax(ratio[bad])])
    return (f"undetermined at the pose q = {np.round(np.degrees(q_rad), 1).tolist()} deg: link "
            f"{worst // 2 + 1}'s {terms[worst % 2]} is known to {ratio[worst]:.2f} of its prior "
            f"1-sigma ({math.degrees(posterior[worst]) * 1e3:.1f} of "
            f"{math.degrees(before[worst]) * 1e3:.1f} mdeg)")


__all__ = ["chi2_bound", "eq4_terms", "fit_test", "pose_test", "prediction_test", "prior_test"]
