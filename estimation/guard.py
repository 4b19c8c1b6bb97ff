"""The live loop's input check: what a frame source delivers, made safe for any estimator.

A live source can fail in ways no status bit reports: an IMU that repeats its last datagram
(stuck), readings pinned at full scale by a source that drops the status word, a clock that
steps, an encoder bit error. ``FrameGuard.check`` passes every frame on, changed where it is
faulty, and counts each fault:

* **IMU readings** of link i are not trusted — flagged invalid *and* set to NaN, so that no
  estimator coasts on them — when they are not finite (``nonfinite``); at or beyond the part's
  saturation, the rate at ``gyro_limit_rad_s`` or any accelerometer axis at ``acc_limit_m_s2``
  (``saturated``; the STIM300's own status bit flags it too, a source may not pass it on); or
  bit-identical in all six channels to the previous frame's for ``stuck_frames`` frames in a
  row (``stuck``: the white noise of a working STIM300, 0.11 deg/s and 5 mg per sample, is
  thousands of LSBs, so six equal channels twice in a row do not happen). A sample its source
  flagged invalid is passed on as it is.
* **Time stamps** must increase by at most ``max_gap_s``. A frame stamped at or before the last
  one, or further ahead, is an outlier (``time_backwards``, ``time_jumps``): it is passed on
  re-stamped one IMU period after the last frame, every IMU invalid and NaN. When
  ``rebase_frames`` outliers in a row are consistent with each other (each within (0,
  max_gap_s] of the one before), the source's clock has really stepped or the data really has
  a gap: the guard re-bases (``time_rebases``), adding an offset so that the stream continues
  one period after the last frame, and passes the frames on from then on.
* **Encoders**: joint j's angle may move from the last frame's by at most ``encoder_step_rad``
  beyond what the frame's rate qd predicts. A larger step is a glitch (``encoder_glitches``): q_j
  is replaced by the prediction, and the IMUs of link j and beyond, whose encoder chain it
  breaks, are flagged invalid for that frame. ``rebase_frames`` consistent steps in a row are
  accepted as the joint's new angle.

The estimators then see a stream whose stamps strictly increase and whose faulty samples are
flagged: their estimates of those links turn invalid, the compensation controller freezes the
joints, and everything recovers with the first good frames. Counters are in ``diagnostics``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from estimation.interface import Frame
from estimation.robot import RobotModel
from estimation.specs import STIM300


@dataclass(frozen=True)
class GuardParams:
    """Limits of ``FrameGuard`` (module docstring); SI units."""

    gyro_limit_rad_s: float = STIM300.gyro_saturation_rad_s
    """Rate at which a gyro axis is saturated (STIM300: 480 deg/s)."""
    acc_limit_m_s2: float = STIM300.acc_overload_m_s2
    """Specific force at which an accelerometer axis is saturated (the 10 g part's overload,
    11 g; set the part's ``Stim300Spec.acc_overload_m_s2`` for another range)."""
    stuck_frames: int | None = 4
    """Frames in a row with all six readings unchanged that make an IMU stuck (None: no check,
    for noise-free simulated sensors)."""
    max_gap_s: float = 0.05
    """Largest step between two frames' stamps that is not a clock fault [s]."""
    rebase_frames: int = 20
    """Consistent outliers in a row (stamps or encoder steps) that are accepted as the new
    normal (10 ms at 2 kHz: longer than a burst of bad stamps or bit errors)."""
    encoder_step_rad: float = 0.01
    """Largest encoder step per frame beyond qd dt [rad] (20 rad/s of unexplained rate at 2 kHz)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "stuck_frames" and value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, int | float) or not (
                    value > 0 and math.isfinite(value)):
                raise ValueError(f"GuardParams.{f.name}: expected a positive number, got {value!r}")
        if self.stuck_frames is not None and self.stuck_frames < 2:
            raise ValueError(f"GuardParams.stuck_frames: expected >= 2 frames, got {self.stuck_frames}")


COUNTERS = ("nonfinite", "saturated", "stuck", "encoder_glitches")
"""Per-IMU (the first three) or per-joint counters of ``FrameGuard.diagnostics``."""


class FrameGuard:
    """Checks frames of an ``robot``-shaped stream before the estimator (module docstring)."""

    def __init__(self, robot: RobotModel, params: GuardParams | None = None) -> None:
        self.params = params or GuardParams()
        self.robot = robot
        self.period_s = 1.0 / robot.imus[0].rate_hz
        n = robot.n_links
        self._counts = {name: np.zeros(n, dtype=np.int64) for name in COUNTERS}
        self._time_counts = {"time_backwards": 0, "time_jumps": 0, "time_rebases": 0}
        self._t_last = -math.inf
        self._offset_s = 0.0
        self._time_outliers: list[float] = []
        self._q_last: np.ndarray | None = None
        self._t_q_s = -math.inf
        self._q_steps: list[list[float]] = [[] for _ in range(n)]
        self._stepping = False
        self._readings_last: np.ndarray | None = None
        self._unchanged = np.zeros(n, dtype=np.int64)
        p = self.params
        self._inverse_limits = 1.0 / np.array([p.gyro_limit_rad_s] * 3 + [p.acc_limit_m_s2] * 3)
        self._unchanged_any = False

    @property
    def diagnostics(self) -> dict[str, Any]:
        """Counters (copies): per IMU ``nonfinite``, ``saturated``, ``stuck`` samples; per joint
        ``encoder_glitches``; ``time_backwards``, ``time_jumps`` and ``time_rebases`` frames."""
        return {**{k: v.copy() for k, v in self._counts.items()}, **self._time_counts}

    def check(self, frame: Frame) -> Frame:
        """The frame as the estimator should see it (module docstring); the same object when
        nothing in it is faulty."""
        t, clock_fault = self._stamp(frame.t)
        readings = np.concatenate((frame.gyro, frame.acc), axis=1)
        distrust = self._readings_fault(readings)
        q, broken = self._encoders(frame, t)
        if not clock_fault and distrust is None and broken is None and t == frame.t:
            return frame
        distrust = np.zeros(q.size, bool) if distrust is None else distrust
        if clock_fault:
            distrust[:] = True
        valid = frame.valid & ~distrust
        if broken is not None:
            valid[broken:] = False
        readings = np.where(distrust[:, None], np.nan, readings)  # the stuck check keeps the raw
        return Frame(t, q, frame.qd, frame.qdd, readings[:, :3], readings[:, 3:], valid)

    def _stamp(self, t_s: float) -> tuple[float, bool]:
        """The stamp to pass on, and whether the frame is a clock outlier."""
        t = t_s + self._offset_s
        if not math.isfinite(self._t_last) or self._t_last < t <= self._t_last + self.params.max_gap_s:
            self._time_outliers.clear()
            self._t_last = t
            return t, False
        outliers = self._time_outliers
        if outliers and 0.0 < t_s - outliers[-1] <= self.params.max_gap_s:
            outliers.append(t_s)
        else:
            outliers[:] = [t_s]
        self._time_counts["time_backwards" if t <= self._t_last else "time_jumps"] += 1
        self._t_last += self.period_s
        if len(outliers) >= self.params.rebase_frames:
            self._offset_s = self._t_last - t_s
            self._time_counts["time_rebases"] += 1
            outliers.clear()
        return self._t_last, True

    def _readings_fault(self, readings: np.ndarray) -> np.ndarray | None:
        """Per IMU, from its (gyro, acc) row of ``readings`` (n, 6): not to be trusted (and why,
        counted); None when every IMU is fine (checked first with one reduction each: this runs
        on every frame of the control loop)."""
        last, self._readings_last = self._readings_last, readings
        within = np.maximum.reduce(np.abs(readings) * self._inverse_limits, axis=None) < 1.0  # NaN: False
        stuck = None
        if self.params.stuck_frames is not None and last is not None and (
                self._unchanged_any or np.logical_or.reduce(readings == last, axis=None)):
            same = (readings == last).all(axis=1)
            self._unchanged = np.where(same, self._unchanged + 1, 0)
            self._unchanged_any = bool(same.any())
            stuck = self._unchanged >= self.params.stuck_frames - 1
            if not stuck.any():
                stuck = None
        if within and stuck is None:
            return None
        nonfinite = ~np.isfinite(readings).all(axis=1)
        saturated = ~(np.abs(readings) * self._inverse_limits < 1.0).all(axis=1) & ~nonfinite
        stuck = np.zeros_like(nonfinite) if stuck is None else stuck & ~nonfinite
        self._counts["nonfinite"] += nonfinite
        self._counts["saturated"] += saturated
        self._counts["stuck"] += stuck
        return nonfinite | saturated | stuck

    def _encoders(self, frame: Frame, t_s: float) -> tuple[np.ndarray, int | None]:
        """q with glitches replaced by the prediction, and the first joint with a glitch (its
        link's IMU and those beyond lose their encoder chain; None without)."""
        t_last, self._t_q_s = self._t_q_s, t_s
        if self._q_last is None:
            self._q_last = frame.q
            return frame.q, None
        p = self.params
        predicted = self._q_last + frame.qd * (t_s - t_last)
        if np.maximum.reduce(np.abs(frame.q - predicted)) <= p.encoder_step_rad:  # NaN: False
            self._q_last = frame.q
            if self._stepping:
                self._q_steps = [[] for _ in self._q_steps]
                self._stepping = False
            return frame.q, None
        step_ok = np.abs(frame.q - predicted) <= p.encoder_step_rad
        q, broken = frame.q.copy(), None
        for j in np.flatnonzero(~step_ok):
            steps = self._q_steps[j]
            steps.append(float(q[j]))
            self._stepping = True
            recent = steps[-p.rebase_frames:]
            if len(recent) == p.rebase_frames and np.ptp(recent) <= p.encoder_step_rad:
                steps.clear()  # the joint really is there now
                continue
            q[j] = predicted[j]
            broken = j if broken is None else broken
            self._counts["encoder_glitches"][j] += 1
        for j in np.flatnonzero(step_ok):
            self._q_steps[j].clear()
        self._q_last = q
        return q, broken
