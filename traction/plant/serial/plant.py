"""The serial plant: the actuator board over pyserial, behind the Plant interface.

A ``serial.threaded.ReaderThread`` feeds every byte to the protocol's decoder; the newest
sensor frame is kept (newest-frame semantics), sequence gaps and decode errors are counted,
and device faults become events. ``read()`` paces the loop on the wall clock (it returns the
newest frame at the next period boundary; in lockstep it waits for the answer to the last
command). A frame older than ``stale_after_s`` is returned flagged ``STALE``; silence longer
than ``link_timeout_s``, a lost port or a device fault that stopped it end in a STOP sent to
the device (when the link still works) and a :class:`SerialLinkError` to the loop, after up
to ``reconnect_s`` of reconnection attempts. Nothing is ever replaced by a silent zero.

The port is opened exclusively (a second program cannot open it and interleave its bytes
with ours). The device's HELLO must be coherent (``protocol.hello_problems``: finite,
positive limits, non-empty travel ranges); otherwise the run is refused with a
:class:`SerialLinkError` that names the field. The limits it reports are capped by the
host's own (``SupervisorSettings.from_hello``): a device can narrow them, never widen them.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import serial
import serial.threaded

from traction.contracts import PERIOD_S, Command, Event, Flags, Measurement, Plant
from traction.plant.serial import protocol as P
from traction.plant.serial.link import SerialLinkError, _Link, _Reader

__all__ = ["SerialLinkError", "SerialPlant", "_Reader"]


class SerialPlant(Plant):
    """See the module docstring."""

    def __init__(
        self,
        port: str,
        period_s: float = PERIOD_S,
        baudrate: int = 921600,
        watchdog_ms: int = 100,
        lockstep: bool = False,
        stale_after_s: float = 0.05,
        link_timeout_s: float = 0.5,
        handshake_timeout_s: float = 2.0,
        reconnect_s: float = 0.0,
    ) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s = {period_s!r} must be > 0")
        if not 1 <= watchdog_ms <= 65535:
            raise ValueError(f"watchdog_ms = {watchdog_ms} must be in 1..65535")
        self.port, self.period_s, self.baudrate = port, period_s, baudrate
        self.watchdog_ms, self.lockstep = watchdog_ms, lockstep
        #: False: the caller (the real-time runner) keeps the period; read() does not sleep
        self.paced = True
        self.stale_after_s, self.link_timeout_s = stale_after_s, link_timeout_s
        self.handshake_timeout_s, self.reconnect_s = handshake_timeout_s, reconnect_s
        self._cond = threading.Condition()
        self._events: list[Event] = []
        self.counters = {
            "frames": 0,
            "seq_gaps": 0,
            "frames_lost": 0,
            "faults": 0,
            "reconnects": 0,
            "stale_reads": 0,
            "overruns": 0,
            "frames_held": 0,
        }
        self.hello: P.Hello | None = None
        self._thread: serial.threaded.ReaderThread | None = None
        self._gap = False
        self._bad_command = False
        self._awaiting = False
        self._last_read_seq = -1
        self._seed = 0
        self._connect()

    # ---------------------------------------------------------------- Plant
    def reset(self, seed: int | None = None) -> Measurement:
        self._seed = 0 if seed is None else int(seed) & 0xFFFFFFFF
        with self._cond:
            self._newest = None
            self._last_seq = None
            self._held, self._prev_frame, self._flags_since = None, None, 0
        first = self._start()
        if first is None:
            self._fail(f"no sensor frame from {self.port} after START")
        self._cmd_seq = 0
        self._last_read_seq = -1
        self._gap = False
        self._t0 = time.monotonic()
        self._k = 0
        self._bad_command = False
        self._awaiting = False
        self._meas = self._take(first)
        return self._meas

    def read(self) -> Measurement:
        """The newest measurement. After a ``write`` this waits: in lockstep for the device's
        answer, on the wall clock until the next period boundary (unless ``paced`` is False:
        then the caller keeps the period, and the newest frame is returned at once). Without
        a ``write`` since the last read it returns that measurement again."""
        if self._lost:
            self._reconnect_or_fail(f"link to {self.port} lost: {self._lost}")
        if not self._awaiting:
            return self._meas
        self._awaiting = False
        if self.lockstep:
            frame = self._wait(
                lambda: (
                    self._newest
                    if self._newest and self._newest.seq > self._last_read_seq
                    else None
                ),
                self.link_timeout_s,
            )
        elif not self.paced:  # an outside pacer (the real-time runner) owns the period
            frame = self._newest
        else:
            self._k += 1
            now = time.monotonic()
            due = self._t0 + self._k * self.period_s
            if now > due + self.period_s:  # the host fell behind (a pause): re-anchor
                missed = math.floor((now - due) / self.period_s) + 1
                self._t0 += missed * self.period_s
                due += missed * self.period_s
                self.counters["overruns"] += 1
                self._event(
                    "overrun",
                    f"host {now - due + missed * self.period_s:.3f} s late; schedule re-anchored",
                    missed_periods=missed,
                )
            if due > now:
                time.sleep(due - now)
            frame = self._newest
        if self._lost:
            self._reconnect_or_fail(f"link to {self.port} lost: {self._lost}")
            return self._meas
        age = time.monotonic() - self._newest_at
        if frame is None or age > self.link_timeout_s:
            self._reconnect_or_fail(f"no sensor frame from {self.port} for {age:.3f} s")
            return self._meas
        with self._cond:
            if self._held is not None:  # a frame the supervisor must see, newer than the last read
                frame, self._held = self._held, None
        self._meas = self._take(
            frame,
            stale=age > self.stale_after_s,  # the same frame again is no fault by itself
        )
        return self._meas

    def latest(self) -> Measurement | None:
        """The newest frame now, without pacing or waiting (for monitoring; not the loop)."""
        with self._cond:
            f = self._newest
        if f is None:
            return None
        m = self._take(f, consume=False)
        self._last_read_seq = max(self._last_read_seq, -1)
        return m

    def _take(self, f: P.Sensor, stale: bool = False, consume: bool = True) -> Measurement:
        with self._cond:  # the flags of every frame since the last read, this one's included
            flags = f.flags | self._flags_since
            if consume:
                self._flags_since = 0
        if stale:
            flags |= Flags.STALE
            self.counters["stale_reads"] += 1
        if self._gap:
            flags |= Flags.SEQ_GAP
            self._gap = False
        if self._bad_command:
            flags |= Flags.BAD_COMMAND
            self._bad_command = False
        self._last_read_seq = max(self._last_read_seq, f.seq)
        return Measurement(
            time_s=f.time_us / 1e6,
            seq=f.seq,
            Fd_N=f.Fd_N,
            ts_mm=f.ts_mm,
            cam_frame_id=-1 if f.cam_frame_id == P.NO_FRAME else f.cam_frame_id,
            cam_time_s=math.nan if f.cam_frame_id == P.NO_FRAME else f.cam_time_us / 1e6,
            dl_mm=f.dl_mm,
            du_mm=f.du_mm,
            Fg_ref_N=f.Fg_ref_N,
            Fp_ref_N=f.Fp_ref_N,
            u1_applied_mm_s=f.u1_applied_mm_s,
            u2_applied_mm_s=f.u2_applied_mm_s,
            flags=int(flags),
        )

    def write(self, cmd: Command) -> None:
        if self._lost:
            self._reconnect_or_fail(f"link to {self.port} lost: {self._lost}")
        self._awaiting = True
        if not cmd.is_finite():
            self._event("bad_command", f"non-finite command {cmd}: STOP sent", cmd=str(cmd))
            self._bad_command = True
            self._send(P.Stop(P.STOP_HOST))
            return
        self._send(P.CommandMsg(self._cmd_seq, cmd.u1_mm_s, cmd.u2_mm_s, self.watchdog_ms))
        self._cmd_seq = (self._cmd_seq + 1) & 0xFFFFFFFF

    def pop_events(self) -> list[Event]:
        with self._cond:
            ev, self._events = self._events, []
        return ev

    def close(self) -> None:
        try:
            self._send(P.Stop(P.STOP_HOST))
            time.sleep(0.01)
        except SerialLinkError:
            pass
        self._close_thread()

    def describe(self) -> dict[str, Any]:
        h = self.hello
        return {
            "plant": "SerialPlant",
            "port": self.port,
            "period_s": self.period_s,
            "lockstep": self.lockstep,
            "watchdog_ms": self.watchdog_ms,
            "device": None if h is None else {k: getattr(h, k) for k in h.__dataclass_fields__},
            "counters": dict(self.counters),
            "decoder_errors": dict(self.decoder.errors),
        }

    # --- the link: the port, its reader thread, the handshake, reconnection -------------------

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
        # _check_frame's state: a new link is a new stream of frames (a frame of the old
        # device held, or its time compared with the new one's, would be read as a fault)
        self._held: P.Sensor | None = None
        self._prev_frame: P.Sensor | None = None
        self._flags_since = 0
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
                    self._check_frame(m)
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

    def _check_frame(self, m: P.Sensor) -> None:
        """Every decoded frame, not only the ones the loop reads (the loop takes the newest,
        and a fault shorter than the host's lag would pass unseen): its flags are kept for
        the next read, and the first frame since that read which the supervisor must see
        (a reading not finite, a device time or camera frame id that did not go forward) is
        held and read in place of the newest."""
        self._flags_since |= m.flags
        prev, self._prev_frame = self._prev_frame, m
        if self._held is not None or prev is None or m.seq == 0:
            return
        cam = m.cam_frame_id != P.NO_FRAME
        bad = not all(map(math.isfinite, (m.Fd_N, m.dl_mm, m.du_mm))) or (
            cam and not math.isfinite(m.ts_mm)
        )
        back = m.time_us <= prev.time_us or (
            cam and prev.cam_frame_id != P.NO_FRAME and m.cam_frame_id < prev.cam_frame_id
        )
        if bad or back:
            self._held = m
            self.counters["frames_held"] += 1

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

    def _fail(self, why: str, stop_sent: bool = False) -> None:
        """Stop the device if the link still works, then raise a clear error."""
        try:
            self._send(P.Stop(P.STOP_FAULT))
            stop_sent = True
        except SerialLinkError:
            if not stop_sent:
                why += " (STOP could not be sent; the device's watchdog stops the drivers)"
        if stop_sent and "STOP" not in why:
            why += " (STOP sent)"
        self._event("link_failed", why)
        raise SerialLinkError(why)

    def _reconnect_or_fail(self, why: str) -> None:
        # STOP first, while the port is open: when only the device's frames stopped (a
        # one-way stall) this way still carries, and the drivers stop now, not when the
        # device's watchdog notices that the commands stopped too (issue 32)
        stop_sent = False
        try:
            self._send(P.Stop(P.STOP_FAULT))
            stop_sent = True
            self._event("stop_sent", f"{why}: STOP sent before the port is closed")
        except SerialLinkError:
            pass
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
        self._fail(why, stop_sent)
