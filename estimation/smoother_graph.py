"""The smoother's factor graph: keys, and the factors of each keyframe (``GraphBuilder``).

The variables and factors are those of ``estimation.smoother``'s docstring; this module builds
them from ``estimation.smoother_keyframes.Keyframe`` s and the robot's mechanics, for the online
window and the batch alike. Every factor is linear in the variables; the linear ones with several
keys are ``LinearContainerFactor(JacobianFactor)`` (no Python callback in the solver), the rest
built-in ``PriorFactorDouble`` / ``BetweenFactorDouble``; only the Huber kernel makes the
problem nonlinear.
"""

from __future__ import annotations

import itertools
import math
import operator
from typing import TYPE_CHECKING

import gtsam
import numpy as np
from gtsam import symbol_shorthand

from estimation.robot import RobotModel
from estimation.smoother_keyframes import Keyframe
from estimation.statics import sag_matrix

if TYPE_CHECKING:
    from estimation.smoother import SmootherParams

THETA, BIAS, DEFLECTION, ACC_BIAS = range(4)
"""Variable kinds per link and keyframe."""

KIND_SYMBOLS = (symbol_shorthand.T, symbol_shorthand.B, symbol_shorthand.D, symbol_shorthand.G)
"""The gtsam symbol of each kind of per-keyframe variable: theta (t), gyro bias (b), deflection
beyond the pose model (d), the accelerometer bias seen as an angle (g)."""


def key(k: int, link: int, kind: int, n: int) -> int:
    """Key of variable ``kind`` of ``link`` at keyframe ``k``: its kind's symbol, index k n + link."""
    return KIND_SYMBOLS[kind](k * n + link)


def acc_bias_key(link: int, axis: int) -> int:
    """Key of the turn-on bias beta of ``link`` along its link-frame ``axis`` (0: x, 1: y):
    symbol a, index 2 link + axis."""
    return symbol_shorthand.A(2 * link + axis)


def keyframe_of(key_: int, n: int) -> int | None:
    """The keyframe of a per-keyframe variable's key; None for a turn-on bias (of every keyframe)."""
    symbol = gtsam.Symbol(key_)
    return None if symbol.chr() == gtsam.Symbol(acc_bias_key(0, 0)).chr() else symbol.index() // n


Start = list[tuple[float, float]]
"""Per variable kind THETA, BIAS, DEFLECTION of one link: (mean, 1-sigma) of its prior."""


class GraphBuilder:
    """The factors of keyframes for one robot: its pose model m(q) (``estimation.statics``) and
    the prior of the turn-on bias beta (the datasheet's repeatability, or a calibration's 1-sigma
    plus the bias instability since)."""

    def __init__(self, robot: RobotModel, params: SmootherParams) -> None:
        self.params = params
        self.n = n = robot.n_links
        self._g = robot.gravity_m_s2
        self._model = sag_matrix(robot) if robot.mechanics is not None else None
        self._model_rows = self._model.tolist() if self._model is not None else None
        sigma = (robot.calibration or {}).get("sigma", {})
        names = [[f"imu{i + 1}.acc_bias_{a}_m_s2" for a in "xy"] for i in range(n)]
        self._beta_sigma = [[(math.hypot(sigma[k], params.acc_bias_instability_m_s2) if k in sigma
                              else params.acc_bias_m_s2) / self._g for k in row] for row in names]

    # -- pose model --------------------------------------------------------------------------------

    def model_deflection(self, q: np.ndarray) -> np.ndarray:
        """m(q): the mechanics' static deflection dq (..., n) [rad] (eq 4 on ``statics``)."""
        q = np.asarray(q, dtype=float)
        if self._model is None:
            return np.zeros_like(q)
        S = np.cos(np.cumsum(q, axis=-1)) @ self._model.T
        return np.diff(S, axis=-1, prepend=0.0)

    def model_floats(self, q: list[float]) -> list[float]:
        """``model_deflection`` of one pose in Python floats (the streaming path)."""
        if self._model_rows is None:
            return [0.0] * self.n
        cosines = [math.cos(x) for x in itertools.accumulate(q)]
        S = [sum(map(operator.mul, row, cosines)) for row in self._model_rows]
        return [S[0]] + [S[i] - S[i - 1] for i in range(1, self.n)]

    # -- factors -----------------------------------------------------------------------------------

    def default_start(self, kf: Keyframe) -> list[Start]:
        """Per link the priors of a graph's first keyframe ``kf``: theta from the accelerometer
        (the encoder chain and the pose model without one), b zero, d zero within the pose
        model's error."""
        p = self.params
        model = self.model_floats(kf.q)
        out = []
        for i in range(self.n):
            theta0 = kf.z[i] if kf.z[i] is not None else sum(kf.q[:i + 1]) + sum(model[:i + 1])
            sd = math.hypot(p.static_initial_rad, p.static_model_error * model[i])
            out.append([(theta0, 0.1), (0.0, p.gyro_bias_initial_rad_s), (0.0, sd)])
        return out

    def prior_factors(self, kf: Keyframe, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                      k: int, start: list[Start] | None = None) -> list[list[float]]:
        """Priors of keyframe ``k`` (the graph's first): theta, b and d from ``start``
        (``default_start`` if None), the turn-on bias beta; gamma tied to beta. Returns k's
        initial values."""
        n = self.n
        start = start if start is not None else self.default_start(kf)
        first = []
        for i in range(n):
            priors = [(key(k, i, kind, n), *start[i][kind]) for kind in (THETA, BIAS, DEFLECTION)]
            priors += [(acc_bias_key(i, axis), 0.0, self._beta_sigma[i][axis]) for axis in (0, 1)]
            for k_, mean, sigma in priors:
                graph.add(gtsam.PriorFactorDouble(k_, mean, _sigma(sigma)))
                values.insert(k_, mean)
            values.insert(key(k, i, ACC_BIAS, n), 0.0)
            self._tie_acc_bias(graph, k, i, start[i][THETA][0])
            first.append([start[i][THETA][0], start[i][BIAS][0], start[i][DEFLECTION][0], 0.0])
        return first

    def _tie_acc_bias(self, graph: gtsam.NonlinearFactorGraph, k: int, i: int, theta: float) -> None:
        """gamma_k + cos(theta) beta_x - sin(theta) beta_y = 0: the turn-on bias (beta_x,
        beta_y) = b / g, fixed in the IMU, seen as an inclination error at the link's angle."""
        n = self.n
        coefficients = {key(k, i, ACC_BIAS, n): 1.0, acc_bias_key(i, 0): math.cos(theta),
                        acc_bias_key(i, 1): -math.sin(theta)}
        graph.add(_linear(coefficients, 0.0, self.params.acc_bias_instability_m_s2 / self._g,
                          dict.fromkeys(coefficients, 0.0)))

    def factors(self, kf: Keyframe, k: int, guess: list[list[float]],
                graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> list[list[float]]:
        """Factors linking keyframe k-1 to keyframe k (``kf``) and k's own; initial values of k
        from ``guess`` (per link [theta, b, d, gamma] at k-1). Returns k's initial values."""
        p, n = self.params, self.n
        model = self.model_floats(kf.q)
        new = []
        for i in range(n):
            theta, b, d, gamma = guess[i]
            dt = kf.dt
            th_k = theta + kf.gyro[i] - b * dt
            K = [key(k, i, kind, n) for kind in range(4)]
            P = [key(k - 1, i, kind, n) for kind in range(4)]
            var_gyro = p.gyro_arw_rad_sqrt_s**2 * dt + coast_variance(p, kf, i)
            graph.add(_linear({P[THETA]: -1.0, K[THETA]: 1.0, P[BIAS]: dt}, kf.gyro[i],
                              math.sqrt(max(var_gyro, 1e-18)), {P[THETA]: theta, K[THETA]: th_k, P[BIAS]: b}))
            graph.add(gtsam.BetweenFactorDouble(P[BIAS], K[BIAS], 0.0, _sigma(
                p.gyro_bias_rw_rad_s_sqrt_s * math.sqrt(dt))))
            d_var = p.static_rw_rad_sqrt_s**2 * dt + p.static_pose_rad_sqrt_s**2 * kf.speed2_dt
            graph.add(gtsam.BetweenFactorDouble(P[DEFLECTION], K[DEFLECTION], 0.0, _sigma(math.sqrt(d_var))))
            self._tie_acc_bias(graph, k, i, th_k)
            if kf.z[i] is not None:
                graph.add(gtsam.BetweenFactorDouble(K[ACC_BIAS], K[THETA], kf.z[i], self._acc_noise(kf, i)))
            if kf.speed2_max > p.static_rest_speed_rad_s**2:
                new.append(_insert(values, K, th_k, b, d, gamma))
                continue
            var_dyn = (p.dynamic_rest_rad**2 + p.inertial_deflection_s2**2 * kf.accel2
                       + p.vibration_deflection_s**2 * kf.bending2[i])
            parent = {key(k, i - 1, THETA, n): -1.0} if i else {}
            lin = {K[THETA]: th_k, K[DEFLECTION]: d}
            if i:
                lin[key(k, i - 1, THETA, n)] = new[i - 1][0]
            graph.add(_linear({K[THETA]: 1.0, K[DEFLECTION]: -1.0, **parent}, kf.q[i] + model[i],
                              math.sqrt(var_dyn), lin))
            new.append(_insert(values, K, th_k, b, d, gamma))
        return new

    def _acc_noise(self, kf: Keyframe, i: int) -> gtsam.noiseModel.Base:
        """The accelerometer factor's noise: the samples' spread over their count, the
        compensation error, the vibration the gyro sees and the tracked disturbance (coloured
        over ``disturbance_correlation_s``); Huber-robust with ``huber_k`` > 0."""
        p = self.params
        vibration = p.vibration_acceleration_s**2 * kf.bending2[i]
        var_z = (kf.z_var[i] / kf.count[i] + p.compensation_error**2 * kf.a_joint2[i] / self._g**2
                 + vibration + 2.0 * p.disturbance_correlation_s / kf.dt * kf.disturbance[i])
        noise = _sigma(math.sqrt(var_z))
        if p.huber_k > 0:
            huber = gtsam.noiseModel.mEstimator.Huber.Create(p.huber_k)
            noise = gtsam.noiseModel.Robust.Create(huber, noise)
        return noise

    def batch_graph(self, keyframes: list[Keyframe]) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
        """The whole recording's graph and its initial values (forward gyro integration)."""
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        guess = self.prior_factors(keyframes[0], graph, values, 0)
        for k in range(1, len(keyframes)):
            guess = self.factors(keyframes[k], k, guess, graph, values)
        return graph, values


def coast_variance(params: SmootherParams, kf: Keyframe, i: int) -> float:
    """What the encoders standing in for link i's gyro add to keyframe ``kf``'s gyro integral
    [rad^2]. The encoders miss the link's bending: a gap of tau loses its bending rate times tau.
    Inside a keyframe with gyro samples on both sides, that rate is the keyframe's own RMS bending
    rate (``bending2``), so a gap of a few samples costs (rate tau)^2, not the coasting density's
    random walk (which for 2 ms would add 4000 times the keyframe's gyro noise and loosen the
    chain as if the gyro were lost); a whole keyframe coasted has no such measure and takes the
    random walk, which also caps the bending bound."""
    coast = kf.coast_s[i]
    walk = params.coast_rad_sqrt_s**2 * coast
    if coast >= kf.dt:
        return walk
    return min(walk, kf.bending2[i] * coast * coast)


def _insert(values: gtsam.Values, keys: list[int], *guess: float) -> list[float]:
    for k_, value in zip(keys, guess, strict=True):
        values.insert(k_, value)
    return list(guess)


def _sigma(s: float) -> gtsam.noiseModel.Base:
    return gtsam.noiseModel.Isotropic.Sigma(1, s)


def _linear(coefficients: dict[int, float], rhs: float, sigma: float, at: dict[int, float]):
    """sum_j c_j x_j = rhs with noise sigma, as a LinearContainerFactor linearised at ``at``."""
    keys = list(coefficients)
    residual = rhs - sum(coefficients[k_] * at[k_] for k_ in keys)
    args = [x for k_ in keys for x in (k_, np.array([[coefficients[k_]]]))]
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma]))
    jf = gtsam.JacobianFactor(*args, np.array([residual]), noise)
    lin = gtsam.Values()
    for k_ in keys:
        lin.insert(k_, at[k_])
    return gtsam.LinearContainerFactor(jf, lin)
