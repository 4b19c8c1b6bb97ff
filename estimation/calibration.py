"""Calibration of the arm a user really has, from rests and the moves between them (GTSAM batch).

Per IMU i the unknowns are the in-plane accelerometer bias b_i (2, in the nominal link frame
[m/s^2]), the mounting rotation d_i about the joint axis [rad] and the gyro bias about it
[rad/s]; for the arm a compliance scale per link and per joint (nominal EI / EI and nominal k / k)
and the payload [kg]; with a tracker, its registration ``base_T_tracker`` and the target mount.

At a rest the encoders give q, the mechanics' static shape (``estimation.statics``, second order)
the inclination of IMU i's beam section, theta_i = Q_i + dq_1 + .. + dq_i (eq 4), and its
accelerometer, averaged, reads in the nominal link frame

    f_i = g [sin(theta_i + d_i), cos(theta_i + d_i)] + b_i + x_i(t)               (acc factor)

(an IMU turned by d_i about the joint axis reads the inclination theta_i + d_i; its calibrated
``link_R_imu`` is Rz(d_i) times the nominal one)

with x_i the bias instability (first-order Gauss-Markov states per rest, as ``sensors.models``
draws it). Across the moves the gyro integral, averaged over each rest, changes by the change of
theta_i plus the gyro bias times the time between the rests' centres (gyro factor, one per IMU and
recording, its angle-random-walk covariance exact for window means of a Wiener process): neither
bias nor mount enters, so the moves pin the mechanics while the rests' spread of inclinations
separates b_i (a sinusoid of theta_i) from d_i (a constant). The tracker adds the target position,
``base_T_tracker^-1`` of the target on the sagging arm, at each rest.

Everything is one ``gtsam.NonlinearFactorGraph`` solved by Levenberg-Marquardt, with priors at the
nominal values and the data sheet's spreads; ``gtsam.Marginals`` gives each value's 1-sigma, and
the ratio of that to the prior's says what these data determine (``Observability``).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, C, G, M, P, T, X
from scipy import signal

from flexsag.estimation import statics
from flexsag.estimation.interface import FrameBatch
from flexsag.estimation.kinematics import (
    deflected_point_pose,
    link_axial,
    link_in_plane,
    target_position,
    unbiased_acc,
)
from flexsag.estimation.robot import Mechanics, RobotModel
from flexsag.estimation.specs import STIM300, Stim300Spec, at960_sigma_m


class CalibrationError(ValueError):
    """Data a calibration cannot use; the message names the recording and what is wrong."""


@dataclass(frozen=True)
class CalibrationParams:
    """Rest detection, noise and prior settings (SI units)."""

    rest_rate_rad_s: float = 1e-3
    """A rest: every joint slower than this (reference rates, or the encoders' derivative)."""
    min_rest_s: float = 3.0
    """Shortest rest used."""
    settle_s: float = 1.5
    """Skipped at the start of each rest (the arm rings down after a move)."""
    max_rest_s: float = 10.0
    """A rest ends this long after its still stretch began: what a longer one adds is white
    noise below the bias instability, and a stream uses the rest while the arm still stands."""
    acc_bias_correlation_s: float = 200.0
    """Correlation time of the accelerometer bias instability (as ``sensors.models`` draws it)."""
    rest_floor_m_s2: float = 1e-4
    """Added to the white-noise sigma of a rest's mean specific force: residual ringing."""
    tracker_floor_m: float = 10e-6
    """Added to the AT960 sigma of a rest's mean target position: residual ringing, the shape."""
    compliance_sigma: float = 0.3
    """Prior 1-sigma of each compliance scale (nominal mechanics within 10-30 %)."""
    payload_sigma: float = 0.5
    """Prior 1-sigma of the payload, relative to the nominal (at least 1 kg)."""
    mount_sigma_rad: float = math.radians(1.0)
    """Prior 1-sigma of a mounting rotation."""
    target_sigma_m: float = 5e-3
    """Prior 1-sigma of each target-mount coordinate."""
    prior_widening: float = 1.0
    """Multiplies the prior sigmas of the identified values (not the bias-instability process):
    > 1 lets the data alone decide (a noise-free test uses 1e5)."""
    undetermined_ratio: float = 0.5
    """A value whose posterior sigma exceeds this fraction of its prior's is undetermined."""
    imu: Stim300Spec = STIM300
    """The IMUs' noise figures (``estimation.specs``): white noise, turn-on spreads and the
    accelerometer bias instability the rests' Gauss-Markov states follow."""
    ringing_band_hz: tuple[float, float] = (0.3, 30.0)
    """The band searched for ringing left in a rest (``rest_ringing``): the arm's modes."""
    test_level: float = 1e-3
    """False-alarm probability of each chi-square test of an online solution
    (``estimation.calibration_checks``)."""
    max_rests: int = 16
    """The online calibration solves on at most this many rests: the newest and those whose
    poses differ most (``estimation.online_calibration``), so that a solve's cost is bounded."""


def rest_weights(t_s: np.ndarray, t0_s: float, t1_s: float) -> np.ndarray:
    """Hann weights over a rest [t0, t1] at stamps ``t_s``, summing to 1. A rest's means are taken
    with them: the arm's residual ringing, a decaying sinusoid of a dozen periods in a rest, leaks
    into a plain mean as its amplitude over 2 pi periods (several mg at an IMU after a fast move),
    into a Hann-weighted one about a thousand times less."""
    w = np.sin(np.pi * np.clip((np.asarray(t_s) - t0_s) / (t1_s - t0_s), 0.0, 1.0)) ** 2
    return w / w.sum()


HANN_GRID = np.linspace(0.0, 1.0, 2001)
_HANN_W = rest_weights(HANN_GRID, 0.0, 1.0)
HANN_SELF = float(_HANN_W @ np.minimum.outer(HANN_GRID, HANN_GRID) @ _HANN_W)
"""E[min(u, v)] for u, v drawn with Hann weights on [0, 1]: the variance of a Hann-weighted mean
over [a, a + L] of a unit Wiener process is a + L * HANN_SELF (a uniform mean's: a + L / 3)."""


@dataclass(frozen=True)
class Rest:
    """One rest of one recording: its window [s], weighted mean time (``rest_weights``), mean
    encoder angles (n,), per IMU the weighted mean specific force (n, 2) in the nominal link frame
    and its effective averaging time (the sample period over sum w^2) [s], the weighted mean gyro
    integral about each joint
    axis (n,) [rad], and the tracker's weighted mean target position (3,) in its frame with its
    effective sample count (None without a tracker)."""

    recording: int
    t0_s: float
    t1_s: float
    t_mean_s: float
    q_rad: np.ndarray
    f_link_m_s2: np.ndarray
    effective_s: float
    gyro_angle_rad: np.ndarray
    tracker_p_m: np.ndarray | None = None
    tracker_samples: float = 0.0
    ringing_rad: float = 0.0
    """``rest_ringing``: the largest inclination swing left in the rest [rad], and its frequency
    [Hz]."""
    ringing_hz: float = math.nan

    def rings(self, params: CalibrationParams, gravity_m_s2: float) -> bool:
        """Whether the arm still rings in the rest: over a swing of amplitude a about theta the
        mean of cos(theta + a sin wt) is J0(a) cos(theta), about (1 - a^2 / 4) cos(theta), so the
        rest's mean specific force is off the static one by g a^2 / 4, more than the
        ``rest_floor_m_s2`` its factor allows once a exceeds 2 sqrt(floor / g) (0.37 deg)."""
        return self.ringing_rad > 2.0 * math.sqrt(params.rest_floor_m_s2 / gravity_m_s2)


def find_rests(fb: FrameBatch, robot: RobotModel, recording: int = 0,
               params: CalibrationParams = CalibrationParams(),
               tracker: tuple[np.ndarray, np.ndarray] | None = None) -> list[Rest]:
    """The rests of one recording's frames: every stretch of at least ``min_rest_s`` where all
    joints are slower than ``rest_rate_rad_s``, from ``settle_s`` after its start to its end or
    ``max_rest_s`` after its start; samples with an invalid IMU are left out. ``tracker``:
    (t_s, p_m) of the tracker in its frame. ``RestCollector`` finds the same in a stream."""
    still = is_still(fb.qd, params)
    edges = np.flatnonzero(np.diff(np.r_[0, still.astype(int), 0]))
    gyro_angle, f_link, acc_ok, _ = rest_signals(robot, fb.t, fb.qd, fb.gyro, fb.acc, fb.valid)
    rests = []
    for start, stop in zip(edges[::2], edges[1::2], strict=True):
        window = rest_length(fb.t[start:stop], params)
        if window is None:
            continue
        inside = slice(start, start + window)
        rest = rest_of_window(recording, fb.t[inside], fb.q[inside], f_link[inside], gyro_angle[inside],
                              acc_ok[inside], fb.t[start] + params.settle_s, params, tracker)
        if rest is not None:
            rests.append(rest)
    return rests


def is_still(qd_rad_s: np.ndarray, params: CalibrationParams) -> np.ndarray:
    """Per frame: every joint slower than ``rest_rate_rad_s`` (reference rates, or the encoders'
    derivative)."""
    return np.all(np.abs(qd_rad_s) < params.rest_rate_rad_s, axis=-1)


def rest_signals(robot: RobotModel, t_s, qd_rad_s, gyro_rad_s, acc_m_s2, valid,
                 carry: tuple[float, np.ndarray, np.ndarray] | None = None):
    """What rests are made of, per frame (N frames): the gyro angle about each joint axis (N, n)
    [rad] (``integrate_gyro`` of ``axial_rate``, continuing ``carry``), the in-plane specific
    force in the link frames less the calibrated biases (N, n) complex [m/s^2], where it is
    usable (N, n) (valid and finite), and the carry for the next frames."""
    acc = np.asarray(acc_m_s2, float)
    acc_ok = np.asarray(valid, bool) & np.all(np.isfinite(acc), axis=-1)
    force = link_in_plane(robot, unbiased_acc(robot, np.where(acc_ok[..., None], acc, 0.0)))
    omega = axial_rate(robot, gyro_rad_s, qd_rad_s, valid)
    angle = integrate_gyro(t_s, omega, carry)
    return angle, force, acc_ok, (float(t_s[-1]), omega[-1], angle[-1])


def axial_rate(robot: RobotModel, gyro_rad_s: np.ndarray, qd_rad_s: np.ndarray,
               valid: np.ndarray) -> np.ndarray:
    """The gyro rate about each joint axis (N, n) [rad/s]; where an IMU sample is invalid or not
    finite, the encoder chain's rate (the sum of the joint rates up to that link) stands in."""
    gyro = np.asarray(gyro_rad_s, float)
    ok = np.asarray(valid, bool) & np.all(np.isfinite(gyro), axis=-1)
    omega = link_axial(robot, np.where(ok[..., None], gyro, 0.0))
    return np.where(ok, omega, np.cumsum(qd_rad_s, axis=-1))


def integrate_gyro(t_s: np.ndarray, omega_rad_s: np.ndarray, carry: tuple[float, np.ndarray,
                   np.ndarray] | None = None) -> np.ndarray:
    """The gyro angle about each joint axis (N, n) [rad]: the trapezoid integral of ``omega``
    (N, n) over ``t_s``, from zero at the first frame, or continuing ``carry`` = (t, omega,
    angle) of the frame before."""
    t = np.asarray(t_s, float)
    omega = np.asarray(omega_rad_s, float)
    if carry is None:
        t_prev, omega_prev, start = t[:1], omega[:1], np.zeros(omega.shape[1])
    else:
        t_prev, omega_prev, start = np.atleast_1d(carry[0]), carry[1][None], carry[2]
    dt = np.diff(np.r_[t_prev, t])
    previous = np.vstack([omega_prev, omega[:-1]])
    return start + np.cumsum(0.5 * (omega + previous) * dt[:, None], axis=0)


def rest_length(t_still_s: np.ndarray, params: CalibrationParams) -> int | None:
    """How many frames of a still stretch (its stamps) a rest uses, up to ``max_rest_s`` from
    its start; None if the stretch is shorter than ``min_rest_s``."""
    if t_still_s[-1] - t_still_s[0] < params.min_rest_s:
        return None
    return int(np.searchsorted(t_still_s, t_still_s[0] + params.max_rest_s, side="right"))


def rest_ringing(t_s: np.ndarray, gyro_angle_rad: np.ndarray,
                 params: CalibrationParams) -> tuple[float, float]:
    """The ringing left in a rest: the largest amplitude [rad] of a sinusoid in the gyro angles
    (N, n) at stamps ``t_s`` within ``ringing_band_hz`` (the Hann-windowed periodogram's highest
    ordinate, its linear trend, the gyro bias, removed: a sinusoid of amplitude a has the
    ordinate a^2 / 2, up to 15 % less between two bins) and its frequency [Hz]."""
    if len(t_s) < 16:
        return 0.0, math.nan
    fs = 1.0 / float(np.median(np.diff(t_s)))
    freq, power = signal.periodogram(gyro_angle_rad, fs, window="hann", detrend="linear",
                                     scaling="spectrum", axis=0)
    lo, hi = params.ringing_band_hz
    band = (freq >= lo) & (freq <= hi)
    if not band.any():
        return 0.0, math.nan
    k, link = np.unravel_index(np.argmax(power[band]), power[band].shape)
    return math.sqrt(2.0 * power[band][k, link]), float(freq[band][k])


def rest_of_window(recording: int, t_s, q_rad, f_link, gyro_angle_rad, valid, t0_s: float,
                   params: CalibrationParams,
                   tracker: tuple[np.ndarray, np.ndarray] | None = None) -> Rest | None:
    """The ``Rest`` of a still stretch's frames (stamps, encoder angles, in-plane specific force
    in the link frames, gyro angle, the force's usability per IMU), its window from ``t0_s``
    (the stretch's start plus ``settle_s``) to the last frame; None with fewer than 10 valid
    samples in it."""
    t1 = float(t_s[-1])
    window = t_s >= t0_s
    ok = window & np.all(valid, axis=1)
    if ok.sum() < 10 or t1 <= t0_s:
        return None
    w = rest_weights(t_s[ok], t0_s, t1)
    f = w @ f_link[ok]
    trk_p, trk_n = None, 0.0
    if tracker is not None:
        inside = (tracker[0] > t0_s) & (tracker[0] < t1)
        if inside.any():
            w_trk = rest_weights(tracker[0][inside], t0_s, t1)
            trk_p, trk_n = w_trk @ tracker[1][inside], float(1.0 / (w_trk @ w_trk))
    w_all = rest_weights(t_s[window], t0_s, t1)
    ringing = rest_ringing(t_s[window], gyro_angle_rad[window], params)
    return Rest(recording, float(t0_s), t1, float(w_all @ t_s[window]), q_rad[window].mean(axis=0),
                np.stack([f.real, f.imag], axis=1), float(np.median(np.diff(t_s[window])) / (w @ w)),
                w_all @ gyro_angle_rad[window], trk_p, trk_n, *ringing)


# -- the arm's model at the rests -------------------------------------------------------------

def mechanics_vector(mechanics: Mechanics) -> np.ndarray:
    """[compliance scales of the links (n), of the joints (n), payload kg] of nominal mechanics."""
    n = len(mechanics.links)
    return np.r_[np.ones(2 * n), mechanics.payload_kg]


def mechanics_names(n: int) -> list[str]:
    """The names of a ``mechanics_vector``'s entries for n links."""
    return ([f"link{i}.compliance" for i in range(1, n + 1)]
            + [f"joint{i}.compliance" for i in range(1, n + 1)] + ["payload_kg"])


def physical_mechanics(c: np.ndarray, n: int) -> np.ndarray:
    """An identified mechanics vector as a robot file can hold it: a payload below zero (the
    Gaussian prior allows it where the data cannot tell a light payload from none) becomes zero;
    a compliance scale that is not positive is an error, since no stiffness of the nominal
    mechanics' form fits such data."""
    bad = [name for name, value in zip(mechanics_names(n)[:-1], c[:-1], strict=True) if not value > 0]
    if bad:
        values = ", ".join(f"{v:.3g}" for v in c[:-1] if not v > 0)
        raise CalibrationError(f"the data put {', '.join(bad)} at or below zero ({values}): the robot "
                               "part's mechanics cannot describe this arm; check its EI, stiffness and "
                               "masses")
    return np.r_[c[:-1], max(float(c[-1]), 0.0)]


def scaled_mechanics(nominal: Mechanics, c: np.ndarray) -> Mechanics:
    """The mechanics a vector of ``mechanics_vector`` layout describes: EI / c_link, k / c_joint."""
    n = len(nominal.links)
    links = tuple(replace(link, EI_N_m2=link.EI_N_m2 / c[i]) for i, link in enumerate(nominal.links))
    joints = tuple(replace(j, stiffness_N_m_rad=j.stiffness_N_m_rad / c[n + i])
                   for i, j in enumerate(nominal.joints))
    return replace(nominal, links=links, joints=joints, payload_kg=float(c[2 * n]))


class RestModel:
    """IMU-section inclinations (R, n) and target positions (R, 3) on the static shape at the
    rests' encoder angles, for a mechanics vector and a target mount; cached, since every factor
    of a linearisation asks for the same few vectors."""

    def __init__(self, robot: RobotModel, q_rad: np.ndarray, cache_size: int = 256) -> None:
        self.robot, self.q_rad = robot, q_rad
        self._cache: OrderedDict[bytes, tuple[np.ndarray, np.ndarray | None]] = OrderedDict()
        self._size = cache_size

    def evaluate(self, c: np.ndarray, target_m: np.ndarray | None = None):
        key = np.asarray(c, dtype=float).tobytes() + (
            b"" if target_m is None else np.asarray(target_m, dtype=float).tobytes())
        if key not in self._cache:
            robot = replace(self.robot, mechanics=scaled_mechanics(self.robot.mechanics, c))
            shape = statics.static_shape(robot, self.q_rad, order=2)
            theta = np.cumsum(self.q_rad + statics.imu_deflection(robot, shape), axis=1)
            target = None
            if target_m is not None:
                target = deflected_point_pose(robot, self.q_rad, shape, robot.target.link, target_m)[0]
            self._cache[key] = (theta, target)
            if len(self._cache) > self._size:
                self._cache.popitem(last=False)
        return self._cache[key]


# -- factors ----------------------------------------------------------------------------------

FREE_INFORMATION = 1e-9
"""Information (in prior-sigma units) below which a direction counts as free: its data sigma is
then 3e4 prior sigmas, and rounding in the eigenvectors of the free directions stays below 0.03."""
STEP = 1e-6
"""Central-difference step of the numeric Jacobians (on values of order 1e-3 .. 10)."""


def _get(values: gtsam.Values, key: int):
    return values.atPose3(key) if gtsam.Symbol(key).chr() == ord("t") else values.atVector(key)


def _perturbed(value, k: int, h: float):
    if isinstance(value, gtsam.Pose3):
        delta = np.zeros(6)
        delta[k] = h
        return value.retract(delta)
    out = np.array(value, dtype=float)
    out[k] += h
    return out


def _dim(value) -> int:
    return 6 if isinstance(value, gtsam.Pose3) else int(np.size(value))


def numeric_factor(noise, keys: list[int], residual: Callable[..., np.ndarray]) -> gtsam.CustomFactor:
    """A ``gtsam.CustomFactor`` of ``residual(*values)`` (unwhitened) with central-difference
    Jacobians (vector values perturbed additively, poses by ``retract``)."""
    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list[np.ndarray] | None):
        args = [_get(values, k) for k in keys]
        e = residual(*args)
        if H is not None:
            for j, arg in enumerate(args):
                cols = []
                for k in range(_dim(arg)):
                    lo = [*args[:j], _perturbed(arg, k, -STEP), *args[j + 1:]]
                    hi = [*args[:j], _perturbed(arg, k, STEP), *args[j + 1:]]
                    cols.append((residual(*hi) - residual(*lo)) / (2 * STEP))
                H[j] = np.stack(cols, axis=1)
        return e
    return gtsam.CustomFactor(noise, gtsam.KeyVector(keys), error)


def gyro_covariance(rests: Sequence[Rest], arw_rad_sqrt_s: float) -> np.ndarray:
    """Covariance of the changes of the rests' Hann-weighted mean gyro angle between consecutive
    rests, from angle random walk: the weighted mean over [a, a + L] of a Wiener process has
    variance a + L * HANN_SELF and covariance with a later window's mean equal to the earlier
    window's (weighted) mean time, the window's centre."""
    a = np.array([r.t0_s for r in rests])
    length = np.array([r.t1_s - r.t0_s for r in rests])
    centre = a + length / 2
    cov = np.minimum.outer(centre, centre)
    np.fill_diagonal(cov, a + length * HANN_SELF)
    D = np.diff(np.eye(len(rests)), axis=0)
    return arw_rad_sqrt_s**2 * (D @ cov @ D.T)


# -- the problem ------------------------------------------------------------------------------

@dataclass
class Calibration:
    """The solved calibration: the calibrated robot description; each identified value with its
    posterior 1-sigma, its prior's and the data's alone (huge where the data leave it free); the
    values whose data sigma exceeds ``undetermined_ratio`` of the prior's, and the weakly
    determined combinations (in prior-sigma units); the posterior covariance (values' order);
    residuals per factor type and per rest."""

    robot: RobotModel
    values: dict[str, float]
    sigma: dict[str, float]
    prior_sigma: dict[str, float]
    data_sigma: dict[str, float]
    undetermined: list[str]
    weak_combinations: list[dict[str, float]]
    covariance: np.ndarray
    residuals: dict[str, Any]
    rests: list[Rest] = field(repr=False, default_factory=list)
    fit_chi2: float = math.nan
    """Twice the solved problem's cost, every factor whitened (priors too): chi-square with
    ``fit_dof`` degrees of freedom (factor rows less unknowns) if the noise models hold."""
    fit_dof: int = 0

    def report(self) -> str:
        lines = [f"{'value':<22}{'estimate':>14}{'1-sigma':>12}{'prior':>12}{'data alone':>12}"]
        for name, v in self.values.items():
            flag = "  undetermined" if name in self.undetermined else ""
            lines.append(f"{name:<22}{v:>14.6g}{self.sigma[name]:>12.3g}{self.prior_sigma[name]:>12.3g}"
                         f"{self.data_sigma[name]:>12.3g}{flag}")
        for combo in self.weak_combinations:
            lines.append("weakly determined combination: " + " ".join(
                f"{w:+.2f} {name}" for name, w in combo.items()))
        for kind, r in self.residuals["by_type"].items():
            lines.append(f"residuals {kind}: RMS {r['rms_whitened']:.2f} sigma over {r['count']}")
        if (payload := self.robot.calibration.get("payload_kg_estimate")) is not None:
            lines.append(f"payload_kg: the estimate {payload:.3g} kg is below zero (1-sigma "
                         f"{self.sigma['payload_kg']:.3g}); the robot file carries 0")
        return "\n".join(lines)


def _check_same_arm(robots: Sequence[RobotModel], names: Sequence[str]) -> None:
    reference = robots[0].to_json()
    for robot, name in zip(robots[1:], names[1:], strict=True):
        other = robot.to_json()
        for key in sorted(set(reference) | set(other)):
            if reference.get(key) != other.get(key):
                raise CalibrationError(f"{name}: its robot part differs from {names[0]}'s in {key!r}: "
                                       "recordings of different arms cannot be calibrated together")


def _value_names(robot: RobotModel, tracker: bool, registration: bool) -> list[str]:
    n = robot.n_links
    names = []
    for i in range(1, n + 1):
        names += [f"imu{i}.acc_bias_x_m_s2", f"imu{i}.acc_bias_y_m_s2", f"imu{i}.mount_rad",
                  f"imu{i}.gyro_bias_rad_s"]
    names += mechanics_names(n)
    if tracker:
        names += ["target.x_m", "target.y_m", "target.z_m"]
        if registration:
            names += [f"tracker.{a}" for a in ("rot_x_rad", "rot_y_rad", "rot_z_rad", "x_m", "y_m", "z_m")]
    return names


def kabsch(p_from: np.ndarray, p_to: np.ndarray) -> np.ndarray:
    """The rigid 4x4 transform T minimising sum |T p_from - p_to|^2 (Kabsch; points (N, 3))."""
    mf, mt = p_from.mean(axis=0), p_to.mean(axis=0)
    U, _, Vt = np.linalg.svd((p_from - mf).T @ (p_to - mt))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = R, mt - R @ mf
    return out


def calibrate(batches: Sequence[FrameBatch], robots: Sequence[RobotModel], names: Sequence[str],
              trackers: Sequence[tuple[np.ndarray, np.ndarray, str] | None] | None = None,
              params: CalibrationParams = CalibrationParams(),
              hold_out_rest: int | None = None) -> Calibration:
    """Solve the calibration over the rests of one or more recordings of the same arm and
    power-on (``names`` label them in errors). ``trackers``: per recording (t_s, p_m, frame)
    of the tracker, or None for an IMU-only calibration. ``hold_out_rest``: leave that rest's
    tracker mean out of the solve (its residual is then a prediction)."""
    _check_same_arm(robots, names)
    robot = robots[0]
    if robot.mechanics is None:
        raise CalibrationError(f"{names[0]}: the robot part has no mechanics (the static shape needs them)")
    use_tracker = trackers is not None
    if use_tracker and robot.target is None:
        raise CalibrationError(f"{names[0]}: --tracker needs a tracker target mount in the robot part")
    frames_in = [None] * len(batches) if not use_tracker else trackers
    if use_tracker:
        for tracker, name in zip(trackers, names, strict=True):
            if tracker is None:
                raise CalibrationError(f"{name}: --tracker given but the recording has no tracker")
        frames = {t[2] for t in trackers}
        if len(frames) != 1:
            raise CalibrationError(f"the recordings' trackers report in different frames {sorted(frames)}")
    registration = use_tracker and trackers[0][2] == "tracker"
    rests: list[Rest] = []
    for k, (fb, name) in enumerate(zip(batches, names, strict=True)):
        tracker = None if frames_in[k] is None else frames_in[k][:2]
        found = find_rests(fb, robot, k, params, tracker)
        if not found:
            raise CalibrationError(f"{name}: no rest of at least {params.min_rest_s} s (every joint "
                                   f"slower than {params.rest_rate_rad_s} rad/s): nothing to calibrate on")
        if use_tracker and any(r.tracker_p_m is None for r in found):
            raise CalibrationError(f"{name}: the tracker has no samples in a rest")
        rests += found
    if registration:
        check_registration([r for k, r in enumerate(rests) if k != hold_out_rest])
    problem = _Problem(robot, rests, params, use_tracker, registration, hold_out_rest)
    return problem.solve(_value_names(robot, use_tracker, registration))


REGISTRATION_SPREAD_M = 1e-3
"""The least spread [m] of the rests' target positions across their best line that registers a
tracker's frame (``check_registration``)."""


def check_registration(rests: Sequence[Rest]) -> None:
    """A tracker in its own frame is registered by the target's positions at the rests: three or
    more not on one line (their second principal spread at least ``REGISTRATION_SPREAD_M``), else a
    ``CalibrationError`` that says so (the solver would find the frame's rotation indeterminate)."""
    p = np.array([r.tracker_p_m for r in rests], dtype=float).reshape(-1, 3)
    spread = np.linalg.svd(p - p.mean(axis=0), compute_uv=False) if len(p) >= 3 else np.zeros(3)
    if spread[1] < REGISTRATION_SPREAD_M:
        raise CalibrationError(
            f"--tracker: registering the tracker's own frame needs the target at three rests or more, "
            f"not on one line; these recordings give {len(p)} rest(s), spread {spread[1] * 1e3:.2g} mm "
            "across their line: calibrate on a tour (flexsag robot tour) or give tracker.base_T_tracker")


def calibrate_rests(robot: RobotModel, rests: Sequence[Rest],
                    params: CalibrationParams = CalibrationParams()) -> Calibration:
    """The IMU-only calibration over rests already found (``find_rests`` on recordings,
    ``RestCollector`` on a stream) of one arm and power-on, in the nominal ``robot``'s frames."""
    if robot.mechanics is None:
        raise CalibrationError("the robot part has no mechanics (the static shape needs them)")
    if not rests:
        raise CalibrationError("no rest: nothing to calibrate on")
    return _Problem(robot, list(rests), params, False, False).solve(_value_names(robot, False, False))


class _Problem:
    def __init__(self, robot: RobotModel, rests: list[Rest], params: CalibrationParams,
                 use_tracker: bool, registration: bool, hold_out_rest: int | None = None) -> None:
        self.robot, self.rests, self.params = robot, rests, params
        self.hold_out_rest = hold_out_rest
        self.use_tracker, self.registration = use_tracker, registration
        self.n = robot.n_links
        self.model = RestModel(robot, np.array([r.q_rad for r in rests]))
        self.graph = gtsam.NonlinearFactorGraph()
        self.initial = gtsam.Values()
        self.prior_sigmas: dict[int, np.ndarray] = {}
        self.kinds: list[str] = []
        self.c0 = mechanics_vector(robot.mechanics)

    # priors -------------------------------------------------------------------------------
    def _prior(self, key: int, mean, sigma: np.ndarray, widen: bool = True) -> None:
        sigma = np.asarray(sigma, dtype=float) * (self.params.prior_widening if widen else 1.0)
        if isinstance(mean, gtsam.Pose3):
            self.graph.add(gtsam.PriorFactorPose3(key, mean, gtsam.noiseModel.Diagonal.Sigmas(sigma)))
        else:
            self.graph.add(gtsam.PriorFactorVector(key, np.asarray(mean, float),
                                                   gtsam.noiseModel.Diagonal.Sigmas(sigma)))
        self.initial.insert(key, mean)
        self.prior_sigmas[key] = sigma
        self.kinds.append("prior")

    def _add(self, factor, kind: str) -> None:
        self.graph.add(factor)
        self.kinds.append(kind)

    def build(self) -> None:
        p, n, spec = self.params, self.n, self.params.imu
        nominal = self.robot.mechanics
        payload_sigma = max(p.payload_sigma * nominal.payload_kg, 1.0)
        self._prior(C(0), self.c0, np.r_[np.full(2 * n, p.compliance_sigma), payload_sigma])
        gm_sigma = spec.acc_bias_instability_m_s2 / 0.617
        for i in range(n):
            self._prior(B(i), np.zeros(2), np.full(2, spec.acc_bias_run_to_run_m_s2))
            self._prior(M(i), np.zeros(1), np.array([p.mount_sigma_rad]))
            self._prior(G(i), np.zeros(1), np.array([spec.gyro_bias_run_to_run_rad_s]))
        g = self.robot.gravity_m_s2
        previous: dict[int, int] = {}
        for r, rest in enumerate(self.rests):
            sigma = math.hypot(spec.acc_vrw_m_s_sqrt_s / math.sqrt(rest.effective_s), p.rest_floor_m_s2)
            for i in range(n):
                key = X(r * n + i)
                before = previous.get(rest.recording)
                if before is None:
                    self.initial.insert(key, np.zeros(2))
                    start = gtsam.noiseModel.Isotropic.Sigma(2, gm_sigma)
                    self._add(gtsam.PriorFactorVector(key, np.zeros(2), start),
                              "bias_instability")
                else:
                    dt = rest.t_mean_s - self.rests[before].t_mean_s
                    phi = math.exp(-dt / p.acc_bias_correlation_s)
                    drive = gm_sigma * math.sqrt(1.0 - phi**2)
                    self.initial.insert(key, np.zeros(2))
                    self._add(numeric_factor(gtsam.noiseModel.Isotropic.Sigma(2, drive),
                                             [X(before * n + i), key],
                                             lambda x0, x1, phi=phi: x1 - phi * x0), "bias_instability")
                self._add(numeric_factor(gtsam.noiseModel.Isotropic.Sigma(2, sigma),
                                         [C(0), B(i), M(i), key], self._acc_residual(r, i, g)),
                          "accelerometer")
            previous[rest.recording] = r
        for k in sorted({r.recording for r in self.rests}):
            members = [r for r, rest in enumerate(self.rests) if rest.recording == k]
            if len(members) < 2:
                continue
            cov = gyro_covariance([self.rests[r] for r in members], spec.gyro_arw_rad_sqrt_s)
            for i in range(n):
                self._add(numeric_factor(gtsam.noiseModel.Gaussian.Covariance(cov), [C(0), G(i)],
                                         self._gyro_residual(members, i)), "gyro")
        if self.use_tracker:
            self._build_tracker()

    def _acc_residual(self, r: int, i: int, g: float):
        measured = self.rests[r].f_link_m_s2[i]

        def residual(c, b, d, x):
            theta = self.model.evaluate(c)[0][r, i] + d[0]
            return measured - g * np.array([math.sin(theta), math.cos(theta)]) - b - x
        return residual

    def _gyro_residual(self, members: list[int], i: int):
        measured = np.diff([self.rests[r].gyro_angle_rad[i] for r in members])
        dt = np.diff([self.rests[r].t_mean_s for r in members])

        def residual(c, gyro_bias):
            theta = self.model.evaluate(c)[0][members, i]
            return measured - np.diff(theta) - gyro_bias[0] * dt
        return residual

    def _build_tracker(self) -> None:
        p = self.params
        target0 = np.array(self.robot.target.position_m, dtype=float)
        self._prior(P(0), target0, np.full(3, p.target_sigma_m))
        keys = [C(0), P(0)]
        if self.registration:
            q = np.array([r.q_rad for r in self.rests])
            predicted = target_position(self.robot, q)
            measured = np.array([r.tracker_p_m for r in self.rests])
            start = gtsam.Pose3(kabsch(measured, predicted))
            self._prior(T(0), start, np.r_[np.full(3, 0.1), np.full(3, 1.0)])  # around the Kabsch fit
            keys.append(T(0))
        for r, rest in enumerate(self.rests):
            if r == self.hold_out_rest:
                continue
            distance = float(np.linalg.norm(rest.tracker_p_m)) if self.registration else 5.0
            sigma = math.hypot(at960_sigma_m(distance) / math.sqrt(rest.tracker_samples), p.tracker_floor_m)
            self._add(numeric_factor(gtsam.noiseModel.Isotropic.Sigma(3, sigma), keys,
                                     self._tracker_residual(r)), "tracker")

    def _tracker_residual(self, r: int):
        measured = self.rests[r].tracker_p_m

        def residual(c, target, pose=None):
            base_p = self.model.evaluate(c, target)[1][r]
            return measured - (base_p if pose is None else pose.transformTo(base_p))
        return residual

    # solve --------------------------------------------------------------------------------
    def _variables(self) -> list[tuple[int, int]]:
        """(key, index within its value) of every named value, in ``_value_names`` order."""
        out = []
        for i in range(self.n):
            out += [(B(i), 0), (B(i), 1), (M(i), 0), (G(i), 0)]
        out += [(C(0), k) for k in range(2 * self.n + 1)]
        if self.use_tracker:
            out += [(P(0), k) for k in range(3)]
            if self.registration:
                out += [(T(0), k) for k in range(6)]
        return out

    def solve(self, names: list[str]) -> Calibration:
        self.build()
        lm = gtsam.LevenbergMarquardtParams()
        lm.setRelativeErrorTol(1e-10)
        lm.setAbsoluteErrorTol(1e-12)
        lm.setMaxIterations(100)
        result = gtsam.LevenbergMarquardtOptimizer(self.graph, self.initial, lm).optimize()
        marginals = gtsam.Marginals(self.graph, result)
        variables = self._variables()
        keys = list(dict.fromkeys(k for k, _ in variables))
        joint = marginals.jointMarginalCovariance(gtsam.KeyVector(keys))
        blocks = [joint.at(a, b) for a in keys for b in keys]
        dims = [_dim(_get(result, k)) for k in keys]
        offsets = dict(zip(keys, np.cumsum([0, *dims[:-1]]), strict=True))
        cov = np.block([[blocks[a * len(keys) + b] for b in range(len(keys))] for a in range(len(keys))])
        index = [offsets[k] + j for k, j in variables]
        cov = cov[np.ix_(index, index)]
        prior = np.array([self.prior_sigmas[k][j] for k, j in variables])
        sigma = np.sqrt(np.diag(cov))
        values = self._named_values(result, variables)
        data_sigma, weak = self._data_only(result, keys, dims, index, prior, names)
        undetermined = [name for name, s in zip(names, data_sigma, strict=True)
                        if not s <= self.params.undetermined_ratio]
        return Calibration(
            robot=self._robot(result, names, sigma, undetermined),
            values=dict(zip(names, values, strict=True)), sigma=dict(zip(names, sigma.tolist(), strict=True)),
            prior_sigma=dict(zip(names, prior.tolist(), strict=True)),
            data_sigma=dict(zip(names, (data_sigma * prior).tolist(), strict=True)),
            undetermined=undetermined,
            weak_combinations=weak, covariance=cov, residuals=self._residuals(result), rests=self.rests,
            fit_chi2=2.0 * self.graph.error(result),
            fit_dof=sum(self.graph.at(k).dim() for k in range(self.graph.size()))
            - sum(_dim(_get(result, k)) for k in result.keys()))

    def _data_only(self, result: gtsam.Values, keys: list[int], dims: list[int], index: list[int],
                   prior: np.ndarray, names: list[str]):
        """What the data alone say, in prior-sigma units: each value's 1-sigma from the data's
        information (the bias-instability states eliminated, no priors on identified values;
        a direction with less information than ``FREE_INFORMATION`` counts as that), and the
        directions the data determine to
        no better than ``undetermined_ratio`` prior sigmas, by their largest terms."""
        data = gtsam.NonlinearFactorGraph()
        for k in range(self.graph.size()):
            if self.kinds[k] != "prior":
                data.add(self.graph.at(k))
        for key in keys:  # no information, so that a value no data factor touches has a column
            value = _get(result, key)
            noise = gtsam.noiseModel.Isotropic.Sigma(_dim(value), 1e30)
            data.add(gtsam.PriorFactorPose3(key, value, noise) if isinstance(value, gtsam.Pose3)
                     else gtsam.PriorFactorVector(key, value, noise))
        ordering = gtsam.Ordering()
        nuisance = [k for k in result.keys() if k not in keys]
        for k in [*keys, *nuisance]:
            ordering.push_back(k)
        A, _ = data.linearize(result).jacobian(ordering)
        H = A.T @ A
        m = sum(dims)
        schur = H[:m, :m] - H[:m, m:] @ np.linalg.solve(H[m:, m:], H[m:, :m])
        scaled = schur[np.ix_(index, index)] * np.outer(prior, prior)
        w, V = np.linalg.eigh(0.5 * (scaled + scaled.T))
        data_sigma = np.sqrt((V**2) @ (1.0 / np.maximum(w, FREE_INFORMATION)))
        weak = []
        for value, vector in zip(w, V.T, strict=True):
            if value >= self.params.undetermined_ratio**-2:
                break
            big = np.argsort(-np.abs(vector))[:4]
            weak.append({names[k]: float(vector[k]) for k in big if abs(vector[k]) > 0.2})
        return data_sigma, weak

    def _named_values(self, result: gtsam.Values, variables) -> list[float]:
        out = []
        for key, j in variables:
            value = _get(result, key)
            if isinstance(value, gtsam.Pose3):
                tangent = gtsam.Pose3.Logmap(self.initial.atPose3(key).between(value))
                out.append(float(tangent[j]))
            else:
                out.append(float(value[j]))
        return out

    def _residuals(self, result: gtsam.Values) -> dict[str, Any]:
        by_type: dict[str, list[float]] = {}
        for k in range(self.graph.size()):
            factor = self.graph.at(k)
            whitened = math.sqrt(2.0 * factor.error(result))
            by_type.setdefault(self.kinds[k], []).append(whitened / math.sqrt(factor.dim()))
        c = result.atVector(C(0))
        theta = self.model.evaluate(c)[0]
        per_rest = []
        for r, rest in enumerate(self.rests):
            row = {"recording": rest.recording, "t0_s": rest.t0_s, "t1_s": rest.t1_s,
                   "acc_m_s2": [self._acc_residual(r, i, self.robot.gravity_m_s2)(
                       c, result.atVector(B(i)), result.atVector(M(i)), result.atVector(X(r * self.n + i))
                   ).tolist() for i in range(self.n)],
                   "imu_inclination_rad": theta[r].tolist()}
            if self.use_tracker:
                pose = result.atPose3(T(0)) if self.registration else None
                row["tracker_m"] = self._tracker_residual(r)(c, result.atVector(P(0)), pose).tolist()
            per_rest.append(row)
        return {"by_type": {kind: {"count": len(v), "rms_whitened": float(np.sqrt(np.mean(np.square(v))))}
                            for kind, v in by_type.items() if kind != "prior"},
                "per_rest": per_rest}

    def _robot(self, result: gtsam.Values, names, sigma, undetermined) -> RobotModel:
        robot = self.robot
        imus = []
        for i, imu in enumerate(robot.imus):
            d = float(result.atVector(M(i))[0])
            Rz = np.array([[math.cos(d), -math.sin(d), 0.0], [math.sin(d), math.cos(d), 0.0], [0, 0, 1.0]])
            b = result.atVector(B(i))
            bias_imu = imu.acc_bias_m_s2 + imu.link_R_imu.T @ np.array([b[0], b[1], 0.0])
            imus.append(replace(imu, link_R_imu=Rz @ imu.link_R_imu, acc_bias_m_s2=bias_imu))
        c = result.atVector(C(0))
        mechanics = scaled_mechanics(robot.mechanics, physical_mechanics(c, self.n))
        block = {"nominal": replace(robot.nominal(), calibration=None).to_json(),
                 "sigma": dict(zip(names, np.asarray(sigma).tolist(), strict=True)),
                 "undetermined": undetermined,
                 "gyro_bias_rad_s": [float(result.atVector(G(i))[0]) for i in range(self.n)],
                 "rests": len(self.rests)}
        if c[-1] < 0.0:
            block["payload_kg_estimate"] = float(c[-1])
        target, registration = robot.target, None
        if self.use_tracker:
            target = replace(robot.target, position_m=result.atVector(P(0)))
            if self.registration:
                registration = result.atPose3(T(0)).matrix()
                block["tracker_start"] = self.initial.atPose3(T(0)).matrix().tolist()
        return replace(robot, imus=tuple(imus), mechanics=mechanics, target=target,
                       base_T_tracker=registration, calibration=block)


__all__ = ["Calibration", "CalibrationError", "CalibrationParams", "Rest", "RestModel", "calibrate",
           "axial_rate", "calibrate_rests", "find_rests", "gyro_covariance", "integrate_gyro",
           "is_still", "kabsch", "mechanics_names", "mechanics_vector", "numeric_factor",
           "physical_mechanics", "rest_length", "rest_of_window", "rest_signals", "scaled_mechanics"]
