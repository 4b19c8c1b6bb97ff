"""The rig link: encoder angles from a rig and joint references to it, over TCP (protocol 1).

The interface a real rig's controller (a PLC, a ROS 2 node) speaks with flexsag's live loop, and
the one the hardware-in-the-loop plant (``sensors.plant.hil``) speaks; ``docs/rig-link.md`` is
its page. Every message is one frame, little-endian:

    magic b"FSRL" | version u8 (= PROTOCOL_VERSION) | type u8 | payload length u16 | payload |
    CRC-32 u32 (zlib.crc32 of version, type, length and payload)

Types and payloads (float64 values; n joints; time stamps [s] on the host's monotonic clock):
``H`` hello, the client's first frame: the shared token in UTF-8 (may be empty); ``E`` encoders
t, q(n) [rad]; ``C`` command t, q(n), qd(n), qdd(n) (the drives interpolate along it); ``T``
tracker t, p(3) [m, base frame]; ``G`` simulation truth t, inclination(n), deflection(n),
static_deflection(n); ``Q`` quit (empty).

``FrameReader`` never yields a damaged or unexpected frame and never blocks: a frame with a bad
CRC, an unknown version or type, a payload of the wrong size for its type, or a length above
``MAX_PAYLOAD`` is dropped and counted, and the reader resynchronises on the next magic; with a
token required, every frame before a hello with the right token is dropped and counted
(``unauthenticated``). A server bound to anything but loopback requires a token (``check_bind``).
"""

from __future__ import annotations

import hmac
import ipaddress
import struct
import zlib
from dataclasses import dataclass

import numpy as np

PROTOCOL_VERSION = 1
MAGIC = b"FSRL"
MAX_PAYLOAD = 1024
"""The largest payload [bytes] a reader accepts (a 42-joint command); longer is oversized."""
MAX_TOKEN = 256
_HEADER = struct.Struct("<4sBBH")
_CRC = struct.Struct("<I")
TYPES = (b"H", b"E", b"C", b"T", b"G", b"Q")


def payload_floats(kind: bytes, n: int) -> int | None:
    """float64 values in a payload of ``kind`` for n joints (None: not a float message)."""
    return {b"E": 1 + n, b"C": 1 + 3 * n, b"T": 4, b"G": 1 + 3 * n, b"Q": 0}.get(kind)


def frame(kind: bytes, payload: bytes = b"") -> bytes:
    """One frame of ``kind`` around ``payload``."""
    if kind not in TYPES:
        raise ValueError(f"rig link: unknown message type {kind!r}")
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"rig link: payload of {len(payload)} bytes, at most {MAX_PAYLOAD}")
    body = _HEADER.pack(MAGIC, PROTOCOL_VERSION, kind[0], len(payload))[4:] + payload
    return MAGIC + body + _CRC.pack(zlib.crc32(body))


def pack(kind: bytes, *values) -> bytes:
    """A frame of float64 ``values`` (scalars and arrays, flattened in order)."""
    flat = np.concatenate([np.atleast_1d(np.asarray(v, dtype="<f8")) for v in values]) if values \
        else np.zeros(0, "<f8")
    return frame(kind, flat.tobytes())


def hello(token: str = "") -> bytes:
    """The client's first frame."""
    data = token.encode()
    if len(data) > MAX_TOKEN:
        raise ValueError(f"rig link: token of {len(data)} bytes, at most {MAX_TOKEN}")
    return frame(b"H", data)


def is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def check_bind(host: str, token: str | None) -> None:
    """Refuse to serve on a non-loopback address without a shared token."""
    if not is_loopback(host) and not token:
        raise ValueError(f"rig link: binding {host} (not loopback) needs a shared token")


@dataclass
class LinkStats:
    """What a reader dropped: ``malformed`` frames (CRC, version, type or size), ``oversized``
    ones, ``unauthenticated`` ones (before a good hello), and ``bytes_skipped`` while out of
    sync; ``frames`` accepted."""

    frames: int = 0
    malformed: int = 0
    oversized: int = 0
    unauthenticated: int = 0
    bytes_skipped: int = 0


class FrameReader:
    """``feed(bytes) -> [(type, float64 array)]`` of good frames (module docstring). With a
    ``token``, frames count only after a hello carrying it; without one, hellos are accepted
    and ignored."""

    def __init__(self, n: int, token: str | None = None) -> None:
        self.n = n
        self._token = None if token is None else token.encode()
        self.authenticated = token is None
        self.stats = LinkStats()
        self._buffer = bytearray()

    def feed(self, data: bytes) -> list[tuple[bytes, np.ndarray]]:
        buf = self._buffer
        buf += data
        out: list[tuple[bytes, np.ndarray]] = []
        start = 0
        while True:
            at = buf.find(MAGIC, start)
            if at < 0:
                keep = max(start, len(buf) - len(MAGIC) + 1)  # a magic may be split across feeds
                self.stats.bytes_skipped += keep - start
                start = keep
                break
            self.stats.bytes_skipped += at - start
            if len(buf) < at + _HEADER.size:
                start = at
                break
            _, version, kind, length = _HEADER.unpack_from(buf, at)
            if length > MAX_PAYLOAD:
                self.stats.oversized += 1
                start = at + 1
                continue
            end = at + _HEADER.size + length + _CRC.size
            if len(buf) < end:
                start = at
                break
            body = bytes(buf[at + 4:end - _CRC.size])
            good_crc = zlib.crc32(body) == _CRC.unpack_from(buf, end - _CRC.size)[0]
            message = self._accept(bytes([kind]), body[_HEADER.size - 4:]) \
                if good_crc and version == PROTOCOL_VERSION else None
            if message is False:  # intact but not allowed
                start = end
                continue
            if message is None:
                self.stats.malformed += 1
                start = at + 1
                continue
            out.append(message)
            self.stats.frames += 1
            start = end
        del buf[:start]
        return out

    def _accept(self, kind: bytes, payload: bytes):
        """The message of an intact frame; None: malformed; False: dropped (authentication)."""
        if kind == b"H":
            if len(payload) > MAX_TOKEN:
                return None
            if self._token is not None and not self.authenticated:
                self.authenticated = hmac.compare_digest(payload, self._token)
                if not self.authenticated:
                    self.stats.unauthenticated += 1
            return False
        floats = payload_floats(kind, self.n)
        if floats is None or len(payload) != 8 * floats:
            return None
        if not self.authenticated:
            self.stats.unauthenticated += 1
            return False
        return kind, np.frombuffer(payload, "<f8").copy()
