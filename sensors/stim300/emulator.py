"""A STIM300 emulator on a real pseudo-terminal: the same bytes at the same rate as the device.

The emulator opens ``os.openpty()``, puts the slave side in raw mode and writes encoded
datagrams to the master at the output rate, paced by the host clock. Datagrams come from a
recording's IMU stream (``datagrams_from_stream``) or from the live plant (``PlantFeed``).
It answers the ``C`` command with a configuration datagram that replaces the next normal
datagram (as the device does), and can inject faults: bit flips and dropped bytes on the
wire, status flags in the datagrams. A driver opens the printed slave path (or the ``link``
symlink) like a serial port.
"""

from __future__ import annotations

import collections
import os
import threading
import time
import tty
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sensors.recording import ImuStream
from sensors.stim300.codec import DEFAULT_SCALING, LAYOUTS, Datagram, Scaling, Status, encode
from sensors.stim300.init import Configuration

GYRO_SATURATION_RAD_S = np.radians(480.0)
"""The gyro output saturates at +-480 deg/s with the overload bit set."""
INCL_OVERLOAD_M_S2 = 1.87 * 9.80665
"""Inclinometer overload flag threshold (+-1.87 g)."""
_AXES = (Status.X, Status.Y, Status.Z)


def _limit(values: np.ndarray, flag_at: float, clip_at: float) -> tuple[np.ndarray, Status]:
    """Clip to +-clip_at; OVERLOAD with axis bits where |value| exceeds flag_at."""
    over = np.abs(values) > flag_at
    status = Status(0)
    if over.any():
        status = Status.OVERLOAD
        for axis, bit in zip(over, _AXES, strict=True):
            if axis:
                status |= bit
    return np.clip(values, -clip_at, clip_at), status


def to_datagram(datagram_id: int, gyro_rad_s: np.ndarray, acc_m_s2: np.ndarray, counter: int,
                scaling: Scaling, latency_us: int = 506, temperature_c: float = 25.0) -> Datagram:
    """A datagram from SI samples in the IMU frame, saturating like the device (the
    inclinometers read the same specific force as the accelerometers)."""
    layout = LAYOUTS[datagram_id]
    status = dict.fromkeys(layout.blocks, Status(0))
    field_max_acc = (2**23 - 1) * scaling.acc
    gyro, status["gyro"] = _limit(gyro_rad_s, GYRO_SATURATION_RAD_S, GYRO_SATURATION_RAD_S)
    acc = incl = None
    if layout.acc:
        acc, status["acc"] = _limit(acc_m_s2, 1.1 * scaling.acc_range_g * 9.80665, field_max_acc)
    if layout.incl:
        incl, status["incl"] = _limit(acc_m_s2, INCL_OVERLOAD_M_S2, (2**23 - 1) * scaling.incl)
    temps = None
    if layout.temperature:
        temps = {b[:-5]: np.full(3, temperature_c) for b in layout.blocks if b.endswith("_temp")}
    aux = 0.0 if layout.aux or layout.pps else None
    return Datagram(datagram_id, gyro, acc, incl, temps, aux, status, counter % 256, latency_us)


def datagrams_from_stream(stream: ImuStream, datagram_id: int = 0x93,
                          scaling: Scaling = DEFAULT_SCALING) -> Iterator[Datagram]:
    """Datagrams for each sample of a recorded IMU stream (its own status bits are kept in the
    gyro block; the counter advances by 2000/f_out)."""
    step = scaling.counter_step
    for k in range(stream.t_s.size):
        d = to_datagram(datagram_id, stream.gyro_rad_s[k], stream.acc_m_s2[k], k * step, scaling)
        if stream.status is not None and stream.status[k]:
            d.status["gyro"] |= Status(int(stream.status[k]) & 0xFF)
        yield d


@dataclass(frozen=True)
class Faults:
    """Injected faults: ``bit_flip_rate`` and ``drop_rate`` per transmitted byte,
    ``status_rate`` per datagram (sets OVERLOAD|X in the gyro block); seeded."""

    bit_flip_rate: float = 0.0
    drop_rate: float = 0.0
    status_rate: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("bit_flip_rate", "drop_rate", "status_rate"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name}: expected a probability in [0, 1], got {getattr(self, name)}")

    @property
    def active(self) -> bool:
        return self.bit_flip_rate > 0 or self.drop_rate > 0 or self.status_rate > 0


def damage_bytes(data: bytes, faults: Faults, rng: np.random.Generator) -> bytes:
    """Bit flips then dropped bytes, each with its per-byte probability."""
    if not data or (faults.bit_flip_rate == 0 and faults.drop_rate == 0):
        return data
    arr = np.frombuffer(data, dtype=np.uint8).copy()
    flips = rng.random(arr.size) < faults.bit_flip_rate
    arr[flips] ^= (1 << rng.integers(0, 8, int(flips.sum()))).astype(np.uint8)
    return arr[rng.random(arr.size) >= faults.drop_rate].tobytes()


@dataclass(frozen=True)
class EmulatorStats:
    """``datagrams`` encoded, ``bytes_written``, ``bytes_dropped`` (nobody reading, buffer full),
    ``configurations`` sent on request, ``disconnects``."""

    datagrams: int
    bytes_written: int
    bytes_dropped: int
    configurations: int
    disconnects: int


class Emulator:
    """Write STIM300 datagrams to a pseudo-terminal at the real rate.

    Args:
        datagrams: the datagrams to send, in order (finite or endless).
        rate_hz: output rate [Hz].
        scaling: unit/range scaling used to encode.
        crlf: terminate normal datagrams with CR LF.
        faults: injected faults.
        configuration: what the ``C`` command answers (default: built from the above).
        link: optional symlink path to the current slave device (kept across reconnects).
        realtime: pace by the host clock; False writes as fast as the reader drains.
    """

    def __init__(self, datagrams: Iterable[Datagram], rate_hz: float = 2000.0,
                 scaling: Scaling = DEFAULT_SCALING, crlf: bool = False, faults: Faults = Faults(),
                 configuration: Configuration | None = None, link: str | Path | None = None,
                 realtime: bool = True) -> None:
        self._source = iter(datagrams)
        self.rate_hz = rate_hz
        self.scaling = scaling
        self.crlf = crlf
        self.faults = faults
        self.configuration = configuration
        self.link = Path(link) if link is not None else None
        self.realtime = realtime
        self._rng = np.random.default_rng(faults.seed)
        self._stop = threading.Event()
        self._done = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._master = self._slave = -1
        self._counts = dict.fromkeys(EmulatorStats.__dataclass_fields__, 0)
        self._config_requested = False
        self.path = ""

    @property
    def stats(self) -> EmulatorStats:
        return EmulatorStats(**self._counts)

    @property
    def finished(self) -> bool:
        """The source is exhausted (or the emulator stopped)."""
        return self._done.is_set()

    def open(self) -> str:
        """Create the pseudo-terminal without sending yet; returns the device path."""
        if self._master < 0:
            self._open_pty()
        return str(self.link) if self.link else self.path

    def start(self) -> str:
        """Open the pseudo-terminal if needed and start writing in a thread; returns the path."""
        self.open()
        self._thread = threading.Thread(target=self._run, name="stim300-emulator", daemon=True)
        self._thread.start()
        return str(self.link) if self.link else self.path

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self._close_pty()

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until the source is exhausted."""
        return self._done.wait(timeout)

    def disconnect(self) -> None:
        """Make the device disappear (close the pseudo-terminal); ``reconnect`` brings it back."""
        with self._lock:
            self._close_pty()
            self._counts["disconnects"] += 1

    def reconnect(self) -> str:
        with self._lock:
            self._open_pty()
        return str(self.link) if self.link else self.path

    def __enter__(self) -> Emulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _open_pty(self) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no line discipline between the bytes and the reader
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        if self.link is not None:
            tmp = self.link.with_name(self.link.name + ".tmp")
            tmp.unlink(missing_ok=True)
            tmp.symlink_to(self.path)
            tmp.replace(self.link)

    def _close_pty(self) -> None:
        for fd in (self._master, self._slave):
            if fd >= 0:
                os.close(fd)
        self._master = self._slave = -1
        if self.link is not None:
            self.link.unlink(missing_ok=True)

    def _run(self) -> None:
        start = time.monotonic()
        sent = 0
        try:
            while not self._stop.is_set():
                due = int((time.monotonic() - start) * self.rate_hz) + 1 if self.realtime \
                    else sent + 64
                chunk = bytearray()
                while sent < due:
                    datagram = next(self._source, None)
                    if datagram is None:
                        self._flush(bytes(chunk))
                        return
                    chunk += self._encode(datagram)
                    sent += 1
                self._flush(bytes(chunk))
                self._poll_commands()
                time.sleep(0.0005 if self.realtime else 0.0)
        finally:
            self._done.set()

    def _encode(self, datagram: Datagram) -> bytes:
        self._counts["datagrams"] += 1
        if self._config_requested:
            self._config_requested = False
            self._counts["configurations"] += 1
            config = self.configuration or self._configuration(datagram.datagram_id)
            return config.encode()  # replaces this normal datagram, as on the device
        if self.faults.status_rate and self._rng.random() < self.faults.status_rate:
            datagram.status["gyro"] |= Status.OVERLOAD | Status.X
        return encode(datagram, self.scaling, self.crlf)

    def _configuration(self, datagram_id: int) -> Configuration:
        """The configuration datagram matching what is being sent."""
        layout = LAYOUTS[datagram_id]
        s = self.scaling
        return Configuration.build(
            revision="K" if layout.pps else "J", sample_rate_hz=self.rate_hz, acc=layout.acc,
            incl=layout.incl, temperature=layout.temperature, aux=layout.aux or layout.pps,
            crlf=self.crlf, gyro_unit=s.gyro_unit, acc_unit=s.acc_unit, incl_unit=s.incl_unit,
            acc_range_g=s.acc_range_g)

    def _flush(self, data: bytes) -> None:
        if self.faults.active:
            data = damage_bytes(data, self.faults, self._rng)
        with self._lock:
            if self._master < 0:
                self._counts["bytes_dropped"] += len(data)
                return
            written = 0
            try:
                while written < len(data):
                    written += os.write(self._master, data[written:])
            except BlockingIOError:
                pass  # nobody is reading: the bytes are lost, as on the wire
            except OSError:
                pass
            self._counts["bytes_written"] += written
            self._counts["bytes_dropped"] += len(data) - written

    def _poll_commands(self) -> None:
        with self._lock:
            if self._master < 0:
                return
            try:
                incoming = os.read(self._master, 256)
            except (BlockingIOError, OSError):
                return
        if b"C" in incoming:
            self._config_requested = True


class PlantFeed:
    """Datagram streams for every IMU of a live plant, stepped on demand.

    ``streams()`` gives one iterator per IMU for separate ``Emulator`` instances; whichever
    needs the next sample first steps the plant (under a lock) and the samples of the other IMUs
    wait in their queues. ``reference`` maps t [s] to (q, qd, qdd) joint references (n,).
    ``encoders`` keeps the plant's (t, q) encoder samples for an encoder source to read.
    """

    def __init__(self, plant, reference, datagram_id: int = 0x93,
                 scaling: Scaling = DEFAULT_SCALING, duration_s: float | None = None) -> None:
        self.plant = plant
        self.reference = reference
        self.datagram_id = datagram_id
        self.scaling = scaling
        self.duration_s = duration_s
        self._lock = threading.Lock()
        n = plant.robot.n_links
        self._queues = [collections.deque() for _ in range(n)]
        self._counter = 0
        self.encoders: collections.deque = collections.deque(maxlen=10000)

    def _advance(self) -> bool:
        plant = self.plant
        if self.duration_s is not None and plant.t >= self.duration_s:
            return False
        q, qd, qdd = self.reference(plant.t)
        sample = plant.step(q, qd, qdd)
        if sample.encoders_rad is not None:
            self.encoders.append((sample.t_s, sample.encoders_rad))
        if sample.gyro_rad_s is not None:
            for k, queue in enumerate(self._queues):
                d = to_datagram(self.datagram_id, sample.gyro_rad_s[k], sample.acc_m_s2[k],
                                self._counter, self.scaling)
                if sample.imu_status[k]:
                    d.status["gyro"] |= Status(int(sample.imu_status[k]) & 0xFF)
                queue.append(d)
            self._counter += self.scaling.counter_step
        return True

    def _stream(self, k: int) -> Iterator[Datagram]:
        queue = self._queues[k]
        while True:
            with self._lock:
                while not queue:
                    if not self._advance():
                        return
                datagram = queue.popleft()
            yield datagram

    def streams(self) -> list[Iterator[Datagram]]:
        return [self._stream(k) for k in range(len(self._queues))]
