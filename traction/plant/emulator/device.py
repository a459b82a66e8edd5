"""A firmware emulator: the simulated plant behind the wire protocol, on a pty or a port.

Free-running (default): the device's own clock ticks at ``rate_hz`` (1 kHz), the plant
advances one tick at a time on the wall clock (catching up if the OS was late), and every
tick sends a sensor frame (the camera fields change at 30 Hz, inside the plant).
``lockstep``: the plant advances by one control period per command and answers with one
frame: the same protocol on a simulated clock, for tests and for reproducible runs.

Watchdog: a command holds for its own ``watchdog_ms``; when none follows in time the drivers
stop, and the device sends FAULT(watchdog) and STOP(watchdog) once. A non-finite command
stops the drivers (FAULT bad command). Fault injection on what the device sends: drop or
corrupt bytes at a rate, delay frames, stall (send nothing) for a while, disconnect (close).

:func:`check_rates` is the sensor rate's and lockstep period's one check (the HELLO's u16
rate): the emulator, ``traction emulate`` and :class:`~traction.plant.emulator.serve.ServeSettings`
use it or its bounds.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections import deque

import numpy as np

from traction.contracts import Command, Flags
from traction.plant.serial import protocol as P
from traction.plant.sim.settings import PlantSettings
from traction.plant.sim.simulated import SimulatedPlant
from traction.settings import param, validate


@dataclasses.dataclass(frozen=True)
class EmulatorFaults:
    drop_rate: float = param(0.0, lo=0.0, hi=1.0, doc="probability each sent byte is dropped")
    corrupt_rate: float = param(0.0, lo=0.0, hi=1.0, doc="probability a sent byte is flipped")
    delay_s: float = param(0.0, lo=0.0, hi=10.0, unit="s", doc="extra latency of frames")
    stall_at_s: float = param(math.inf, lo=0.0, allow_inf=True, unit="s")
    stall_for_s: float = param(0.0, lo=0.0, unit="s", doc="send nothing for this long")
    disconnect_at_s: float = param(math.inf, lo=0.0, allow_inf=True, unit="s")
    reset_at_s: float = param(
        math.inf,
        lo=0.0,
        allow_inf=True,
        unit="s",
        doc="the device restarts: its clock, sequence and command from zero (the tissue stays)",
    )
    time_jump_at_s: float = param(
        math.inf,
        lo=0.0,
        allow_inf=True,
        unit="s",
        doc="the first two sensor frames from this time on stamped 2^64 - 1 us",
    )
    inject_at_s: float = param(
        math.inf,
        lo=0.0,
        allow_inf=True,
        unit="s",
        doc="stray COMMANDs at the drivers' top speed override the host's for 30 ms",
    )
    absurd_hello: bool = False  # the HELLO claims v_max 3.4e38 and a travel of 40..-40 mm

    def __post_init__(self) -> None:
        validate(self)


MAX_RATE_HZ = 65535  # the HELLO's sensor_rate_hz is a u16


def check_rates(
    rate_hz: float, lockstep_s: float | None, names: tuple[str, str] = ("rate_hz", "lockstep_s")
) -> None:
    """Raise ``ValueError`` unless the sensor rate is 1..65535 Hz and the lockstep period
    (if any) finite and > 0; ``names`` are the options' names in the message."""
    if not _in(rate_hz, 1.0, MAX_RATE_HZ):
        raise ValueError(f"{names[0]} {rate_hz!r}: the sensor rate must be 1..{MAX_RATE_HZ} Hz")
    if lockstep_s is not None and not _in(lockstep_s, 0.0, math.inf, lo_open=True):
        raise ValueError(f"{names[1]} {lockstep_s!r}: the lockstep period must be finite and > 0 s")


def _in(x: object, lo: float, hi: float, lo_open: bool = False) -> bool:
    try:
        v = float(x)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False
    return math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi


class Emulator:
    """See the module docstring. ``run()`` blocks; ``start()`` runs it in a thread."""

    def __init__(
        self,
        transport,
        settings: PlantSettings,
        rate_hz: float = 1000.0,
        lockstep_s: float | None = None,
        faults: EmulatorFaults | None = None,
        seed: int = 0,
        device_id: int = 0x7AC7,
    ) -> None:
        check_rates(rate_hz, lockstep_s)
        self.transport = transport
        self.rate_hz = rate_hz
        self.lockstep_s = lockstep_s
        tick = lockstep_s if lockstep_s else 1.0 / rate_hz
        internal = min(settings.internal_step_s, tick)
        self.settings = dataclasses.replace(settings, period_s=tick, internal_step_s=internal)
        self.faults = faults or EmulatorFaults()
        self.seed = seed
        self.device_id = device_id
        self.rng = np.random.default_rng(seed + 12345)
        self.decoder = P.Decoder()
        self.plant = SimulatedPlant(self.settings, seed=seed)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.stats = {
            "commands": 0,
            "frames_sent": 0,
            "watchdog_trips": 0,
            "seq_gaps": 0,
            "bad_commands": 0,
            "stopped_on_disconnect": False,
            "stops_received": 0,
            # the watchdog's trips when the first STOP came (a STOP after a trip came too late)
            "watchdog_trips_at_first_stop": None,
        }
        self.truth_peaks = {"Fg_N": -math.inf, "Fp_N": -math.inf}
        self._fired: set[str] = set()  # the one-shot faults done
        self._reset_run(seed)

    # ---------------------------------------------------------------- control
    def start(self) -> Emulator:
        self._thread = threading.Thread(target=self.run, name="emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self.transport.close()

    def _reset_run(self, seed: int) -> None:
        self.plant.reset(seed)
        self.seq = 0
        self.cmd = (0.0, 0.0)
        self.cmd_seq: int | None = None
        self.watchdog_deadline = math.inf
        self.tripped = False
        self.t0_wall = time.monotonic()
        self.ticks = 0
        self._pending: deque[tuple[float, bytes]] = deque()
        self._t_off = 0.0  # device clock = plant time - this (a restart sets it)
        self._jumps_left = 2  # the frames time_jump_at_s still stamps as nonsense
        self._fired = set()

    def hello(self) -> P.Hello:
        s = self.settings
        return P.Hello(
            device_id=self.device_id,
            firmware=(1 << 8) | 0,
            sensor_rate_hz=int(round(1.0 / s.period_s)) if not self.lockstep_s else 0,
            camera_rate_hz=int(round(s.camera.rate_hz)),
            flags=int(s.reference.enabled),
            ks_N_per_mm=s.forceps.ks_N_per_mm,
            v1_max_mm_s=3.4e38 if self.faults.absurd_hello else s.lower.v_max_mm_s,
            v2_max_mm_s=s.upper.v_max_mm_s,
            a1_max_mm_s2=min(s.lower.a_max_mm_s2, 1e30),
            a2_max_mm_s2=min(s.upper.a_max_mm_s2, 1e30),
            dl_min_mm=40.0 if self.faults.absurd_hello else s.lower.travel_min_mm,
            dl_max_mm=-40.0 if self.faults.absurd_hello else s.lower.travel_max_mm,
            du_min_mm=s.upper.travel_min_mm,
            du_max_mm=s.upper.travel_max_mm,
            gauge_range_N=s.gauge.range_N,
            watchdog_default_ms=100,
        )

    # ---------------------------------------------------------------- sending
    def _device_time(self) -> float:
        return self.plant.read().time_s

    def send(self, msg: P.Message) -> None:
        data = P.encode(msg)
        f = self.faults
        if f.drop_rate or f.corrupt_rate:
            arr = np.frombuffer(data, dtype=np.uint8).copy()
            if f.corrupt_rate:
                hit = self.rng.random(arr.size) < f.corrupt_rate
                arr[hit] ^= self.rng.integers(1, 256, hit.sum(), dtype=np.uint8)
            if f.drop_rate:
                arr = arr[self.rng.random(arr.size) >= f.drop_rate]
            data = arr.tobytes()
        self._pending.append((time.monotonic() + f.delay_s, data))
        self.stats["frames_sent"] += 1

    def _flush(self) -> None:
        now = time.monotonic()
        t = self._device_time()
        f = self.faults
        stalled = f.stall_at_s <= t < f.stall_at_s + f.stall_for_s
        while self._pending and self._pending[0][0] <= now:
            _, data = self._pending.popleft()
            if not stalled:
                self.transport.write(data)

    def sensor_frame(self) -> P.Sensor:
        m = self.plant.read()
        fid = P.NO_FRAME if m.cam_frame_id < 0 else m.cam_frame_id
        off = self._t_off
        cam_us = 0 if math.isnan(m.cam_time_s) else max(0, int(round((m.cam_time_s - off) * 1e6)))
        flags = m.flags | (Flags.WATCHDOG_TRIPPED if self.tripped else 0)
        time_us = int(round((m.time_s - off) * 1e6))
        if m.time_s >= self.faults.time_jump_at_s and self._jumps_left > 0:
            # the first two frames from then on, whatever the pacing: a device stepping late
            # (a loaded machine) skipped a 20 ms window of plant time, and the fault with it
            self._jumps_left -= 1
            time_us = 2**64 - 1  # CRC-valid, and nonsense
        msg = P.Sensor(
            self.seq,
            time_us,
            m.Fd_N,
            m.ts_mm,
            m.Fg_ref_N,
            fid,
            cam_us,
            m.dl_mm,
            m.du_mm,
            m.Fp_ref_N,
            m.u1_applied_mm_s,
            m.u2_applied_mm_s,
            int(flags),
        )
        self.seq += 1
        return msg

    # ---------------------------------------------------------------- receiving
    def _handle(self, msg: P.Message) -> None:
        if isinstance(msg, P.HelloRequest):
            self.send(self.hello())
        elif isinstance(msg, P.Start):
            self._reset_run(msg.seed)
            self.send(self.sensor_frame())
        elif isinstance(msg, P.CommandMsg):
            self.stats["commands"] += 1
            if self.cmd_seq is not None and msg.seq != self.cmd_seq + 1:
                self.stats["seq_gaps"] += 1
                self.send(P.Fault.make(P.FAULT_SEQ_GAP, msg.seq, "command sequence gap"))
            self.cmd_seq = msg.seq
            if not (math.isfinite(msg.u1_mm_s) and math.isfinite(msg.u2_mm_s)):
                self.stats["bad_commands"] += 1
                self.cmd = (0.0, 0.0)
                self.send(P.Fault.make(P.FAULT_BAD_COMMAND, msg.seq, "non-finite command"))
            else:
                self.cmd = (msg.u1_mm_s, msg.u2_mm_s)
            self.watchdog_deadline = self._device_time() + msg.watchdog_ms / 1000.0
            self.tripped = False
            if self.lockstep_s:
                self._advance()
                self.send(self.sensor_frame())
        elif isinstance(msg, P.Stop):
            self.stats["stops_received"] += 1
            if self.stats["watchdog_trips_at_first_stop"] is None:
                self.stats["watchdog_trips_at_first_stop"] = self.stats["watchdog_trips"]
            self.cmd = (0.0, 0.0)
            self.watchdog_deadline = math.inf
            if self.lockstep_s:
                self.plant.stop_now()
                self.send(self.sensor_frame())

    def _advance(self) -> None:
        """One tick of the device: its injected faults, the watchdog, then the plant."""
        t, f = self._device_time(), self.faults
        if t >= f.reset_at_s and "reset" not in self._fired:
            # a brown-out: the firmware restarts (clock, sequence, command, watchdog), the
            # instrument and the tissue stay where they are
            self._fired.add("reset")
            self._t_off, self.seq, self.cmd, self.cmd_seq = t, 0, (0.0, 0.0), None
            self.watchdog_deadline = math.inf
        if 0.0 <= t - f.inject_at_s < 0.03:  # another sender's commands win for 30 ms
            s = self.settings
            self.cmd = (s.lower.v_max_mm_s, s.upper.v_max_mm_s)
        if self._device_time() >= self.watchdog_deadline and not self.tripped:
            self.tripped = True
            self.cmd = (0.0, 0.0)
            self.stats["watchdog_trips"] += 1
            self.send(P.Fault.make(P.FAULT_WATCHDOG, self.seq, "watchdog: drivers stopped"))
            self.send(P.Stop(P.STOP_WATCHDOG))
        self.plant.write(Command(*self.cmd))
        self.plant.pop_events()
        tr = self.plant.truth()
        self.truth_peaks["Fg_N"] = max(self.truth_peaks["Fg_N"], tr.Fg_N)
        self.truth_peaks["Fp_N"] = max(self.truth_peaks["Fp_N"], tr.Fp_N)
        self.ticks += 1

    def run(self) -> None:
        tick = self.settings.period_s
        try:
            while not self._stop.is_set():
                if self._device_time() >= self.faults.disconnect_at_s:
                    # the host is gone: a firmware stops its drivers (its watchdog would too)
                    self.cmd = (0.0, 0.0)
                    self.plant.stop_now()
                    self.stats["stopped_on_disconnect"] = True
                    break
                if self.lockstep_s:
                    timeout = 0.05
                else:
                    due = self.t0_wall + (self.ticks + 1) * tick
                    timeout = max(0.0, due - time.monotonic())
                data = self.transport.read(timeout)
                if data:
                    for msg in self.decoder.feed(data):
                        self._handle(msg)
                if not self.lockstep_s:
                    # catch up on the wall clock, one frame per tick
                    while self.t0_wall + (self.ticks + 1) * tick <= time.monotonic():
                        self._advance()
                        self.send(self.sensor_frame())
                        if self.ticks % 1000 == 0 or self._stop.is_set():
                            break  # let reads (and a stop) in after a long catch-up
                self._flush()
        finally:
            self.transport.close()
