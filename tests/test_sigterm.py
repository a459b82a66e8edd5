"""SIGTERM ends a run like Ctrl-C: the plant closed (a device gets its STOP), the log closed
with status "terminated", exit status 143."""

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from traction.runlog import RunLog


def wait_for_rows(run_csv, rows, timeout_s=60.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if run_csv.exists() and run_csv.read_text().count("\n") > rows:
            return True
        time.sleep(0.05)
    return False


def test_sigterm_to_a_cli_run_closes_the_log_as_terminated(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "traction", "run", "--plant", "sim", "--realtime"]
    cmd += ["--spin-us", "500", "--duration", "600", "--out", str(out)]  # 10 min, paced
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for_rows(out / "run.csv", 100), "the run did not start"
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err
    assert "Traceback" not in err and "terminated" in err
    assert json.loads((out / "meta.json").read_text())["status"] == "terminated"
    log = RunLog.load(out)
    assert not log.truncated and 100 <= len(log) < 60000
    assert log.events[-1].kind == "terminated"
    assert (out / "timing.json").exists()


class UnhandledSigterm(Exception):
    pass


@pytest.fixture
def guard():
    """A SIGTERM the code under test does not handle fails the test, not the test process."""

    def unhandled(signum, frame):
        raise UnhandledSigterm("SIGTERM reached the test's own handler")

    previous = signal.signal(signal.SIGTERM, unhandled)
    yield unhandled
    signal.signal(signal.SIGTERM, previous)


def sigterm_when_rows(run_csv, rows=50):
    def go():
        if wait_for_rows(run_csv, rows):
            os.kill(os.getpid(), signal.SIGTERM)

    t = threading.Thread(target=go, daemon=True)
    t.start()
    return t


def test_sigterm_closes_the_simulated_plant(tmp_path, monkeypatch, capsys, guard):
    from traction.cli import main
    from traction.plant import SimulatedPlant

    closed = []
    monkeypatch.setattr(SimulatedPlant, "close", lambda self: closed.append(True))
    out = tmp_path / "run"
    before = signal.getsignal(signal.SIGTERM)
    t = sigterm_when_rows(out / "run.csv")
    rc = main(["simulate", "--duration", "100000", "--out", str(out)])
    t.join(5)
    assert rc == 143 and closed
    assert before is guard and signal.getsignal(signal.SIGTERM) is guard  # restored
    assert RunLog.load(out).meta["status"] == "terminated"
    assert "Traceback" not in capsys.readouterr().err


def test_sigterm_sends_stop_to_the_serial_device(tmp_path, guard):
    """The serial plant's close() sends STOP: a SIGTERMed run reaches it."""
    from traction.cli import main
    from traction.plant import preset
    from traction.plant.emulator import Emulator, PtyTransport
    from traction.plant.serial import protocol as P

    tr = PtyTransport()
    emu = Emulator(tr, preset("bench"), lockstep_s=0.01)
    seen = []
    handle = emu._handle

    def record(msg):
        seen.append(msg)
        handle(msg)

    emu._handle = record
    emu.start()
    try:
        out = tmp_path / "run"
        t = sigterm_when_rows(out / "run.csv")
        rc = main(
            ["run", "--plant", "serial", "--port", tr.path, "--lockstep"]
            + ["--duration", "100000", "--out", str(out)]
        )
        t.join(5)
        time.sleep(0.2)  # the emulator's reader takes the last bytes
    finally:
        emu.stop()
    assert rc == 143
    stops = [m for m in seen if isinstance(m, P.Stop)]
    assert stops and stops[-1].reason == P.STOP_HOST
    assert RunLog.load(out).meta["status"] == "terminated"


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))
