"""Faults injected into a source's frames, for tests and the fault matrix
(``benchmarks/scripts/fault_matrix.py``): ``FaultySource`` wraps any ``LoopSource`` and changes
what the loop sees, never the loop itself. The raw sensor rows that are recorded stay as measured,
except the encoder samples an ``EncoderSilence`` withholds (a link that went quiet)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from flexsag.estimation.interface import Frame, FrameBatch
from flexsag.estimation.specs import STIM300
from flexsag.sensors.source import LoopSource, SourceBlock


@dataclass
class _Readings:
    """One frame's fields while faults are injected into it."""

    t: float
    q: np.ndarray
    gyro: np.ndarray
    acc: np.ndarray
    valid: np.ndarray


IMU_FAULTS = ("nan", "invalid", "silent", "stuck", "saturated")


@dataclass(frozen=True)
class ImuFault:
    """A fault on IMU ``link`` (1-based) for ``start_s <= t < stop_s``: ``nan`` (readings NaN,
    flagged valid), ``invalid`` (status flag set), ``silent`` (no samples: flagged invalid,
    readings held at the last ones before the fault), ``stuck`` (readings held, flagged valid:
    a device repeating its last datagram) or ``saturated`` (readings pinned at the STIM300's
    saturation, flagged valid: a source that drops the status word)."""

    link: int
    start_s: float
    stop_s: float
    kind: str = "invalid"

    def __post_init__(self) -> None:
        if self.kind not in IMU_FAULTS:
            raise ValueError(f"kind: expected one of {IMU_FAULTS}, got {self.kind!r}")
        _check_window(self)

    def inject(self, r: _Readings, t_s: float, held: dict) -> None:
        k = self.link - 1
        if t_s < self.start_s:
            held[self] = (r.gyro[k].copy(), r.acc[k].copy())
        if not self.start_s <= t_s < self.stop_s:
            return
        if self.kind == "nan":
            r.gyro[k] = r.acc[k] = np.nan
        elif self.kind == "saturated":
            r.gyro[k] = np.where(r.gyro[k] < 0, -1.0, 1.0) * STIM300.gyro_saturation_rad_s
            r.acc[k] = np.where(r.acc[k] < 0, -1.0, 1.0) * STIM300.acc_overload_m_s2
        elif self.kind in ("silent", "stuck") and self in held:
            r.gyro[k], r.acc[k] = held[self]
        if self.kind in ("invalid", "silent"):
            r.valid[k] = False


@dataclass(frozen=True)
class ClockFault:
    """Frames stamped ``size_s`` early (``backwards``) or late (``jump``) for ``start_s <= t <
    stop_s`` (stop_s = inf: the source's clock has stepped for good)."""

    start_s: float
    stop_s: float
    kind: str = "jump"
    size_s: float = 0.5

    def __post_init__(self) -> None:
        if self.kind not in ("backwards", "jump"):
            raise ValueError(f"kind: expected 'backwards' or 'jump', got {self.kind!r}")
        _check_window(self)

    def inject(self, r: _Readings, t_s: float, held: dict) -> None:
        if self.start_s <= t_s < self.stop_s:
            r.t += self.size_s if self.kind == "jump" else -self.size_s


@dataclass(frozen=True)
class EncoderFault:
    """Joint ``joint``'s (1-based) encoder reads ``size_rad`` off for ``start_s <= t < stop_s``
    (a bit error: one or a few frames)."""

    joint: int
    start_s: float
    stop_s: float
    size_rad: float = 0.5

    def __post_init__(self) -> None:
        _check_window(self)

    def inject(self, r: _Readings, t_s: float, held: dict) -> None:
        if self.start_s <= t_s < self.stop_s:
            r.q[self.joint - 1] += self.size_rad


def _check_window(fault) -> None:
    if not fault.stop_s > fault.start_s:
        raise ValueError(f"{type(fault).__name__}: stop_s {fault.stop_s} must be after start_s "
                         f"{fault.start_s}")


@dataclass(frozen=True)
class EncoderSilence:
    """No encoder sample reaches the loop for ``start_s <= t < stop_s`` (a rig link gone quiet):
    the source's encoder rows of that window are withheld."""

    start_s: float
    stop_s: float

    def __post_init__(self) -> None:
        _check_window(self)

    def inject(self, r: _Readings, t_s: float, held: dict) -> None:
        pass


class FaultySource:
    """Wraps a source and injects faults (``ImuFault``, ``ClockFault``, ``EncoderFault``) into
    the frames the estimator sees, and withholds the encoder rows of an ``EncoderSilence``."""

    def __init__(self, source: LoopSource, faults: list) -> None:
        self.source = source
        self.faults = list(faults)
        self.robot = source.robot
        self.streams = source.streams
        self.info = source.info
        self._held: dict = {}

    def start(self) -> None:
        self.source.start()

    def send(self, *args) -> None:
        self.source.send(*args)

    def hold(self, t_s: float) -> None:
        self.source.hold(t_s)

    def idle(self, seconds: float) -> None:
        self.source.idle(seconds)

    def close(self) -> None:
        self.source.close()

    def poll(self, t_s: float) -> SourceBlock:
        block = self.source.poll(t_s)
        block.frames = [self._apply(f) for f in block.frames]
        silent = [f for f in self.faults if isinstance(f, EncoderSilence)]
        block.encoders = [(t, q) for t, q in block.encoders
                          if not any(f.start_s <= t < f.stop_s for f in silent)]
        return block

    def _apply(self, frame: Frame) -> Frame:
        r = _Readings(frame.t, frame.q.copy(), frame.gyro.copy(), frame.acc.copy(), frame.valid.copy())
        for fault in self.faults:
            fault.inject(r, frame.t, self._held)
        return Frame(r.t, r.q, frame.qd, frame.qdd, r.gyro, r.acc, r.valid)


def imu_outage(batch: FrameBatch, link: int, start_s: float, stop_s: float) -> FrameBatch:
    """``batch`` with IMU ``link``'s (1-based) gyro and accelerometer NaN, flagged valid, for
    ``start_s <= t < stop_s``: an ``ImuFault`` of kind ``nan`` on a recorded batch."""
    ImuFault(link, start_s, stop_s, "nan")  # checks the window
    if not 1 <= link <= batch.gyro.shape[1]:
        raise ValueError(f"link: expected 1..{batch.gyro.shape[1]}, got {link!r}")
    out = (batch.t >= start_s) & (batch.t < stop_s)
    gyro, acc = batch.gyro.copy(), batch.acc.copy()
    gyro[out, link - 1] = acc[out, link - 1] = np.nan
    return dataclasses.replace(batch, gyro=gyro, acc=acc)
