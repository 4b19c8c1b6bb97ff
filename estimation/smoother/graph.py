"""The smoother's factor graph: keys, and the factors of each keyframe (``GraphBuilder``).

The variables and factors are those of ``estimation.smoother``'s docstring; this module builds
them from ``estimation.smoother.keyframes.Keyframe`` s and the robot's mechanics, for the online
window and the batch alike. Every factor is linear in the variables; the linear ones with several
keys are ``LinearContainerFactor(JacobianFactor)`` (no Python callback in the solver), the rest
built-in ``PriorFactorDouble`` / ``BetweenFactorDouble``; only the Huber kernel makes the
problem nonlinear.
"""

from __future__ import annotations

import itertools
import math
import operator
from dataclasses import dataclass
from typing import NamedTuple

import gtsam
import numpy as np
from gtsam import symbol_shorthand

from flexsag.estimation.robot import RobotModel
from flexsag.estimation.smoother.keyframes import Keyframe, Keyframes
from flexsag.estimation.smoother.params import SmootherParams
from flexsag.estimation.statics import sag_matrix, sag_relative_sigma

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
        self._model_error = sag_relative_sigma(robot, params.static_model_error)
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
            sd = math.hypot(p.static_initial_rad, self._model_error * model[i])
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

    def sigmas(self, kf: Keyframe | Keyframes) -> Sigmas:
        """The factors' 1-sigma of one keyframe (arrays (n,)) or many ((K, n))."""
        p = self.params
        dt, speed2_dt = np.asarray(kf.dt)[..., None], np.asarray(kf.speed2_dt)[..., None]
        coast_s, bending2 = np.asarray(kf.coast_s, dtype=float), np.asarray(kf.bending2, dtype=float)
        coast = coast_variance(p, dt, coast_s, bending2, np.asarray(kf.bending_accel2, dtype=float))
        gyro = np.sqrt(np.maximum(p.gyro_arw_rad_sqrt_s**2 * dt + coast, 1e-18))
        static = np.sqrt(p.static_rw_rad_sqrt_s**2 * dt + p.static_pose_rad_sqrt_s**2 * speed2_dt)
        static = np.broadcast_to(static, gyro.shape)
        ringing2 = np.asarray(kf.ringing2, dtype=float)
        chain = np.sqrt(p.dynamic_rest_rad**2 + p.inertial_deflection_s2**2 * np.asarray(kf.accel2)[..., None]
                        + p.vibration_deflection_s**2 * ringing2)
        count = np.maximum(np.asarray(kf.count), 1)
        # the samples' spread over their count, the compensation error, the vibration the gyro
        # sees and the tracked disturbance (coloured over disturbance_correlation_s)
        var_z = (np.asarray(kf.z_var) / count + p.compensation_error**2 * np.asarray(kf.a_joint2) / self._g**2
                 + p.vibration_acceleration_s**2 * ringing2
                 + 2.0 * p.disturbance_correlation_s / dt * np.asarray(kf.disturbance))
        bias = np.broadcast_to(p.gyro_bias_rw_rad_s_sqrt_s * np.sqrt(dt), gyro.shape)
        return Sigmas(gyro, bias, static, np.sqrt(var_z), chain)

    def at_rest(self, kf: Keyframe | Keyframes):
        """Whether the keyframe interval's joint speed stayed below ``static_rest_speed_rad_s``
        (the chain factor holds)."""
        return np.asarray(kf.speed2_max) <= self.params.static_rest_speed_rad_s**2

    def factors(self, kf: Keyframe, k: int, guess: list[list[float]],
                graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> list[list[float]]:
        """Factors linking keyframe k-1 to keyframe k (``kf``) and k's own; initial values of k
        from ``guess`` (per link [theta, b, d, gamma] at k-1). Returns k's initial values."""
        n = self.n
        model = self.model_floats(kf.q)
        sigma = self.sigmas(kf)
        at_rest = bool(self.at_rest(kf))
        new = []
        for i in range(n):
            theta, b, d, gamma = guess[i]
            dt = kf.dt
            th_k = theta + kf.gyro[i] - b * dt
            K = [key(k, i, kind, n) for kind in range(4)]
            P = [key(k - 1, i, kind, n) for kind in range(4)]
            graph.add(_linear({P[THETA]: -1.0, K[THETA]: 1.0, P[BIAS]: dt}, kf.gyro[i], float(sigma.gyro[i]),
                              {P[THETA]: theta, K[THETA]: th_k, P[BIAS]: b}))
            graph.add(gtsam.BetweenFactorDouble(P[BIAS], K[BIAS], 0.0, _sigma(float(sigma.bias[i]))))
            graph.add(gtsam.BetweenFactorDouble(P[DEFLECTION], K[DEFLECTION], 0.0,
                                                _sigma(float(sigma.static[i]))))
            self._tie_acc_bias(graph, k, i, th_k)
            if kf.z[i] is not None:
                graph.add(gtsam.BetweenFactorDouble(K[ACC_BIAS], K[THETA], kf.z[i],
                                                    self._acc_noise(sigma.acc[i])))
            if not at_rest:
                new.append(_insert(values, K, th_k, b, d, gamma))
                continue
            parent = {key(k, i - 1, THETA, n): -1.0} if i else {}
            lin = {K[THETA]: th_k, K[DEFLECTION]: d}
            if i:
                lin[key(k, i - 1, THETA, n)] = new[i - 1][0]
            graph.add(_linear({K[THETA]: 1.0, K[DEFLECTION]: -1.0, **parent}, kf.q[i] + model[i],
                              float(sigma.chain[i]), lin))
            new.append(_insert(values, K, th_k, b, d, gamma))
        return new

    def _acc_noise(self, sigma: float) -> gtsam.noiseModel.Base:
        """The accelerometer factor's noise (``sigmas``); Huber-robust with ``huber_k`` > 0."""
        noise = _sigma(float(sigma))
        if self.params.huber_k > 0:
            huber = gtsam.noiseModel.mEstimator.Huber.Create(self.params.huber_k)
            noise = gtsam.noiseModel.Robust.Create(huber, noise)
        return noise

    def batch_system(self, keyframes: Keyframes) -> BatchSystem:
        """The factors of ``batch_graph`` as whitened linear rows, in bulk: the same factors,
        the same linearisation of the turn-on bias' projection (the forward gyro integration
        from the first keyframe's priors), for ``estimation.smoother.batch``."""
        n, m = self.n, 4 * self.n
        start = self.default_start(keyframes.keyframe(0))
        first = np.zeros((ROWS * n, m + 2 * n + 1))
        for i in range(n):
            for kind in (THETA, BIAS, DEFLECTION):
                mean, sd = start[i][kind]
                first[ROWS * i + kind, [4 * i + kind, -1]] = 1.0 / sd, mean / sd
            for axis in (0, 1):
                first[ROWS * i + 3 + axis, m + 2 * i + axis] = 1.0 / self._beta_sigma[i][axis]
            self._tie_rows(first[ROWS * i + 5], 4 * i + ACC_BIAS, m + 2 * i, start[i][THETA][0])
        kf = keyframes[1:]
        theta0, b0 = (np.array([link[kind][0] for link in start]) for kind in (THETA, BIAS))
        guess = theta0 + np.cumsum(kf.gyro - b0 * kf.dt[:, None], axis=0)
        sigma = self.sigmas(kf)
        rest = self.at_rest(kf)
        target = kf.q + self.model_deflection(kf.q)
        one = np.ones_like(kf.dt)
        steps = np.zeros((len(kf), ROWS * n, 2 * m + 2 * n + 1))
        for i in range(n):
            prev, cur = [4 * i + kind for kind in range(4)], [m + 4 * i + kind for kind in range(4)]
            row = steps[:, ROWS * i:ROWS * (i + 1)]
            _put(row[:, GYRO], [prev[THETA], cur[THETA], prev[BIAS], -1], [-one, one, kf.dt, kf.gyro[:, i]],
                 sigma.gyro[:, i])
            _put(row[:, BIAS_WALK], [prev[BIAS], cur[BIAS]], [-one, one], sigma.bias[:, i])
            _put(row[:, STATIC_WALK], [prev[DEFLECTION], cur[DEFLECTION]], [-one, one], sigma.static[:, i])
            self._tie_rows(row[:, TIE], cur[ACC_BIAS], 2 * m + 2 * i, guess[:, i])
            has_z = np.isfinite(kf.z[:, i])
            _put(row[:, ACC], [cur[THETA], cur[ACC_BIAS], -1], [one, -one, np.where(has_z, kf.z[:, i], 0.0)],
                 np.where(has_z, sigma.acc[:, i], np.inf))
            parent = ([m + 4 * (i - 1) + THETA], [-one]) if i else ([], [])
            _put(row[:, CHAIN], [cur[THETA], cur[DEFLECTION], -1, *parent[0]],
                 [one, -one, target[:, i], *parent[1]], np.where(rest, sigma.chain[:, i], np.inf))
        robust = np.zeros(steps.shape[:2], bool)
        robust[:, ACC::ROWS] = np.isfinite(kf.z)
        return BatchSystem(first, steps, robust, self.params.huber_k)

    def _tie_rows(self, row: np.ndarray, gamma: int, beta: int, theta) -> None:
        """The whitened row (rows) of ``_tie_acc_bias`` at inclination ``theta``: columns
        ``gamma`` and ``beta``, ``beta`` + 1."""
        sd = self.params.acc_bias_instability_m_s2 / self._g
        row[..., gamma] = 1.0 / sd
        row[..., beta] = np.cos(theta) / sd
        row[..., beta + 1] = -np.sin(theta) / sd

    def batch_graph(self, keyframes: Keyframes) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
        """The whole recording's graph in GTSAM and its initial values (forward gyro
        integration): the factors of the online path, the reference ``batch_system`` is
        checked against."""
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        guess = self.prior_factors(keyframes.keyframe(0), graph, values, 0)
        for k in range(1, len(keyframes)):
            guess = self.factors(keyframes.keyframe(k), k, guess, graph, values)
        return graph, values


ROWS = 6
"""Rows per link and keyframe of the batch system, in this order:"""
GYRO, BIAS_WALK, STATIC_WALK, TIE, ACC, CHAIN = range(ROWS)
"""the gyro between keyframes, the bias and deflection random walks, the turn-on bias' tie, the
accelerometer (a zero row without a sample) and the chain (a zero row in motion); a first
keyframe's rows are the priors of theta, b, d, beta_x, beta_y and the tie."""


@dataclass(frozen=True)
class BatchSystem:
    """A recording's factors as whitened linear rows [coefficients | right-hand side]; per
    keyframe k the variables x_k = (theta, b, d, gamma) per link (column 4 link + kind) and the
    turn-on biases beta (2 per link)."""

    first: np.ndarray
    """(ROWS n, 4n + 2n + 1): the first keyframe's priors, on [x_0 | beta | rhs]."""
    steps: np.ndarray
    """(K - 1, ROWS n, 4n + 4n + 2n + 1): keyframe k's factors, on [x_{k-1} | x_k | beta | rhs]."""
    robust: np.ndarray
    """(K - 1, ROWS n): the rows under the Huber kernel (the accelerometer's)."""
    huber_k: float
    """The kernel's threshold on the whitened residual; 0: no kernel."""


class Sigmas(NamedTuple):
    """The 1-sigma of each keyframe factor per link [rad, rad/s]: gyro between keyframes, gyro
    bias and static deflection random walks, accelerometer, chain (eq 4)."""

    gyro: np.ndarray
    bias: np.ndarray
    static: np.ndarray
    acc: np.ndarray
    chain: np.ndarray


def coast_variance(params: SmootherParams, dt, coast_s, bending2, bending_accel2):
    """What the encoders and the held bending rate (``smoother.keyframes``) standing in for a
    link's gyro add to a keyframe's gyro integral [rad^2] (arrays broadcast). Inside a keyframe
    with gyro samples on both sides, a gap of tau (the keyframe's coasted time) misses what the
    bending rate changed by while it was held, (accel tau^2 / 2)^2 with the keyframe's bending
    acceleration (``bending_accel2``), and past ``coast_hold_s`` the rate itself, its RMS
    (``bending2``) times the time beyond; without an acceleration yet (the first keyframes), the
    whole rate, (rate tau)^2. Not the coasting density's random walk (which for 2 ms would add
    4000 times the keyframe's gyro noise and loosen the chain as if the gyro were lost); a whole
    keyframe coasted has no such measure and takes the random walk, which also caps the rest."""
    walk = params.coast_rad_sqrt_s**2 * coast_s
    beyond = np.maximum(0.0, coast_s - params.coast_hold_s)
    with np.errstate(invalid="ignore"):
        held = np.where(np.isfinite(bending_accel2), bending_accel2 * coast_s**4 / 4.0 + bending2 * beyond**2,
                        bending2 * coast_s * coast_s)
    return np.where(coast_s >= dt, walk, np.minimum(walk, held))


def _put(rows: np.ndarray, columns: list[int], coefficients: list[np.ndarray], sigma: np.ndarray) -> None:
    """Whitened rows (K, columns): ``coefficients`` (each (K,)) over ``sigma`` (K,); a row of
    infinite sigma (a factor a keyframe does not have) stays zero."""
    rows[:, columns] = np.stack(coefficients, axis=1) / sigma[:, None]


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
