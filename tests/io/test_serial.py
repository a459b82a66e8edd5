"""The serial plant on real pseudo-terminals against the firmware emulator."""

import math
import os
import threading
import time

import numpy as np
import pytest

from traction.estimation import PaperEstimator
from traction.metrics import run_metrics
from traction.plant import Command, Flags, SimulatedPlant, preset
from traction.plant.emulator import Emulator, EmulatorFaults, PtyTransport
from traction.plant.serial.plant import SerialLinkError, SerialPlant
from traction.reference import traction_profile
from traction.registry import make_controller
from traction.run.loop import LoopError, run_closed_loop

pytestmark = pytest.mark.exclusive  # on the wall clock (tests/conftest.py)


@pytest.fixture
def emulator():
    started = []

    def start(lockstep=0.01, faults=None, settings=None, seed=0):
        tr = PtyTransport()
        emu = Emulator(
            tr, settings or preset("bench"), lockstep_s=lockstep, faults=faults, seed=seed
        ).start()
        started.append(emu)
        return emu, tr.path

    yield start
    for emu in started:
        emu.stop()


def pid_run(plant, duration=None):
    s = preset("bench")
    ctrl = make_controller("pid", s.forceps, s.period_s)
    return run_closed_loop(
        plant, PaperEstimator(s.forceps), ctrl, traction_profile(), duration, seed=1
    )


def tracking(log):
    return run_metrics(log.columns, 8.0, None)


@pytest.mark.parametrize("lockstep", [0.01, None], ids=["lockstep", "wall-clock"])
def test_pid_over_the_pty_tracks_like_the_direct_simulation(emulator, lockstep):
    """The traction profile to 14 s (the grasp, then 6 s of the pull: the suite's time; the
    serial benchmark runs all 25 s on the wall clock). The errors' RMS within 20 % of the
    direct run's, and their peaks too in lockstep; on the wall clock a peak is one late
    frame's, so its margin is 50 % (on a loaded machine F_g's peak error read 0.0202 N
    against 0.0166 N, +22 %, while its RMS held)."""
    direct = tracking(pid_run(SimulatedPlant("bench", seed=1), 14.0))
    _, path = emulator(lockstep=lockstep)
    with SerialPlant(path, lockstep=lockstep is not None) as plant:
        log = pid_run(plant, 14.0)
    assert len(log) == 1400
    over = tracking(log)
    for f in ("Fg", "Fp"):
        for stat in ("rms", "max"):
            a, b = over[f]["tracking"][stat], direct[f]["tracking"][stat]
            rel = 0.5 if (stat == "max" and lockstep is None) else 0.2
            assert a == pytest.approx(b, rel=rel), (f, stat, a, b)
    assert np.isnan(log["Fg_true_N"]).all()  # hardware has no truth to log


def test_watchdog_stops_the_drivers_when_the_host_goes_silent(emulator):
    emu, path = emulator(lockstep=None)
    with SerialPlant(path, watchdog_ms=50) as plant:
        plant.reset(1)
        for _ in range(10):
            plant.write(Command(2.0, 0.5))
            m = plant.read()
        assert m.u1_applied_mm_s == pytest.approx(2.0)
        time.sleep(0.3)  # silence: no command for 300 ms > 50 ms
        m = plant.latest()
        assert m.u1_applied_mm_s == 0.0 and m.u2_applied_mm_s == 0.0
        assert m.flags & Flags.WATCHDOG_TRIPPED
        kinds = [e.kind for e in plant.pop_events()]
        assert "device_fault" in kinds and "device_stop" in kinds
        assert emu.stats["watchdog_trips"] == 1
        plant.write(Command(0.0, 0.0))  # a new command clears it, once the loop has seen it
        assert plant.read().flags & Flags.WATCHDOG_TRIPPED  # raised since the last read
        # the frames the device sent before the command reached it still carry the flag, and
        # a read reports every frame since the last (margin: a loaded machine delayed the
        # command past one period; 50 periods, 0.5 s, is the watchdog's 50 ms ten times)
        flags = []
        for _ in range(50):
            plant.write(Command(0.0, 0.0))
            flags.append(bool(plant.read().flags & Flags.WATCHDOG_TRIPPED))
            if len(flags) >= 2 and not any(flags[-2:]):
                break
        assert flags[-2:] == [False, False], flags  # cleared, and it stays cleared


def test_corrupted_bytes_are_counted_and_survived(emulator):
    emu, path = emulator(lockstep=None, faults=EmulatorFaults(corrupt_rate=0.01))
    # the subject is corruption, not silence: a 2 s link timeout (the default 0.5 s ended a
    # run once when the emulator's thread, in this process, was starved on a loaded machine)
    with SerialPlant(path, link_timeout_s=2.0) as plant:
        log = pid_run(plant, duration=2.0)
        errors = plant.decoder.error_count
        gaps = plant.counters["seq_gaps"]
    assert len(log) == 200 and log.meta["status"] == "complete"
    assert errors > 20 and gaps > 20  # about 0.66 corrupted bytes per 66-byte frame
    assert np.any(log["flags"].astype(int) & Flags.SEQ_GAP)
    for c in ("Fd_N", "dl_mm", "du_mm"):  # only frames that passed the CRC made it in
        assert np.all(np.isfinite(log[c]))


def test_a_disconnect_mid_run_ends_with_a_clear_error(emulator):
    _, path = emulator(lockstep=None, faults=EmulatorFaults(disconnect_at_s=0.5))
    with SerialPlant(path) as plant, pytest.raises(LoopError) as info:
        pid_run(plant, duration=5.0)
    log = info.value.runlog
    assert isinstance(info.value.__cause__, SerialLinkError)
    assert path in str(info.value)
    assert 0.3 < log["t_s"][-1] < 1.0  # the run stopped at the disconnect, not later
    assert any(e.kind == "loop_error" for e in log.events)


def test_a_restarted_emulator_is_reconnected_to(emulator, tmp_path):
    link = tmp_path / "device"
    emu1, path1 = emulator(lockstep=None)
    link.symlink_to(path1)
    # a lost port is seen at once; the 2 s link timeout (default 0.5 s) keeps a starved
    # emulator thread on a loaded machine from counting as a second loss
    plant = SerialPlant(str(link), reconnect_s=5.0, link_timeout_s=2.0)
    plant.reset(1)
    for _ in range(20):
        plant.write(Command(0.5, 0.0))
        plant.read()

    def restart():
        time.sleep(0.2)
        emu1.stop()  # the device goes away ...
        time.sleep(0.3)
        _, path2 = emulator(lockstep=None)  # ... and a new one comes up at the same link
        tmp = tmp_path / "device.tmp"
        tmp.symlink_to(path2)
        os.replace(tmp, link)

    t = threading.Thread(target=restart)
    t.start()
    for _ in range(200):
        plant.write(Command(0.5, 0.0))
        m = plant.read()
    t.join()
    kinds = [e.kind for e in plant.pop_events()]
    assert plant.counters["reconnects"] == 1 and "reconnected" in kinds
    assert math.isfinite(m.Fd_N) and m.u1_applied_mm_s == pytest.approx(0.5)
    plant.close()


def test_no_device_is_a_clear_error(tmp_path):
    with pytest.raises(SerialLinkError, match="cannot open"):
        SerialPlant(str(tmp_path / "nothing"))
    tr = PtyTransport()  # a port where nobody answers
    try:
        with pytest.raises(SerialLinkError, match="no HELLO"):
            SerialPlant(tr.path, handshake_timeout_s=0.3)
    finally:
        tr.close()


def test_a_stalled_device_gives_flagged_stale_measurements_then_recovers(emulator):
    _, path = emulator(lockstep=None, faults=EmulatorFaults(stall_at_s=0.3, stall_for_s=0.2))
    with SerialPlant(path) as plant:
        log = pid_run(plant, duration=1.5)
        stale = plant.counters["stale_reads"]
    flags = log["flags"].astype(int)
    t = log["t_s"]
    stale_rows = (flags & Flags.STALE) != 0
    assert stale > 5 and stale_rows.sum() == stale
    assert log.meta["status"] == "complete" and t[-1] > 1.4  # the run went on after the stall
    assert not stale_rows[t > 0.8].any()  # fresh frames again once the device talks
    # a stale row repeats the last fresh frame: its device time does not advance
    assert np.all(np.diff(t[stale_rows]) <= 1e-9) or stale_rows.sum() == 1


def test_realtime_runner_owns_the_period_over_the_pty(emulator):
    """With a pacer the serial plant does not sleep to its own period boundary (one clock),
    and the run keeps the pacer's grid."""
    from traction.run.realtime import Pacer, RealtimeSettings

    _, path = emulator(lockstep=None)
    pacer = Pacer(RealtimeSettings(rate_hz=100, lock_memory=False, yield_gil=True))
    with SerialPlant(path, lockstep=False) as plant:
        s = preset("bench")
        log = run_closed_loop(
            plant,
            PaperEstimator(s.forceps),
            make_controller("pid", s.forceps, s.period_s),
            traction_profile(),
            1.0,
            seed=1,
            pacer=pacer,
        )
        assert plant.paced is False
        assert plant._k == 0  # the plant's own period schedule never ran: one clock
    assert len(log) == 100 and pacer.n_done == 100
    assert np.all(pacer.latency[:100] >= 0.0)


def test_an_unread_emulator_drops_bytes_and_still_stops():
    """Nobody reads the pty: the device keeps running (a UART drops what nobody reads)
    instead of blocking on a full buffer, so stop() ends it."""
    tr = PtyTransport()
    emu = Emulator(tr, preset("bench"), lockstep_s=None).start()
    time.sleep(0.5)  # 500 frames: more than the pty buffer holds
    emu.stop()
    assert not emu._thread.is_alive()
    assert tr.dropped_bytes > 0


def test_when_only_the_devices_frames_stop_the_host_sends_stop_before_it_closes(emulator):
    """Issue 32, hazard 5: a one-way stall (the device sends nothing, it still hears): the
    host's link timeout ends the run with a STOP the device receives while the host's
    commands still keep its watchdog from tripping; before, the port was closed first and only
    the watchdog stopped the drivers."""
    emu, path = emulator(lockstep=None, faults=EmulatorFaults(stall_at_s=0.5, stall_for_s=60.0))
    with SerialPlant(path, link_timeout_s=0.3) as plant:
        with pytest.raises(LoopError) as info:
            pid_run(plant, 5.0)
    assert "no sensor frame" in str(info.value) and "STOP sent" in str(info.value)
    kinds = [e.kind for e in info.value.runlog.events]  # the run's log says it (it was lost)
    assert kinds.count("stop_sent") == 1 and kinds[-1] == "loop_error", kinds
    end = time.monotonic() + 5.0  # the emulator's thread reads it (margin for a busy machine)
    while time.monotonic() < end and not emu.stats["stops_received"]:
        time.sleep(0.05)
    assert emu.stats["stops_received"] >= 1
    assert emu.stats["watchdog_trips_at_first_stop"] == 0
