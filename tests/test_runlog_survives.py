"""Run logs survive a crash: streamed, flushed every second, readable when truncated."""

import json
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from traction.estimation import PaperEstimator
from traction.plant import SimulatedPlant, preset
from traction.reference import traction_profile
from traction.registry import make_controller
from traction.run.loop import LoopError, run_closed_loop
from traction.runlog import COLUMNS, RunLog

CHILD = textwrap.dedent(
    """
    import sys, time
    from traction.control.simple import Hold
    from traction.estimation import PaperEstimator
    from traction.plant import SimulatedPlant, preset
    from traction.run.loop import run_closed_loop
    from traction.reference import traction_profile

    out, ticks = sys.argv[1], open(sys.argv[2], "w", buffering=1)

    class Slow(Hold):
        def __call__(self, t, est, ref):
            time.sleep(0.002)  # about 400 steps per wall-clock second
            ticks.write(f"{time.monotonic()} {round(t / 0.01)}\\n")
            return super().__call__(t, est, ref)

    s = preset("bench")
    run_closed_loop(SimulatedPlant(s, seed=1), PaperEstimator(s.forceps), Slow(),
                    traction_profile(), 200.0, seed=1, out_dir=out)
    """
)


def test_a_killed_run_leaves_a_log_with_all_but_the_last_second(tmp_path):
    out, ticks = tmp_path / "run", tmp_path / "ticks.txt"
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    proc = subprocess.Popen([sys.executable, str(script), str(out), str(ticks)])
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # let it run for about 3 s of wall clock
            lines = ticks.read_text().splitlines() if ticks.exists() else []
            if len(lines) > 2 and float(lines[-1].split()[0]) - float(lines[0].split()[0]) > 3:
                break
            time.sleep(0.1)
        proc.send_signal(signal.SIGKILL)
        killed_at = time.monotonic()
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    steps = [(float(a), int(b)) for a, b in (ln.split() for ln in ticks.read_text().splitlines())]
    log = RunLog.load(out)
    assert log.truncated and "never finished" in log.truncation
    assert json.loads((out / "meta.json").read_text())["status"] == "running"
    assert list(log.columns) == list(COLUMNS)
    # everything computed up to one second before the kill is on disk
    done_a_second_before = max(k for t, k in steps if t <= killed_at - 1.0)
    assert len(log) >= done_a_second_before
    assert len(log) <= steps[-1][1] + 1
    np.testing.assert_allclose(np.diff(log["t_s"]), 0.01, atol=1e-9)


def test_a_cut_off_last_row_is_dropped_and_reported(tmp_path):
    s = preset("bench")
    log = run_closed_loop(
        SimulatedPlant(s, seed=1),
        PaperEstimator(s.forceps),
        make_controller("pid", s.forceps, 0.01),
        traction_profile(),
        1.0,
        seed=1,
        out_dir=tmp_path,
    )
    back = RunLog.load(tmp_path)
    assert not back.truncated and len(back) == len(log) == 100
    for c in COLUMNS:
        assert np.array_equal(back[c], log[c], equal_nan=True), c
    text = (tmp_path / "run.csv").read_text()
    (tmp_path / "run.csv").write_text(text[: len(text) - 40])  # a crash mid-row
    cut = RunLog.load(tmp_path)
    assert cut.truncated and "incomplete" in cut.truncation and len(cut) == 99


class BoomPlant(SimulatedPlant):
    def write(self, cmd):
        if self.read().time_s >= 0.3:
            raise OSError("link gone")
        super().write(cmd)


def test_a_crashing_run_leaves_a_complete_partial_log(tmp_path):
    s = preset("bench")
    with pytest.raises(LoopError):
        run_closed_loop(
            BoomPlant(s),
            PaperEstimator(s.forceps),
            make_controller("pid", s.forceps, 0.01),
            traction_profile(),
            1.0,
            out_dir=tmp_path,
        )
    back = RunLog.load(tmp_path)
    assert not back.truncated  # the loop closed the log itself
    assert back.meta["status"].startswith("error: OSError")
    assert [e.kind for e in back.events][-1] == "loop_error"
    assert len(back) == 31


REALTIME_CHILD = textwrap.dedent(
    """
    import sys
    from traction.plant import preset
    from traction.run import RigSpec, assemble
    from traction.run.realtime import Pacer, RealtimeSettings
    from traction.settings import override

    out, period = sys.argv[1], float(sys.argv[2])
    plant = override(preset("bench"), {"period_s": period})
    rig = assemble(RigSpec(plant, "pid", duration_s=30.0, seed=1))
    pacer = Pacer(RealtimeSettings(rate_hz=1.0 / period, spin_s=0.002, lock_memory=False))
    with rig.plant:
        rig.run(out_dir=out, pacer=pacer)
    """
)


@pytest.mark.exclusive  # on the wall clock, against another process (tests/conftest.py)
@pytest.mark.parametrize("period_s", [0.01, 0.001], ids=["100Hz", "1kHz"])
def test_a_killed_real_time_run_loses_at_most_a_tenth_of_a_second(tmp_path, period_s):
    """Issue 32, hazard 8: a SIGKILLed 100 Hz real-time run lost 0.41 s and about 1 s of rows
    (the log's writers woke every second). The loop now writes its log out every 50 ms in
    its spare time: from the kill back to the last row's wall clock, at most 0.1 s (the
    issue's target; the 50 ms between the spills is the margin)."""
    out = tmp_path / "run"
    script = tmp_path / "child.py"
    script.write_text(REALTIME_CHILD)
    proc = subprocess.Popen([sys.executable, str(script), str(out), str(period_s)])
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # until the log holds 1.5 s of rows
            csv = out / "run.csv"
            if csv.exists() and csv.stat().st_size > 0:
                rows = csv.read_bytes().count(b"\n") - 1
                if rows * period_s > 1.5:
                    break
            time.sleep(0.05)
        killed_ns = time.time_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    log = RunLog.load(out)
    assert log.truncated and len(log) * period_s > 1.5
    lost_s = (killed_ns - int(log["t_unix_ns"][-1])) / 1e9
    print(f"SIGKILL at {1 / period_s:.0f} Hz: {lost_s:.3f} s of rows lost")  # pytest -s shows it
    assert 0.0 <= lost_s <= 0.1, f"{lost_s:.3f} s of rows lost"
