"""The smoother's keyframing: frames in, one ``Keyframe`` per 1 / ``keyframe_hz`` seconds out.

Per link and interval: the gyro integral (the encoders' rate standing in while the gyro is
invalid, and the time so coasted), the vector mean of the compensated specific force carried to
the interval start by the gyro's turn (so vibration does not rectify into the angle as a mean of
atan2 would) and the samples' spread about it, the mean joint-induced acceleration^2 and the
bending rate's mean square beyond the gyro noise; for the arm the joint speed^2 integral and the
interval's largest speed and acceleration. Across intervals, the accelerometer's disturbance
power (``Keyframer.track_disturbance``). The factor graph (``estimation.smoother_graph``) reads
nothing else of the frames.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from estimation.smoother import SmootherParams


@dataclass
class Keyframe:
    """What one keyframe interval contributes, per link (lists over links): the interval ``dt``
    [s], the gyro integral [rad] and the coasted time [s], the aligned accelerometer inclination
    ``z`` [rad] (None without a valid sample), the samples' variance about it [rad^2] and their
    count, the mean joint-induced acceleration^2 [m^2/s^4], the bending rate's mean square
    beyond the gyro noise [rad^2/s^2], the accelerometer's disturbance power [rad^2]; for the arm
    the encoder angles q at the keyframe, the joint speed^2 integral [rad^2/s] and the largest
    joint speed norm^2 [rad^2/s^2] and acceleration norm^2 [rad^2/s^4] of the interval."""

    t: float
    q: list[float]
    dt: float
    gyro: list[float]
    coast_s: list[float]
    z: list[float | None]
    z_var: list[float]
    count: list[int]
    a_joint2: list[float]
    bending2: list[float]
    disturbance: list[float]
    speed2_dt: float
    speed2_max: float
    accel2: float


@dataclass
class Interval:
    """Running sums of the open keyframe interval (per link lists)."""

    n: int
    t0: float
    gyro: list[float] = field(init=False)
    coast_s: list[float] = field(init=False)
    force_sum: list[complex] = field(init=False)
    force_sum2: list[float] = field(init=False)
    count: list[int] = field(init=False)
    a_joint2: list[float] = field(init=False)
    bending2: list[float] = field(init=False)
    gyro_count: list[int] = field(init=False)
    samples: int = 0
    speed2_dt: float = 0.0
    speed2_max: float = 0.0
    accel2: float = 0.0

    def __post_init__(self) -> None:
        n = self.n
        self.gyro, self.coast_s, self.force_sum = [0.0] * n, [0.0] * n, [0j] * n
        self.force_sum2, self.count = [0.0] * n, [0] * n
        self.a_joint2, self.bending2, self.gyro_count = [0.0] * n, [0.0] * n, [0] * n


class Keyframer:
    """Frames (the per-link signals of ``estimation.kinematics.LinkSignals``) to keyframes.
    State: the last frame's time ``t_prev``, the open ``interval``, the disturbance tracker
    (``z_prev``, ``disturbance``); ``invalid`` counts per link the samples whose accelerometer
    was not used (status, NaN, zero force), over the keyframer's life."""

    def __init__(self, n: int, params: SmootherParams, g_m_s2: float, sample_period_s: float) -> None:
        self.n = n
        self.params = params
        self._g = g_m_s2
        self._acc_var = (params.acc_vrw_m_s_sqrt_s**2 / sample_period_s) / g_m_s2**2  # per sample [rad^2]
        self._gyro_var = params.gyro_arw_rad_sqrt_s**2 / sample_period_s  # per sample [rad^2/s^2]
        self.invalid = [0] * n
        self.t_prev = -math.inf
        self.restart()

    def restart(self) -> None:
        """Start keyframing again at the next frame (a new graph); the clock continues."""
        self.interval: Interval | None = None
        self.z_prev: list[float | None] = [None] * self.n
        self.disturbance = [0.0] * self.n

    def feed(self, t: float, ok, omega, fx, fy, a_joint, q, qd, qdd) -> Keyframe | None:
        """Feed one frame; a finished keyframe or None. The first frame after a restart is a
        keyframe of its own (the graph's first, its priors)."""
        first = self.interval is None
        dt = 0.0 if first else t - self.t_prev
        self.t_prev = t
        if first:
            self.interval = Interval(self.n, t)
            self._accumulate(0.0, ok, omega, fx, fy, a_joint, qd, qdd)
            return self._close(t, q)
        self._accumulate(dt, ok, omega, fx, fy, a_joint, qd, qdd)
        if t - self.interval.t0 >= 1.0 / self.params.keyframe_hz - 0.5 * dt:
            return self._close(t, q)
        return None

    def _accumulate(self, dt: float, ok, omega, fx, fy, a_joint, qd, qdd) -> None:
        """Add one frame to the open interval."""
        iv = self.interval
        iv.samples += 1
        speed2 = sum(x * x for x in qd)
        iv.speed2_dt += dt * speed2
        iv.speed2_max = max(iv.speed2_max, speed2)
        iv.accel2 = max(iv.accel2, sum(x * x for x in qdd))
        qd_cum = 0.0
        for i in range(self.n):
            qd_cum += qd[i]
            gyro_ok = ok[i] and math.isfinite(omega[i])
            if gyro_ok:
                iv.gyro[i] += omega[i] * dt
                iv.bending2[i] += (omega[i] - qd_cum) ** 2
                iv.gyro_count[i] += 1
            else:
                iv.gyro[i] += qd_cum * dt
                iv.coast_s[i] += dt
            acc_ok = ok[i] and math.isfinite(fx[i]) and math.isfinite(fy[i]) and (fx[i] or fy[i])
            self.invalid[i] += not acc_ok
            if acc_ok:
                # the specific force carried back to the interval start by the gyro's turn
                # (f = i g exp(-i theta) in the link frame)
                f = complex(fx[i], fy[i]) * cmath.exp(1j * iv.gyro[i])
                iv.force_sum[i] += f
                iv.force_sum2[i] += f.real * f.real + f.imag * f.imag
                iv.count[i] += 1
                iv.a_joint2[i] += a_joint[i] ** 2

    def _close(self, t: float, q: list[float]) -> Keyframe:
        """The keyframe of the open interval ending at ``t``; opens the next."""
        iv, n = self.interval, self.n
        count, total, total2 = iv.count, iv.force_sum, iv.force_sum2
        z = [math.atan2(total[i].real, total[i].imag) + iv.gyro[i] if count[i] else None
             for i in range(n)]
        # the samples' own spread per axis over g^2 (white noise and faster vibration), at least
        # the datasheet's
        z_var = [max(self._acc_var, (total2[i] - abs(total[i]) ** 2 / count[i])
                     / (2.0 * (count[i] - 1)) / self._g**2) if count[i] > 1 else self._acc_var
                 for i in range(n)]
        dt = t - iv.t0
        # the bending rate's mean square over the samples with a gyro: the gyro beyond the joints'
        # rates, less gyro noise
        bending2 = [max(0.0, iv.bending2[i] / max(iv.gyro_count[i], 1) - self._gyro_var)
                    for i in range(n)]
        a_joint2 = [iv.a_joint2[i] / iv.count[i] if iv.count[i] else 0.0 for i in range(n)]
        disturbance = self.track_disturbance(dt, z, z_var, count, iv.gyro)
        kf = Keyframe(t, list(q), dt, list(iv.gyro), list(iv.coast_s), z, z_var, list(iv.count),
                      a_joint2, bending2, disturbance, iv.speed2_dt, iv.speed2_max, iv.accel2)
        self.interval = Interval(n, t)
        return kf

    def track_disturbance(self, dt: float, z, z_var, count, gyro) -> list[float]:
        """The accelerometer's disturbance power per link [rad^2]: how much the keyframe's
        inclination changed beyond the gyro's turn and beyond its own white noise (half the
        excess square per keyframe, averaged over ``disturbance_time_s``), what vibration and
        unmodelled accelerations slower than a keyframe put into it."""
        w = min(1.0, dt / self.params.disturbance_time_s) if dt > 0 else 0.0
        for i in range(self.n):
            previous = self.z_prev[i]
            if z[i] is not None and previous is not None:
                change = math.remainder(z[i] - previous - gyro[i], 2.0 * math.pi)
                excess = max(0.0, 0.5 * change * change - z_var[i] / count[i])
                self.disturbance[i] += w * (excess - self.disturbance[i])
            if z[i] is not None:
                self.z_prev[i] = z[i]
        return list(self.disturbance)
