"""The wire protocol between the PC and the actuator board (see ``docs/protocol.md``).

Pure encode/decode, no I/O. A frame on the wire is ``b"\\x00" + COBS(packet) + b"\\x00"``
(a delimiter before and after: stray bytes on the line end at the leading one instead of
corrupting the frame) where
``packet = version (u8) | type (u8) | body | crc16 (u16, little-endian)`` and the CRC is
CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor; check value
0x29B1 for b"123456789") over version, type and body. Bodies are fixed-layout little-endian
structs, one per message type. :class:`Decoder` takes any byte stream and yields only
frames whose CRC, version, type and length are right; everything else is counted and
skipped up to the next delimiter. The decoder is a state machine over bytes: what it yields
and counts does not depend on how the stream is cut into chunks.
"""

from __future__ import annotations

import binascii
import dataclasses
import math
import struct
from collections.abc import Iterator
from typing import ClassVar

from cobs import cobs

VERSION = 1
DELIMITER = b"\x00"
MAX_FRAME = 256  # bytes between delimiters; a longer run is dropped up to the next delimiter


class ProtocolError(ValueError):
    """A frame that cannot be decoded; ``kind`` is cobs, crc, version, type or length."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE."""
    return binascii.crc_hqx(data, 0xFFFF)


@dataclasses.dataclass(frozen=True)
class Message:
    TYPE: ClassVar[int]
    FORMAT: ClassVar[str]

    def pack_body(self) -> bytes:
        return struct.pack(self.FORMAT, *dataclasses.astuple(self))

    @classmethod
    def unpack_body(cls, body: bytes) -> Message:
        return cls(*struct.unpack(cls.FORMAT, body))


@dataclasses.dataclass(frozen=True)
class HelloRequest(Message):
    """Host -> device: ask for the device's identity, limits and calibration."""

    TYPE: ClassVar[int] = 0x01
    FORMAT: ClassVar[str] = "<I"
    host_id: int = 0


@dataclasses.dataclass(frozen=True)
class Hello(Message):
    """Device -> host: identity, rates, the firmware's own limits and calibration."""

    TYPE: ClassVar[int] = 0x02
    FORMAT: ClassVar[str] = "<IHHHHffffffffffH"
    device_id: int
    firmware: int  # major << 8 | minor
    sensor_rate_hz: int
    camera_rate_hz: int
    flags: int  # bit 0: reference sensors fitted
    ks_N_per_mm: float
    v1_max_mm_s: float
    v2_max_mm_s: float
    a1_max_mm_s2: float
    a2_max_mm_s2: float
    dl_min_mm: float
    dl_max_mm: float
    du_min_mm: float
    du_max_mm: float
    gauge_range_N: float
    watchdog_default_ms: int


@dataclasses.dataclass(frozen=True)
class Start(Message):
    """Host -> device: start a run: zero the device clock and sequence numbers. ``seed`` is
    for emulators (a real board ignores it)."""

    TYPE: ClassVar[int] = 0x03
    FORMAT: ClassVar[str] = "<I"
    seed: int = 0


@dataclasses.dataclass(frozen=True)
class Sensor(Message):
    """Device -> host, at the sensor rate. Forces N, positions mm, times us."""

    TYPE: ClassVar[int] = 0x10
    FORMAT: ClassVar[str] = "<IQfffIqfffffI"
    seq: int
    time_us: int
    Fd_N: float
    ts_mm: float  # newest camera frame's spring deformation (NaN before the first)
    Fg_ref_N: float  # NaN where not fitted
    cam_frame_id: int  # 0xFFFFFFFF before the first frame
    cam_time_us: int  # the frame's own capture time (device clock; may be < 0 at start)
    dl_mm: float
    du_mm: float
    Fp_ref_N: float
    u1_applied_mm_s: float
    u2_applied_mm_s: float
    flags: int  # traction.contracts.Flags


@dataclasses.dataclass(frozen=True)
class CommandMsg(Message):
    """Host -> device: driver velocities (mm/s) and the watchdog timeout (ms) they hold for."""

    TYPE: ClassVar[int] = 0x20
    FORMAT: ClassVar[str] = "<IffH"
    seq: int
    u1_mm_s: float
    u2_mm_s: float
    watchdog_ms: int


@dataclasses.dataclass(frozen=True)
class Fault(Message):
    """Device -> host: something went wrong on the device (codes in docs/protocol.md)."""

    TYPE: ClassVar[int] = 0x30
    FORMAT: ClassVar[str] = "<HI32s"
    code: int
    detail: int
    text: bytes  # UTF-8, NUL-padded

    @property
    def message(self) -> str:
        return self.text.rstrip(b"\x00").decode("utf-8", "replace")

    @staticmethod
    def make(code: int, detail: int, text: str) -> Fault:
        return Fault(code, detail, text.encode("utf-8")[:32].ljust(32, b"\x00"))


@dataclasses.dataclass(frozen=True)
class Stop(Message):
    """Either way: host -> device stops the drivers; device -> host reports it stopped."""

    TYPE: ClassVar[int] = 0x40
    FORMAT: ClassVar[str] = "<H"
    reason: int = 0


def hello_problems(hello: Hello) -> list[str]:
    """What is incoherent in a HELLO, one phrase per field that names it (empty: coherent).

    Limits and calibration must be finite and positive, travel ranges non-empty (min < max),
    and the camera rate and watchdog at least 1. A coherent HELLO may still claim limits
    wider than the host's: the host caps them (``SupervisorSettings.from_hello``)."""
    out = []
    for name in (
        "ks_N_per_mm",
        "v1_max_mm_s",
        "v2_max_mm_s",
        "a1_max_mm_s2",
        "a2_max_mm_s2",
        "gauge_range_N",
    ):
        v = getattr(hello, name)
        if not (math.isfinite(v) and v > 0):
            out.append(f"{name} = {v!r} (must be finite and > 0)")
    for d in ("dl", "du"):
        lo, hi = getattr(hello, f"{d}_min_mm"), getattr(hello, f"{d}_max_mm")
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            out.append(f"{d}_min_mm..{d}_max_mm = {lo!r}..{hi!r} (must be finite with min < max)")
    if hello.camera_rate_hz < 1:
        out.append(f"camera_rate_hz = {hello.camera_rate_hz} (must be >= 1)")
    if hello.watchdog_default_ms < 1:
        out.append(f"watchdog_default_ms = {hello.watchdog_default_ms} (must be >= 1)")
    return out


MESSAGES: dict[int, type[Message]] = {
    m.TYPE: m for m in (HelloRequest, Hello, Start, Sensor, CommandMsg, Fault, Stop)
}

FAULT_WATCHDOG = 1  # no command within the timeout: drivers stopped
FAULT_BAD_FRAME = 2  # a frame from the host failed its CRC or length
FAULT_SEQ_GAP = 3  # a command's sequence number skipped
FAULT_BAD_COMMAND = 4  # a command was not finite: drivers stopped
FAULT_LIMIT = 5  # a command beyond the firmware's limits was clipped

STOP_HOST = 0  # host asked
STOP_WATCHDOG = 1
STOP_FAULT = 2
NO_FRAME = 0xFFFFFFFF


def encode(msg: Message) -> bytes:
    """One frame on the wire, both delimiters included: ``00 COBS(packet) 00``."""
    body = bytes([VERSION, msg.TYPE]) + msg.pack_body()
    packet = body + struct.pack("<H", crc16(body))
    return DELIMITER + cobs.encode(packet) + DELIMITER


def decode_frame(frame: bytes) -> Message:
    """Decode the bytes between two delimiters; raises :class:`ProtocolError`."""
    try:
        packet = cobs.decode(frame)
    except cobs.DecodeError as exc:
        raise ProtocolError("cobs", f"bad COBS: {exc}") from None
    if len(packet) < 4:
        raise ProtocolError("length", f"frame of {len(packet)} bytes is too short")
    body, (crc,) = packet[:-2], struct.unpack("<H", packet[-2:])
    if crc16(body) != crc:
        raise ProtocolError("crc", f"CRC mismatch: got {crc:#06x}, computed {crc16(body):#06x}")
    version, mtype = body[0], body[1]
    if version != VERSION:
        raise ProtocolError("version", f"protocol version {version}, expected {VERSION}")
    cls = MESSAGES.get(mtype)
    if cls is None:
        raise ProtocolError("type", f"unknown message type {mtype:#04x}")
    size = struct.calcsize(cls.FORMAT)
    if len(body) - 2 != size:
        raise ProtocolError(
            "length", f"{cls.__name__} body of {len(body) - 2} bytes, expected {size}"
        )
    return cls.unpack_body(body[2:])


class Decoder:
    """Incremental stream decoder with error counters; resynchronizes on delimiters.

    A run of more than :data:`MAX_FRAME` bytes without a delimiter is counted once as
    ``overlong`` when its byte ``MAX_FRAME + 1`` arrives, and it is dropped with everything
    up to the next delimiter (that tail is not decoded as a frame of its own)."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._discarding = False  # inside an over-long run: skip to the next delimiter
        self.frames = 0
        self.errors: dict[str, int] = {
            "crc": 0,
            "cobs": 0,
            "version": 0,
            "type": 0,
            "length": 0,
            "overlong": 0,
        }
        self.last_error = ""

    @property
    def error_count(self) -> int:
        return sum(self.errors.values())

    def feed(self, data: bytes) -> Iterator[Message]:
        """Messages completed by ``data``, in order."""
        for frame in self._split(bytes(data)):
            if not frame:
                continue  # back-to-back delimiters: resync filler
            try:
                msg = decode_frame(frame)
            except ProtocolError as exc:
                self.errors[exc.kind] += 1
                self.last_error = str(exc)
                continue
            self.frames += 1
            yield msg

    def _split(self, data: bytes) -> Iterator[bytes]:
        """The frames (bytes between delimiters) that ``data`` completes."""
        start, n = 0, len(data)
        while start <= n:
            end = data.find(DELIMITER, start)
            piece = data[start:] if end < 0 else data[start:end]
            if not self._discarding:
                self._buf += piece
                if len(self._buf) > MAX_FRAME:
                    self.errors["overlong"] += 1
                    self.last_error = f"more than {MAX_FRAME} bytes without a delimiter"
                    self._buf = bytearray()
                    self._discarding = True
            if end < 0:
                return
            frame, self._buf = bytes(self._buf), bytearray()
            skipped, self._discarding = self._discarding, False
            start = end + 1
            if not skipped:
                yield frame
