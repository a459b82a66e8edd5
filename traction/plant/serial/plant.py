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

from traction.contracts import Command, Event, Flags, Measurement, Plant
from traction.plant.serial import protocol as P
from traction.plant.serial.link import SerialLinkError, _Reader, _SerialLink

__all__ = ["SerialLinkError", "SerialPlant", "_Reader"]


class SerialPlant(_SerialLink, Plant):
    """See the module docstring."""

    def __init__(
        self,
        port: str,
        period_s: float = 0.01,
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
        m = self._take(f)
        self._last_read_seq = max(self._last_read_seq, -1)
        return m

    def _take(self, f: P.Sensor, stale: bool = False) -> Measurement:
        flags = f.flags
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
