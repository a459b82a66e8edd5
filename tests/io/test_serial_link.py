"""The serial link against line noise, a second program and a device's HELLO; on real ptys."""

import dataclasses
import math
import os
import threading
import time

import numpy as np
import pytest

from traction.plant import Command, Flags, preset
from traction.plant.emulator import Emulator, PtyTransport
from traction.plant.serial import protocol as P
from traction.plant.serial.plant import SerialLinkError, SerialPlant

from .test_serial import emulator, pid_run  # noqa: F401 - the fixture

ABSURD = 3.4e38  # the largest f32: a device claiming no limit at all


class StrayBytes:
    """Writes one random non-zero byte every ``every_s`` into the host->device line (the
    pty's slave side, as a second writer on the wire would)."""

    def __init__(self, transport: PtyTransport, every_s: float = 0.1, seed: int = 0) -> None:
        self.fd, self.every_s, self.sent = transport.slave, every_s, 0
        self.rng = np.random.default_rng(seed)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self.every_s):
            try:
                os.write(self.fd, bytes([int(self.rng.integers(1, 256))]))
            except OSError:
                return
            self.sent += 1

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1)


@pytest.mark.parametrize(
    "lockstep",
    [0.01, pytest.param(None, marks=pytest.mark.exclusive)],  # on the wall clock: alone
    ids=["lockstep", "wall-clock"],
)
def test_stray_bytes_on_the_host_to_device_line_cost_no_command(lockstep):
    tr = PtyTransport()
    emu = Emulator(tr, preset("bench"), lockstep_s=lockstep).start()
    noise = StrayBytes(tr, 0.1)
    try:
        time.sleep(0.35)  # the line is noisy before the host even opens it
        with SerialPlant(tr.path, lockstep=lockstep is not None) as plant:
            log = pid_run(plant, duration=1.0)
        sent = noise.sent
    finally:
        noise.stop()
        emu.stop()
    assert log.meta["status"] == "complete" and len(log) == 100
    assert sent >= 3 and emu.decoder.error_count >= 1  # the noise arrived and was counted
    assert emu.stats["commands"] == 100 and emu.stats["seq_gaps"] == 0  # no command lost


def test_a_second_program_cannot_open_the_port(emulator):  # noqa: F811
    _, path = emulator(lockstep=0.01)
    with SerialPlant(path, lockstep=True) as plant:
        with pytest.raises(SerialLinkError, match="cannot open.*lock"):
            SerialPlant(path, lockstep=True, handshake_timeout_s=0.5)
        plant.reset(1)  # the first host is undisturbed
        plant.write(Command(0.5, 0.0))
        assert plant.read().u1_applied_mm_s == pytest.approx(0.5)


def test_a_port_hanging_up_while_the_reader_works_ends_it_cleanly(monkeypatch):
    """The pty hangs up while the reader thread handles data: its next ``in_waiting`` ioctl
    fails with a bare OSError (EIO), which pyserial's own loop lets escape the thread. The
    serial plant's reader ends instead, with the error as the lost connection's cause."""
    import tty

    import serial
    import serial.threaded

    from traction.plant.serial.plant import _Reader

    escaped, lost = [], []
    monkeypatch.setattr(threading, "excepthook", lambda a: escaped.append(a.exc_value))
    master, slave = os.openpty()
    tty.setraw(slave)
    ser = serial.serial_for_url(os.ttyname(slave), baudrate=921600, timeout=0.05)
    os.close(slave)

    class Slow(serial.threaded.Protocol):
        def data_received(self, data):
            time.sleep(0.1)  # busy when the line hangs up

        def connection_lost(self, exc):
            lost.append(exc)

    reader = _Reader(ser, Slow)
    reader.start()
    reader.connect()
    os.write(master, b"\x00\x01")
    time.sleep(0.03)
    os.close(master)  # hang up
    reader.join(timeout=2)
    ser.close()
    assert not reader.is_alive()
    assert escaped == []
    assert len(lost) == 1 and isinstance(lost[0], OSError)


class OddDevice(Emulator):
    """An emulator whose HELLO says what the test wants."""

    def __init__(self, *args, hello_changes=None, **kw) -> None:
        self.hello_changes = hello_changes or {}
        super().__init__(*args, **kw)

    def hello(self) -> P.Hello:
        return dataclasses.replace(super().hello(), **self.hello_changes)


@pytest.fixture
def odd_device():
    started = []

    def start(**changes):
        tr = PtyTransport()
        emu = OddDevice(tr, preset("bench"), lockstep_s=0.01, hello_changes=changes).start()
        started.append(emu)
        return tr.path

    yield start
    for emu in started:
        emu.stop()


@pytest.mark.parametrize(
    "changes,field",
    [
        ({"dl_min_mm": 40.0, "dl_max_mm": -40.0}, "dl_min_mm"),
        ({"du_min_mm": 5.0, "du_max_mm": 5.0}, "du_min_mm"),
        ({"v1_max_mm_s": math.nan}, "v1_max_mm_s"),
        ({"v2_max_mm_s": math.inf}, "v2_max_mm_s"),
        ({"a1_max_mm_s2": 0.0}, "a1_max_mm_s2"),
        ({"a2_max_mm_s2": -400.0}, "a2_max_mm_s2"),
        ({"gauge_range_N": 0.0}, "gauge_range_N"),
        ({"ks_N_per_mm": -2.5}, "ks_N_per_mm"),
        ({"dl_max_mm": math.inf}, "dl_min_mm"),
        ({"camera_rate_hz": 0}, "camera_rate_hz"),
    ],
)
def test_an_incoherent_hello_refuses_the_run_naming_the_field(odd_device, changes, field):
    path = odd_device(**changes)
    with pytest.raises(SerialLinkError, match=f"incoherent HELLO.*{field}") as info:
        SerialPlant(path, lockstep=True)
    assert "\n" not in str(info.value)


def test_the_cli_refuses_an_incoherent_device_with_one_line(odd_device, tmp_path, capsys):
    from traction.cli import main

    path = odd_device(dl_min_mm=40.0, dl_max_mm=-40.0)
    rc = main(
        ["run", "--plant", "serial", "--port", path, "--lockstep"]
        + ["--duration", "0.1", "--out", str(tmp_path / "run")]
    )
    err = capsys.readouterr().err.strip()
    assert rc != 0
    assert err.startswith("traction: error: ") and "\n" not in err and "dl_min_mm" in err
    assert "Traceback" not in err


def test_a_device_claiming_no_limits_is_capped_by_the_configured_ones(odd_device):
    """The issue's reproducer: a HELLO with v_max = 3.4e38 let Command(1e6, -1e6) through."""
    from traction.supervisor import Supervisor, SupervisorSettings

    path = odd_device(
        v1_max_mm_s=ABSURD,
        v2_max_mm_s=ABSURD,
        a1_max_mm_s2=ABSURD,
        a2_max_mm_s2=ABSURD,
        dl_min_mm=-ABSURD,
        dl_max_mm=ABSURD,
        gauge_range_N=ABSURD,
    )
    with SerialPlant(path, lockstep=True) as plant:
        hello = plant.hello
    configured = SupervisorSettings()
    limits = SupervisorSettings.from_hello(hello)
    for name in ("v1_max_mm_s", "v2_max_mm_s", "a1_max_mm_s2", "a2_max_mm_s2", "gauge_range_N"):
        assert getattr(limits, name) == getattr(configured, name), name
    assert (limits.dl_min_mm, limits.dl_max_mm) == (configured.dl_min_mm, configured.dl_max_mm)

    from tests.supervisor.test_supervisor import est, meas

    sup, T = Supervisor(limits, 0.01), 0.01
    out, applied = [], Command(0.0, 0.0)
    for k in range(8):  # drivers that do what they are sent; < 0.1 s: no stuck-gauge hold
        m = meas(k * T, u1_applied_mm_s=applied.u1_mm_s, u2_applied_mm_s=applied.u2_mm_s)
        applied = sup.step(k * T, m, est(k * T), Command(1e6, -1e6))
        out.append(applied)
    u1 = np.array([c.u1_mm_s for c in out])
    u2 = np.array([c.u2_mm_s for c in out])
    assert np.all(np.abs(u1) <= configured.v1_max_mm_s + 1e-9)
    assert np.all(np.abs(u2) <= configured.v2_max_mm_s + 1e-9)
    assert np.all(np.abs(np.diff(u1)) <= configured.a1_max_mm_s2 * T + 1e-9)
    assert np.abs(u2).max() == pytest.approx(configured.v2_max_mm_s)  # moving at the cap


def test_the_start_answer_is_the_seq_0_frame_not_a_frame_stamped_near_zero():
    """A device started 19 ms before the host's START sends frames stamped 19 ms: one of them
    arriving after START was sent is not the START's answer (taking it made the device's
    clock go back at the next frame: a latched stop, seen once in a loaded CI run). The
    answer is SENSOR seq 0 (docs/protocol.md, start-up)."""
    plant = Unplugged("offline", lockstep=False)  # the link's state only: no port

    def frame(seq: int, time_us: int) -> bytes:
        nan = float("nan")
        return P.encode(
            P.Sensor(seq, time_us, 0.0, nan, nan, 0xFFFFFFFF, 0, 0.0, 0.0, nan, 0.0, 0.0, 0)
        )

    plant._on_bytes(frame(19, 19_000))  # in flight from before the START
    assert plant._fresh_start_frame() is None
    plant._on_bytes(frame(0, 0))  # the START's answer
    assert plant._fresh_start_frame().seq == 0
    plant._on_bytes(frame(1, 1_000))
    assert plant._fresh_start_frame().seq == 0  # the answer, not the newest


class Unplugged(SerialPlant):
    """A serial plant with no port: its reader is fed bytes by the test (no pty, no clock)."""

    def _connect(self) -> None:
        self.decoder = P.Decoder()
        self._newest, self._newest_at, self._start_frame = None, 0.0, None
        self._hello, self._last_seq, self._lost = None, None, None
        self._held, self._prev_frame, self._flags_since = None, None, 0

    def feed(self, *frames: P.Sensor) -> None:
        self._newest_at = time.monotonic()
        self._on_bytes(b"".join(P.encode(f) for f in frames))
        self._awaiting = True  # as after a write


def frame(seq, t_us, Fd=0.5, cam=None, flags=0):
    return P.Sensor(
        seq, t_us, Fd, 0.1, math.nan, seq if cam is None else cam, t_us - 5000,
        0.0, 0.0, 0.0, 0.0, 0.0, flags,
    )  # fmt: skip


@pytest.mark.parametrize(
    "bad, why",
    [
        (frame(2, 20_000, Fd=math.nan), "a reading not finite"),
        (frame(2, 10_000), "the device's time did not go forward"),
        (frame(2, 20_000, cam=0), "the camera's frame id went back"),
    ],
)
def test_a_fault_between_two_reads_is_read_not_skipped(bad, why):
    """Issue 32: the loop reads the newest frame, so one bad frame between two reads (a
    fault shorter than the host's lag) reached no check. Now the first such frame since a
    read is the one read."""
    p = Unplugged("offline", lockstep=False)
    p.paced = False
    p.feed(frame(1, 10_000))
    assert p.read().seq == 1
    p.feed(bad, frame(3, 30_000))
    m = p.read()
    assert m.seq == 2, why
    assert p.counters["frames_held"] == 1
    assert p.read().seq == 2  # no write since: the same measurement
    p.feed(frame(4, 40_000))
    assert p.read().seq == 4  # then the newest again


def test_a_flag_raised_between_two_reads_reaches_the_next_read():
    p = Unplugged("offline", lockstep=False)
    p.paced = False
    p.feed(frame(1, 10_000))
    p.read()
    p.feed(frame(2, 20_000, flags=int(Flags.UPPER_AT_TRAVEL_LIMIT)), frame(3, 30_000))
    m = p.read()
    assert m.seq == 3 and m.flags & Flags.UPPER_AT_TRAVEL_LIMIT
    p.feed(frame(4, 40_000))
    assert not p.read().flags & Flags.UPPER_AT_TRAVEL_LIMIT  # said once
