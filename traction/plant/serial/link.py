"""The serial plant's link: the port, its reader thread, the handshake and reconnection.

Mixed into :class:`~traction.plant.serial.plant.SerialPlant` (the behaviour is stated in
:mod:`traction.plant.serial.plant`'s docstring): the port opened exclusively, a
``serial.threaded.ReaderThread`` (:class:`_Reader`) feeding the protocol's decoder, the
newest sensor frame kept, sequence gaps counted, device faults and stops turned into
events; requests repeated until answered; the HELLO checked; a lost link reconnected
within ``reconnect_s`` or failed with a STOP and a :class:`SerialLinkError`.
"""

from __future__ import annotations

import time
from typing import Any

import serial
import serial.threaded

from traction.contracts import Event
from traction.plant.serial import protocol as P


class SerialLinkError(RuntimeError):
    """The device cannot be reached or talked to; the message says why."""


class _Reader(serial.threaded.ReaderThread):
    """pyserial's reader thread, ending cleanly when the port goes away: a hung-up pty or
    an unplugged adapter can raise a bare ``OSError`` (EIO from the ``in_waiting`` ioctl)
    that pyserial's loop does not catch; here it becomes the lost connection's cause."""

    def run(self) -> None:
        if not hasattr(self.serial, "cancel_read"):
            self.serial.timeout = 1
        self.protocol = self.protocol_factory()
        try:
            self.protocol.connection_made(self)
        except Exception as exc:  # noqa: BLE001 - as pyserial's own loop
            self.alive = False
            self.protocol.connection_lost(exc)
            self._connection_made.set()
            return
        error: BaseException | None = None
        self._connection_made.set()
        while self.alive and self.serial.is_open:
            try:
                data = self.serial.read(self.serial.in_waiting or 1)
            except (serial.SerialException, OSError) as exc:
                error = exc
                break
            if data:
                try:
                    self.protocol.data_received(data)
                except Exception as exc:  # noqa: BLE001 - reported as the loss's cause
                    error = exc
                    break
        self.alive = False
        self.protocol.connection_lost(error)
        self.protocol = None


class _Link(serial.threaded.Protocol):
    """Runs in the reader thread: bytes -> messages -> shared state."""

    def __init__(self, owner: _SerialLink) -> None:
        self.owner = owner

    def data_received(self, data: bytes) -> None:
        self.owner._on_bytes(data)

    def connection_lost(self, exc: BaseException | None) -> None:
        self.owner._on_lost(exc)


class _SerialLink:
    """The link half of :class:`~traction.plant.serial.plant.SerialPlant` (a mixin: the state
    lives on the plant; ``_take`` and ``_meas`` are the plant's)."""

    def _connect(self) -> None:
        try:
            ser = serial.serial_for_url(
                self.port, baudrate=self.baudrate, timeout=0.05, exclusive=True
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            raise SerialLinkError(f"cannot open {self.port}: {exc}") from None
        self.decoder = P.Decoder()
        self._newest: P.Sensor | None = None
        self._newest_at = 0.0
        self._start_frame: P.Sensor | None = None  # the device's SENSOR seq 0: START's answer
        self._hello: P.Hello | None = None
        self._last_seq: int | None = None
        self._lost: BaseException | None | bool = False
        self._thread = _Reader(ser, lambda: _Link(self))
        self._thread.start()
        self._thread.connect()
        hello = self._request(P.HelloRequest(0), lambda: self._hello)
        if hello is None:
            self._close_thread()
            raise SerialLinkError(
                f"no HELLO from {self.port} within {self.handshake_timeout_s} s (decoder: "
                f"{self.decoder.frames} frames, errors {self.decoder.errors}"
                + (f", last: {self.decoder.last_error}" if self.decoder.last_error else "")
                + "); is a device of protocol version 1 there?"
            )
        problems = P.hello_problems(hello)
        if problems:
            self._close_thread()
            raise SerialLinkError(
                f"incoherent HELLO from {self.port} (device {hello.device_id:#x}): "
                + "; ".join(problems)
                + "; run refused"
            )
        self.hello = hello
        self._event(
            "connected",
            f"device {hello.device_id:#x} on {self.port}, firmware "
            f"{hello.firmware >> 8}.{hello.firmware & 0xFF}, "
            f"{hello.sensor_rate_hz or 'lockstep'} Hz",
            device_id=hello.device_id,
        )

    def _close_thread(self) -> None:
        if self._thread is not None:
            try:
                self._thread.close()
            except Exception:  # noqa: BLE001 - closing a dead port may raise anything
                pass
            self._thread = None

    def _on_bytes(self, data: bytes) -> None:
        msgs = list(self.decoder.feed(data))
        now = time.monotonic()
        with self._cond:
            for m in msgs:
                if isinstance(m, P.Sensor):
                    if self._last_seq is not None and m.seq > self._last_seq + 1:
                        self.counters["seq_gaps"] += 1
                        self.counters["frames_lost"] += m.seq - self._last_seq - 1
                        self._gap = True
                    self._last_seq = m.seq
                    self._newest, self._newest_at = m, now
                    if m.seq == 0:  # only a START (or a device's restart) numbers a frame 0
                        self._start_frame = m
                    self.counters["frames"] += 1
                elif isinstance(m, P.Hello):
                    self._hello = m
                elif isinstance(m, P.Fault):
                    self.counters["faults"] += 1
                    self._event(
                        "device_fault",
                        f"device fault {m.code}: {m.message}",
                        code=m.code,
                        detail=m.detail,
                    )
                elif isinstance(m, P.Stop):
                    self._event(
                        "device_stop", f"device stopped (reason {m.reason})", reason=m.reason
                    )
            self._cond.notify_all()

    def _on_lost(self, exc: BaseException | None) -> None:
        with self._cond:
            self._lost = exc if exc is not None else True
            self._cond.notify_all()

    def _send(self, msg: P.Message) -> None:
        t = self._thread
        if t is None or not t.alive:
            raise SerialLinkError(f"link to {self.port} is down")
        try:
            t.write(P.encode(msg))
        except (serial.SerialException, OSError) as exc:
            raise SerialLinkError(f"write to {self.port} failed: {exc}") from None

    def _request(self, msg: P.Message, answered, retry_s: float = 0.25):
        """Send ``msg`` until ``answered()`` gives something (a lost or corrupted answer is
        asked for again), for at most ``handshake_timeout_s``."""
        end = time.monotonic() + self.handshake_timeout_s
        while time.monotonic() < end:
            self._send(msg)
            v = self._wait(answered, min(retry_s, max(0.0, end - time.monotonic())))
            if v or self._lost:
                return v
        return None

    def _fresh_start_frame(self) -> P.Sensor | None:
        """The device's answer to our START: SENSOR seq 0 (docs/protocol.md, start-up). Not
        "a frame stamped near zero": a device started less than that before our START sends
        such frames too, and taking one made the clock go back at the next frame (a stop)."""
        return self._start_frame

    def _start(self) -> P.Sensor | None:
        """Send START until its answer arrives; the answer, or None."""
        with self._cond:
            self._start_frame = None
        return self._request(P.Start(self._seed), self._fresh_start_frame)

    def _wait(self, pred, timeout: float):
        end = time.monotonic() + timeout
        with self._cond:
            while True:
                v = pred()
                if v or self._lost:
                    return v
                left = end - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)

    def _event(self, kind: str, message: str, **data: Any) -> None:
        t = self._newest.time_us / 1e6 if getattr(self, "_newest", None) else 0.0
        self._events.append(Event(t, "serial", kind, message, data))

    def _fail(self, why: str) -> None:
        """Stop the device if the link still works, then raise a clear error."""
        try:
            self._send(P.Stop(P.STOP_FAULT))
        except SerialLinkError:
            why += " (STOP could not be sent; the device's watchdog stops the drivers)"
        self._event("link_failed", why)
        raise SerialLinkError(why)

    def _reconnect_or_fail(self, why: str) -> None:
        self._close_thread()
        end = time.monotonic() + self.reconnect_s
        while time.monotonic() < end:
            try:
                self._connect()
            except SerialLinkError:
                time.sleep(0.1)
                continue
            self.counters["reconnects"] += 1
            self._event("reconnected", f"{why}; reconnected to {self.port}")
            first = self._start()
            if first is None:
                break
            self._last_read_seq = -1
            self._meas = self._take(first)
            return
        self._fail(why)
