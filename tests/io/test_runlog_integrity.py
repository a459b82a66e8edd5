"""Run logs: a cut or corrupt row is detected and dropped alone (never read with a wrong value),
a corrupt event drops only itself, old logs still load, and streaming keeps memory bounded."""

import csv
import json
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from traction.contracts import Event
from traction.estimation import PaperEstimator
from traction.plant import SimulatedPlant, preset
from traction.reference import traction_profile
from traction.registry import make_controller
from traction.run.loop import LoopError, run_closed_loop
from traction.runlog import (
    CHECK_COLUMN,
    COLUMNS,
    Recorder,
    RunLog,
    RunLogWarning,
    RunLogWriteError,
)


def pid_run(duration=1.0, out_dir=None):
    s = preset("bench")
    return run_closed_loop(
        SimulatedPlant(s, seed=1),
        PaperEstimator(s.forceps),
        make_controller("pid", s.forceps, 0.01),
        traction_profile(),
        duration,
        seed=1,
        out_dir=out_dir,
    )


@pytest.fixture(scope="module")
def truth():
    """The same run kept in memory only: the values a streamed log must give back."""
    return pid_run()


#: every column but the wall-clock compute time is the same in two runs of one seed
SAME = [c for c in COLUMNS if c not in ("compute_s", "t_unix_ns")]  # the host's clocks


@pytest.fixture
def streamed(tmp_path, truth):
    """A streamed run's folder and the log it returned (read back from disk)."""
    log = pid_run(out_dir=tmp_path)
    for c in SAME:  # streamed and read back == kept in memory, bit for bit
        assert np.array_equal(log[c], truth[c], equal_nan=True), c
    return tmp_path, log


def test_a_row_cut_anywhere_in_its_last_line_is_dropped_not_misread(streamed):
    streamed, truth = streamed
    text = (streamed / "run.csv").read_text()
    start = text.rstrip("\n").rfind("\n") + 1  # the last row's first character
    for cut in range(start + 1, len(text) - 1):  # every cut inside the row, terminator kept out
        (streamed / "run.csv").write_text(text[:cut])
        back = RunLog.load(streamed)
        assert len(back) == len(truth) - 1, cut
        assert back.truncated and "incomplete" in back.truncation
        for c in COLUMNS:
            assert np.array_equal(back[c], truth[c][:-1], equal_nan=True), (cut, c)


def test_the_issue_case_a_value_cut_short_is_not_read_as_a_shorter_number(tmp_path):
    cols = {c: np.zeros(3) for c in COLUMNS}
    cols["compute_s"] = np.array([1.0, 2.0, 29.123456789])
    RunLog(cols, [], {"status": "running"}).save(tmp_path)
    text = (tmp_path / "run.csv").read_text()
    cut = text.rindex("29.123456789") + len("29.1234")
    (tmp_path / "run.csv").write_text(text[:cut])  # the process died mid-write
    back = RunLog.load(tmp_path)
    assert list(back["compute_s"]) == [1.0, 2.0]


def test_a_corrupt_row_in_the_middle_is_dropped_alone_and_reported(streamed):
    streamed, truth = streamed
    lines = (streamed / "run.csv").read_text().splitlines(keepends=True)
    row = lines[50].split(",")
    row[3] = repr(float(row[3]) + 1e-3)  # still a number: only the checksum can tell
    lines[50] = ",".join(row)
    (streamed / "run.csv").write_text("".join(lines))
    with pytest.warns(RunLogWarning, match="row 50"):
        back = RunLog.load(streamed)
    assert len(back) == len(truth) - 1
    assert any("row 50" in s for s in back.skipped)
    keep = np.arange(len(truth)) != 49
    for c in COLUMNS:
        assert np.array_equal(back[c], truth[c][keep], equal_nan=True), c


def sample_events(n=6):
    return [
        Event(0.1 * k, "test", f"kind{k}", f'message, "quoted"\nline {k}', {"k": k, "x": [1, 2]})
        for k in range(n)
    ]


def test_one_malformed_event_drops_only_itself(tmp_path):
    events = sample_events()
    cols = {c: np.arange(3.0) for c in COLUMNS}
    RunLog(cols, events, {"status": "complete"}).save(tmp_path)
    with (tmp_path / "events.csv").open(newline="") as fh:
        rows = list(csv.reader(fh))
    rows[3][4] = rows[3][4][:-3]  # event 3 (index 2): its JSON cut short
    with (tmp_path / "events.csv").open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    with pytest.warns(RunLogWarning):
        back = RunLog.load(tmp_path)
    assert back.events == events[:2] + events[3:]
    assert len(back.skipped) == 1 and "event 3" in back.skipped[0]


def test_logs_without_the_checksum_column_still_load(tmp_path, truth):
    """A log written before the checksum column: its signals load unchanged."""
    RunLog(dict(truth.columns), sample_events(), {"status": "complete"}).save(tmp_path)
    assert len(truth) == 100
    for name in ("run.csv", "events.csv"):
        with (tmp_path / name).open(newline="") as fh:
            rows = list(csv.reader(fh))
        assert rows[0][-1] == CHECK_COLUMN
        with (tmp_path / name).open("w", newline="") as fh:
            csv.writer(fh).writerows(r[:-1] for r in rows)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        back = RunLog.load(tmp_path)
    assert not back.truncated and back.events == sample_events()
    for c in COLUMNS:
        assert np.array_equal(back[c], truth[c], equal_nan=True), c


def row(k):
    return {c: float(k) + i * 1e-3 for i, c in enumerate(COLUMNS)}


def test_a_streaming_recorder_keeps_a_bounded_tail_and_returns_the_whole_run(tmp_path):
    rec = Recorder({"x": 1}, out_dir=tmp_path, tail_rows=50, tail_events=5)
    most = 0
    for k in range(5000):
        rec.add(row(k))
        rec.set_last(u1_applied_mm_s=-float(k))
        rec.add_events([Event(float(k), "t", "e", "m")] if k % 100 == 0 else [])
        most = max(most, rec.memory_rows(), len(rec.events))
    assert most <= 51
    log = rec.finish("complete")
    assert len(log) == 5000 and len(log.events) == 50
    assert np.array_equal(log["t_s"], np.arange(5000.0))
    assert np.array_equal(log["u1_applied_mm_s"], -np.arange(5000.0))
    assert json.loads((tmp_path / "meta.json").read_text())["status"] == "complete"
    assert log.meta["x"] == 1


def test_a_long_streamed_loop_run_holds_a_bounded_number_of_rows(tmp_path, monkeypatch):
    """6000 periods through run_closed_loop: the recorder's in-memory rows stay at its tail."""
    import traction.run.loop as loop

    seen = []

    class Watched(Recorder):
        def add(self, r):
            super().add(r)
            seen.append(self.memory_rows())

    monkeypatch.setattr(loop, "Recorder", lambda **kw: Watched(**kw, tail_rows=200))
    log = pid_run(duration=60.0, out_dir=tmp_path)
    assert len(log) == 6000 and len(seen) == 6000
    assert max(seen) <= 201
    np.testing.assert_allclose(np.diff(log["t_s"]), 0.01, atol=1e-9)


def test_an_in_memory_recorder_still_keeps_every_row():
    rec = Recorder({})
    for k in range(300):
        rec.add(row(k))
    assert rec.memory_rows() == 300 and len(rec.finish()) == 300


def test_a_log_that_cannot_be_written_stops_the_run_and_keeps_the_tail(tmp_path):
    """run.csv on a full disk (/dev/full: ENOSPC on every write, even as root)."""
    out = tmp_path / "run"
    out.mkdir()
    (out / "run.csv").symlink_to("/dev/full")
    with pytest.raises(LoopError) as info:
        pid_run(duration=200.0, out_dir=out)
    exc = info.value
    assert isinstance(exc.write_error, RunLogWriteError) and "No space" in str(exc)
    tail = exc.runlog
    assert tail.truncated and "still in memory" in tail.truncation
    assert 0 < len(tail) < 20000  # stopped at the failure, not after 200 s
    np.testing.assert_allclose(np.diff(tail["t_s"]), 0.01, atol=1e-9)
    assert tail.events[-1].kind == "loop_error"
    meta = json.loads((out / "meta.json").read_text())  # the metadata still tells the truth
    assert meta["status"].startswith("error: RunLogWriteError")


def test_a_folder_that_takes_no_new_files_still_gets_its_final_status(tmp_path):
    """meta.json cannot be replaced atomically (its temporary is blocked, as in a read-only
    folder): it is rewritten in place, so the status is not left 'running'."""
    rec = Recorder({}, out_dir=tmp_path)
    for k in range(10):
        rec.add(row(k))
    (tmp_path / "meta.json.tmp").mkdir()
    log = rec.finish("complete")
    assert rec.write_error is None and len(log) == 10
    assert json.loads((tmp_path / "meta.json").read_text())["status"] == "complete"
    assert not RunLog.load(tmp_path).truncated


@settings(max_examples=200, deadline=None)
@given(
    values=st.lists(
        st.one_of(
            st.floats(allow_nan=True, allow_infinity=True),
            st.integers(-(2**63), 2**63 - 1),
            st.booleans(),
            st.integers(-(2**31), 2**31).map(np.int64),
        ),
        min_size=1,
        max_size=40,
    )
)
def test_a_row_line_is_the_csv_writers_line(values):
    """The recorder joins a row's fields itself (the loop writes one every period): the same
    line, byte for byte, that csv.writer writes for them."""
    import csv
    import io

    from traction.runlog.folder import _row_fields

    fields = _row_fields(values)
    buf = io.StringIO(newline="")
    csv.writer(buf).writerow(fields)
    assert ",".join(fields) + "\r\n" == buf.getvalue()
