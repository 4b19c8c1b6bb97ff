"""The smoother's keyframing: frames in, one ``Keyframe`` per 1 / ``keyframe_hz`` seconds out.

Per link and interval: the gyro integral (while the gyro is invalid, the encoders' rate plus the
link's last bending rate, held and fading over ``coast_hold_s``, stand in for it; and the time so
coasted), the vector mean of the compensated specific force carried to
the interval start by the gyro's turn (so vibration does not rectify into the angle as a mean of
atan2 would) and the samples' spread about it, the mean joint-induced acceleration^2 and the
bending rate's mean square beyond the gyro noise; for the arm the joint speed^2 integral and the
interval's largest speed and acceleration. Across intervals, the accelerometer's disturbance
power (``Keyframer.track_disturbance``) and the ringing's envelope (``Keyframer.track_ringing``).
The factor graph (``estimation.smoother.graph``) reads nothing else of the frames.
"""

from __future__ import annotations

import cmath
import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from flexsag.estimation.smoother.params import SmootherParams


@dataclass
class Keyframe:
    """What one keyframe interval contributes, per link (lists over links): the interval ``dt``
    [s], the gyro integral [rad] and the coasted time [s], the aligned accelerometer inclination
    ``z`` [rad] (None without a valid sample), the samples' variance about it [rad^2] and their
    count, the mean joint-induced acceleration^2 [m^2/s^4], the bending rate's mean square
    beyond the gyro noise [rad^2/s^2], its envelope (``Keyframer.track_ringing``) [rad^2/s^2], the
    accelerometer's disturbance power [rad^2], the bending acceleration's square since the last
    keyframe [rad^2/s^4] (NaN before two intervals); for the arm the encoder angles q at the
    keyframe, the joint speed^2 integral [rad^2/s] and the largest joint speed norm^2
    [rad^2/s^2] and acceleration norm^2 [rad^2/s^4] of the interval."""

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
    ringing2: list[float]
    disturbance: list[float]
    bending_accel2: list[float]
    speed2_dt: float
    speed2_max: float
    accel2: float


@dataclass
class Keyframes:
    """Many keyframes as arrays, the fields of ``Keyframe`` stacked: (K,) for ``t``, ``dt`` and
    the arm's ``speed2_dt``, ``speed2_max``, ``accel2``; (K, n) per link for the rest, ``z``
    NaN where ``count`` is 0 (no valid accelerometer sample)."""

    t: np.ndarray
    q: np.ndarray
    dt: np.ndarray
    gyro: np.ndarray
    coast_s: np.ndarray
    z: np.ndarray
    z_var: np.ndarray
    count: np.ndarray
    a_joint2: np.ndarray
    bending2: np.ndarray
    ringing2: np.ndarray
    disturbance: np.ndarray
    bending_accel2: np.ndarray
    speed2_dt: np.ndarray
    speed2_max: np.ndarray
    accel2: np.ndarray

    def __len__(self) -> int:
        return self.t.size

    def __getitem__(self, index: slice) -> Keyframes:
        """The keyframes ``index`` selects (a slice)."""
        return Keyframes(**{name: getattr(self, name)[index] for name in self.__dataclass_fields__})

    def keyframe(self, k: int) -> Keyframe:
        """Keyframe ``k`` as the streaming keyframer gives it."""
        lists = {name: getattr(self, name)[k].tolist() for name in
                 ("q", "gyro", "coast_s", "z_var", "count", "a_joint2", "bending2", "ringing2", "disturbance",
                  "bending_accel2")}
        z = [float(x) if c else None for x, c in zip(self.z[k], self.count[k], strict=True)]
        return Keyframe(float(self.t[k]), dt=float(self.dt[k]), z=z, speed2_dt=float(self.speed2_dt[k]),
                        speed2_max=float(self.speed2_max[k]), accel2=float(self.accel2[k]), **lists)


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
    longest_coast_s: list[float] = field(init=False)
    samples: int = 0
    speed2_dt: float = 0.0
    speed2_max: float = 0.0
    accel2: float = 0.0

    def __post_init__(self) -> None:
        n = self.n
        self.gyro, self.coast_s, self.force_sum = [0.0] * n, [0.0] * n, [0j] * n
        self.force_sum2, self.count = [0.0] * n, [0] * n
        self.a_joint2, self.bending2, self.gyro_count = [0.0] * n, [0.0] * n, [0] * n
        self.longest_coast_s = [0.0] * n


class Keyframer:
    """Frames (the per-link signals of ``estimation.link_signals.LinkSignals``) to keyframes.
    State: the last frame's time ``t_prev``, the open ``interval``, the disturbance tracker
    (``z_prev``, ``disturbance``), the ringing's envelope (``ringing``; None before a keyframe),
    per link the bending rate at the last gyro sample and the time
    coasted since (``held_rate``, ``coasted_s``), the last keyframe's bending (``bending_prev``:
    its cumulative encoder angles, mean bending rates and interval, for ``track_bending``);
    ``invalid`` counts per link the samples whose accelerometer was not used (status, NaN, zero
    force), over the keyframer's life."""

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
        self.ringing: list[float] | None = None
        self.held_rate = [0.0] * self.n
        self.coasted_s = [0.0] * self.n
        self.bending_prev: tuple | None = None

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
                self.held_rate[i], self.coasted_s[i] = omega[i] - qd_cum, 0.0
            else:
                self.coasted_s[i] += dt
                iv.gyro[i] += (qd_cum + self.held_rate[i] * self._fade(self.coasted_s[i])) * dt
                iv.coast_s[i] += dt
                iv.longest_coast_s[i] = max(iv.longest_coast_s[i], self.coasted_s[i])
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

    def _fade(self, coasted_s):
        """The weight of the held bending rate after ``coasted_s`` seconds without the gyro: over a
        few samples a ringing link keeps turning, over a long gap the encoders alone carry it."""
        return np.exp(-coasted_s / self.params.coast_hold_s)

    def _close(self, t: float, q: list[float]) -> Keyframe:
        """The keyframe of the open interval ending at ``t``; opens the next."""
        iv, n = self.interval, self.n
        z, z_var, bending2, a_joint2 = (x.tolist() for x in self._statistics(
            np.array(iv.force_sum), np.array(iv.force_sum2), np.array(iv.count), np.array(iv.gyro),
            np.array(iv.bending2), np.array(iv.gyro_count), np.array(iv.a_joint2)))
        z = [z[i] if iv.count[i] else None for i in range(n)]
        dt = t - iv.t0
        disturbance = self.track_disturbance(dt, z, z_var, iv.count, iv.gyro)
        kf = Keyframe(t, list(q), dt, list(iv.gyro), list(iv.coast_s), z, z_var, list(iv.count),
                      a_joint2, bending2, self.track_ringing(dt, bending2), disturbance,
                      self.track_bending(dt, q, iv.gyro, iv.longest_coast_s),
                      iv.speed2_dt, iv.speed2_max, iv.accel2)
        self.interval = Interval(n, t)
        return kf

    def _statistics(self, force_sum, force_sum2, count, gyro, bending2_sum, gyro_count, a_joint2_sum):
        """An interval's sums (arrays (..., n)) to its keyframe's z (NaN without a sample), z_var,
        bending2 and a_joint2 (``Keyframe``)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            z = np.where(count > 0, np.arctan2(force_sum.real, force_sum.imag) + gyro, np.nan)
            # the samples' own spread per axis over g^2 (white noise and faster vibration), at
            # least the datasheet's
            spread = (force_sum2 - np.abs(force_sum) ** 2 / count) / (2.0 * (count - 1)) / self._g**2
            z_var = np.where(count > 1, np.maximum(self._acc_var, spread), self._acc_var)
            # the bending rate's mean square over the samples with a gyro: the gyro beyond the
            # joints' rates, less gyro noise
            bending2 = np.maximum(0.0, bending2_sum / np.maximum(gyro_count, 1) - self._gyro_var)
            a_joint2 = np.where(count > 0, a_joint2_sum / count, 0.0)
        return z, z_var, bending2, a_joint2

    def batch(self, t: np.ndarray, ok, omega, fx, fy, a_joint, q, qd, qdd) -> Keyframes:
        """``feed`` over a whole recording at once, from a restart: arrays (T,) for t and (T, n)
        for the rest (``LinkSignals.batch``). The same keyframes as feeding the frames one by
        one (to rounding), and the same state after: the frames past the last keyframe are fed
        into the open interval."""
        if self.interval is not None:
            raise ValueError("Keyframer.batch starts a new graph: restart() first")
        if not t.size:
            links, arm = np.zeros((0, self.n)), np.zeros(0)
            return self._keyframes(arm, *[links] * 8, links.astype(int), arm, arm, arm)
        closes = self._closes(t.tolist())
        last = closes[-1] + 1
        starts = np.array([0] + [c + 1 for c in closes[:-1]])
        dt = np.diff(t[:last], prepend=t[0])
        with np.errstate(invalid="ignore"):
            qd_cum = np.cumsum(qd[:last], axis=1)
            gyro_ok = ok[:last] & np.isfinite(omega[:last])
            held, coasted = self._held(t[:last], gyro_ok, omega[:last] - qd_cum)
            turn = np.where(gyro_ok, omega[:last], qd_cum + held * self._fade(coasted)) * dt[:, None]
            bending2 = np.where(gyro_ok, (omega[:last] - qd_cum) ** 2, 0.0)
            acc_ok = (ok[:last] & np.isfinite(fx[:last]) & np.isfinite(fy[:last])
                      & ((fx[:last] != 0) | (fy[:last] != 0)))
        # the gyro's turn since each interval's start, to carry the specific force back to it
        # (f = i g exp(-i theta) in the link frame)
        running = np.cumsum(turn, axis=0)
        running -= np.repeat(running[starts] - turn[starts], np.diff(np.append(starts, last)), axis=0)
        f = np.where(acc_ok, fx[:last], 0.0) + 1j * np.where(acc_ok, fy[:last], 0.0)
        f *= np.exp(1j * running)
        speed2 = np.sum(qd[:last] ** 2, axis=1)
        sums = [np.add.reduceat(x, starts, axis=0) for x in (
            turn, np.where(gyro_ok, 0.0, dt[:, None]), f, f.real * f.real + f.imag * f.imag,
            acc_ok.astype(int), np.where(acc_ok, a_joint[:last] ** 2, 0.0), bending2, gyro_ok.astype(int),
            dt * speed2)]
        gyro, coast_s, force_sum, force_sum2, count, a_joint2, bending2, gyro_count, speed2_dt = sums
        self.invalid = [a + int(b) for a, b in zip(self.invalid, (~acc_ok).sum(axis=0), strict=True)]
        keyframes = self._keyframes(
            t[closes], q[closes], gyro, coast_s, np.maximum.reduceat(np.where(gyro_ok, 0.0, coasted), starts),
            *self._statistics(force_sum, force_sum2, count, gyro, bending2, gyro_count, a_joint2),
            count, speed2_dt, np.maximum.reduceat(speed2, starts),
            np.maximum.reduceat(np.sum(qdd[:last] ** 2, axis=1), starts))
        self.t_prev = float(t[last - 1])
        self.interval = Interval(self.n, self.t_prev)
        for j in range(last, t.size):
            row = [x[j].tolist() for x in (ok, omega, fx, fy, a_joint, q, qd, qdd)]
            self.feed(float(t[j]), *row)
        return keyframes

    def _held(self, t: np.ndarray, gyro_ok: np.ndarray, bending_rate: np.ndarray):
        """Per frame and link (T, n): the bending rate of the last frame with a gyro sample
        (zero before the first) and the time since it [s]; sets ``held_rate`` and ``coasted_s``
        to the last frame's."""
        frames = np.arange(t.size)[:, None]
        last = np.maximum.accumulate(np.where(gyro_ok, frames, -1), axis=0)
        seen = last >= 0
        at = np.maximum(last, 0)
        held = np.where(seen, np.take_along_axis(bending_rate, at, axis=0), 0.0)
        coasted = np.where(seen, t[:, None] - t[at], t[:, None] - t[0])
        self.held_rate, self.coasted_s = held[-1].tolist(), coasted[-1].tolist()
        return held, coasted

    def _closes(self, t: list[float]) -> list[int]:
        """The frames that close a keyframe (``feed``'s rule), the first frame included."""
        closes, t0 = [0], t[0]
        for j in range(1, len(t)):
            if t[j] - t0 >= 1.0 / self.params.keyframe_hz - 0.5 * (t[j] - t[j - 1]):
                closes.append(j)
                t0 = t[j]
        return closes

    def _keyframes(self, t, q, gyro, coast_s, longest_coast_s, z, z_var, bending2, a_joint2, count,
                   speed2_dt, speed2_max, accel2) -> Keyframes:
        """Keyframes of the given arrays, their disturbance, ringing and bending tracked in order."""
        dt = np.diff(t, prepend=t[:1])
        disturbance = np.array([self.track_disturbance(
            float(dt[k]), [None if c == 0 else x for x, c in zip(z[k].tolist(), count[k], strict=True)],
            z_var[k].tolist(), count[k].tolist(), gyro[k].tolist()) for k in range(t.size)]).reshape(z.shape)
        bending_accel2 = np.array([self.track_bending(float(dt[k]), q[k].tolist(), gyro[k].tolist(),
                                                      longest_coast_s[k].tolist())
                                   for k in range(t.size)]).reshape(z.shape)
        ringing2 = np.array([self.track_ringing(float(dt[k]), bending2[k].tolist())
                             for k in range(t.size)]).reshape(z.shape)
        return Keyframes(t, q, dt, gyro, coast_s, z, z_var, count, a_joint2, bending2, ringing2, disturbance,
                         bending_accel2, speed2_dt, speed2_max, accel2)

    def track_bending(self, dt: float, q, gyro, longest_coast_s) -> list[float]:
        """The bending acceleration's square per link [rad^2/s^4]: the change of the link's mean
        bending rate (its gyro turn beyond the encoders' over the interval, per second) from the
        last keyframe's to this one's, over the time between the intervals' midpoints; NaN until
        two intervals have a rate, and where either interval coasted longer than the hold (its
        turn is the encoders', not the link's). What a held bending rate misses over a gap."""
        q_cum = list(itertools.accumulate(q))
        out = [math.nan] * self.n
        if dt > 0 and self.bending_prev is not None:
            q_prev, rates_prev, dt_prev = self.bending_prev
            rates = [(g - (a - b)) / dt if longest <= self.params.coast_hold_s else math.nan
                     for g, a, b, longest in zip(gyro, q_cum, q_prev, longest_coast_s, strict=True)]
            if rates_prev is not None:
                between = 0.5 * (dt + dt_prev)
                out = [((r - rp) / between) ** 2 for r, rp in zip(rates, rates_prev, strict=True)]
            self.bending_prev = (q_cum, rates, dt)
        else:
            self.bending_prev = (q_cum, None, dt)
        return out

    def track_ringing(self, dt: float, bending2) -> list[float]:
        """The ringing's envelope per link [rad^2/s^2]: the keyframes' bending rate mean square
        averaged over ``ringing_power_s`` (the first keyframe's own to start). A keyframe is
        shorter than a period of the arm's modes, so its own mean square follows the ringing's
        phase and is zero where the dynamic deflection peaks; the envelope does not."""
        if self.ringing is None:
            self.ringing = list(bending2)
        else:
            w = min(1.0, dt / self.params.ringing_power_s)
            self.ringing = [r + w * (b - r) for r, b in zip(self.ringing, bending2, strict=True)]
        return list(self.ringing)

    def track_disturbance(self, dt: float, z, z_var, count, gyro) -> list[float]:
        """The accelerometer's disturbance power per link [rad^2]: how much the keyframe's
        inclination changed beyond the gyro's turn and beyond its own white noise (half the
        square per keyframe less that noise, averaged with its sign over ``disturbance_time_s``,
        then at least zero), what vibration and unmodelled accelerations slower than a keyframe
        put into it. Averaged with its sign, white noise alone averages to zero; each keyframe's
        excess clipped at zero first would average to a positive power (about 0.4 of the noise's
        own), which the disturbance's correlation factor then multiplies."""
        w = min(1.0, dt / self.params.disturbance_time_s) if dt > 0 else 0.0
        for i in range(self.n):
            previous = self.z_prev[i]
            if z[i] is not None and previous is not None:
                change = math.remainder(z[i] - previous - gyro[i], 2.0 * math.pi)
                excess = 0.5 * change * change - z_var[i] / count[i]
                self.disturbance[i] += w * (excess - self.disturbance[i])
            if z[i] is not None:
                self.z_prev[i] = z[i]
        return [max(0.0, d) for d in self.disturbance]
