"""The run log's rows formatted in C (traction.runlog.rowfmt) against the Python formatting they
replace: CPython's repr for every float, zlib's CRC-32, the reference's line for every row,
byte for byte; a streamed run's run.csv the same file with either engine."""

from __future__ import annotations

import math
import shutil
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from traction.runlog import rowfmt
from traction.runlog.folder import COLUMNS, RunLog, _row_fields
from traction.runlog.recorder import Recorder, _line
from traction.runlog.writer import RowFile

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")


def _c_lines(rows: list[list], n_cols: int) -> bytes:
    p, b = rowfmt.RowPacker(n_cols), rowfmt.RowBatch()
    for r in rows:
        assert p.pack(b, r), r
    p.format(b, len(b), [None])
    return bytes(b.out)


def _py_lines(rows: list[list]) -> bytes:
    return "".join(_line(r) for r in rows).encode()


def _doubles() -> np.ndarray:
    """Doubles where a shortest-digits formatter goes wrong if it can: random bit patterns
    (every exponent), powers of two and their neighbours (a lopsided rounding interval),
    subnormals, short decimals, repr's layout boundaries (1e16, 1e-4), the extremes."""
    rng = np.random.default_rng(18)
    bits = rng.integers(0, 2**64, 40_000, dtype=np.uint64, endpoint=False)
    k = np.arange(-1074, 1024, dtype=float)
    p2 = np.ldexp(1.0, k.astype(int))
    near = np.concatenate([np.nextafter(p2, 0), np.nextafter(p2, np.inf), p2, 1.5 * p2])
    short = np.arange(-3000, 3000) / 100.0
    tiny = np.array([5e-324, 1e-323, 2.2250738585072014e-308, 2.225073858507201e-308])
    edges = np.array([1e16, 9999999999999998.0, 1e15, 1e-4, 1e-5, 9.999999999999999e-5])
    extremes = np.array([1.7976931348623157e308, 0.0, -0.0, math.inf, -math.inf, math.nan])
    # the range formatted by exact integer arithmetic (1e-6 .. 2^52) and its edges: random
    # magnitudes, decimals of 1 to 17 digits and their neighbours, powers of ten
    mags = 10.0 ** rng.uniform(-7.0, 16.5, 40_000)
    dec = np.array(
        [float(f"{x:.{d}g}") for x, d in zip(mags[:8000], rng.integers(1, 18, 8000), strict=True)]
    )
    p10 = 10.0 ** np.arange(-8, 18)
    ranged = np.concatenate([mags, dec, np.nextafter(dec, 0), np.nextafter(dec, np.inf), p10])
    ranged = np.concatenate(
        [ranged, np.nextafter(p10, 0), np.nextafter(p10, np.inf), [1e-6, 2.0**52]]
    )
    xs = np.concatenate([bits.view(np.float64), near, short, tiny, edges, extremes, ranged])
    return np.concatenate([xs, -xs])


def test_every_float_as_repr_writes_it():
    """One field a row: the C line is repr(x) then its CRC, for about 237,000 doubles."""
    xs = _doubles()
    rows = [[float(x)] for x in xs]
    c = _c_lines(rows, 1).split(b"\r\n")
    py = _py_lines(rows).split(b"\r\n")
    bad = [(repr(r[0]), a, b) for r, a, b in zip(rows, c, py, strict=False) if a != b]
    assert len(c) == len(py) == len(rows) + 1 and not bad, bad[:5]


def test_c_repr_alone():
    for x in (0.1, 1 / 3, 2.0**-1074, 1e22, 1e23, 123456789012345678.0, -2.5e-7, math.nan):
        assert rowfmt.c_repr(x) == repr(x)


_any_int64 = st.integers(-(2**63), 2**63 - 1)
_cell = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(width=32).map(np.float32),
    st.floats(width=16).map(np.float16),
    st.floats().map(np.float64),
    _any_int64,
    _any_int64.map(np.int64),
    st.integers(0, 2**64 - 1).map(np.uint64),
    st.integers(-128, 127).map(np.int8),
    st.integers(-(2**31), 2**31 - 1).map(np.int32),
    st.integers(0, 2**16 - 1).map(np.uint16),
    st.integers(-(2**70), 2**70),  # beyond 64 bits: the row takes the Python path
    st.booleans(),  # written True/False by the reference: the Python path
)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(_cell, min_size=5, max_size=5), min_size=1, max_size=30))
def test_a_file_of_any_numbers_is_the_reference_file(tmp_path_factory, rows):
    """Rows of floats and integers of any kind, some only the Python path takes (a bool, an
    integer beyond 64 bits), written through the C path in their order: the same bytes as
    the reference's lines."""
    path = tmp_path_factory.mktemp("rows") / "run.csv"
    f = RowFile(path, 1.0, 5)
    f.write("a,b,c,d,e,crc32\r\n")
    for r in rows:
        f.write_row(r, _line)
    f.close()
    assert path.read_bytes() == b"a,b,c,d,e,crc32\r\n" + _py_lines(rows)


def test_text_written_between_rows_stays_between_them(tmp_path):
    f = RowFile(tmp_path / "mix.csv", 60.0, 2)
    f.write("head\r\n")
    f.write_row([1.0, 2.0], _line)
    f.write("# middle\r\n")
    f.write_row([3.0, 4.0], _line)
    f.close()
    want = "head\r\n" + _line([1.0, 2.0]) + "# middle\r\n" + _line([3.0, 4.0])
    assert (tmp_path / "mix.csv").read_bytes() == want.encode()


def test_a_bad_engine_name_is_refused_before_the_folder_is_touched(tmp_path, monkeypatch):
    out = tmp_path / "run"
    monkeypatch.setenv("TRACTION_LOG_ENGINE", "xyz")
    with pytest.raises(ValueError, match="TRACTION_LOG_ENGINE = 'xyz'"):
        Recorder({"run": "x"}, out_dir=out)
    assert not out.exists()


def test_which_rows_take_the_python_path():
    p, b = rowfmt.RowPacker(3), rowfmt.RowBatch()
    assert p.pack(b, [1.0, 2, np.float32(0.5)])
    assert not p.pack(b, [1.0, True, 0.5])  # a bool
    assert not p.pack(b, [1.0, 2**64, 0.5])  # beyond int64
    assert not p.pack(b, [1.0, "2", 0.5])  # not a number
    assert not p.pack(b, [1.0, 2.0])  # a row of the wrong length
    assert len(b) == 1 and len(b.cells) == 3 * struct.calcsize("=d")


def _recorded_rows() -> list[list]:
    """A closed loop's rows as the loop gave them (in memory), every column of a run."""
    from traction.run import simulate

    log = simulate(controller="pid", duration_s=2.0)
    cols = [log[c] for c in COLUMNS]
    ints = {"seq", "cam_frame_id", "flags", "t_unix_ns"}
    return [
        [int(col[k]) if c in ints else float(col[k]) for c, col in zip(COLUMNS, cols, strict=True)]
        for k in range(len(log["t_s"]))
    ]


def test_a_recorded_run_streams_to_the_same_file_with_either_engine(tmp_path, monkeypatch):
    """A recorded run's rows given to two streaming Recorders, one formatting in C and one
    in Python (TRACTION_LOG_ENGINE=python): the same run.csv, and it loads."""
    rows = _recorded_rows()
    files = {}
    for engine in ("compiled", "python"):
        monkeypatch.setenv("TRACTION_LOG_ENGINE", engine)
        rec = Recorder({"run": "x"}, out_dir=tmp_path / engine)
        assert rec._rows_in_c == (engine == "compiled")
        for r in rows:
            rec.add(dict(zip(COLUMNS, r, strict=True)))
        rec.finish("complete")
        files[engine] = (tmp_path / engine / "run.csv").read_bytes()
    assert len(rows) > 100 and files["compiled"] == files["python"]
    back = RunLog.load(tmp_path / "compiled")
    assert np.array_equal(back["t_s"], [r[0] for r in rows])


def test_the_reference_line_is_csv_writers():
    """(The reference itself: csv.writer's line for the same fields.)"""
    import csv
    import io

    row = [0.1, -0.0, 5, math.nan, 1e-7]
    buf = io.StringIO()
    csv.writer(buf).writerow(_row_fields(row))
    assert buf.getvalue() == _line(row)


def test_rows_formatted_in_spare_time_then_by_the_thread(tmp_path, monkeypatch):
    """The loop's spare time formats rows one at a time while the clock is before the time
    given (a clock that ticks once a look here); the thread formats the rest when it writes;
    the file is the reference's."""
    import itertools
    import time

    from traction.runlog import writer as runlog_writer

    rows = [[float(k), k, 0.1 * k] for k in range(120)]
    f = RowFile(tmp_path / "run.csv", 60.0, 3)  # (the thread writes only at close here)
    for r in rows[:20]:
        f.write_row(r, _line)
    ticks = itertools.count()
    monkeypatch.setattr(runlog_writer.time, "perf_counter", lambda: float(next(ticks)))
    f.idle(0.0)  # no spare time: nothing formatted
    assert f._batch.done == 0
    f.idle(next(ticks) + 5.5)  # (now 1) the looks at 2..6 come before 6.5: five rows
    assert f._batch.done == 5
    f.idle(next(ticks) + 1000.0)  # time enough for all
    assert f._batch.done == 20
    monkeypatch.undo()
    for r in rows[20:]:  # more than a batch holds: the spare time formats them all
        f.write_row(r, _line)
    f.idle(time.perf_counter() + 1000.0)
    batches = [b for b in f._pending if not isinstance(b, str)]
    assert len(batches) == 2 and all(b.done == len(b) <= f.BATCH_ROWS for b in batches)
    f.close()
    assert (tmp_path / "run.csv").read_bytes() == _py_lines(rows)


def test_a_real_time_run_formats_its_streamed_rows_between_cycles(tmp_path):
    """On the wall clock, streamed, the pacer hands the cycle's spare time to the log
    (rows are formatted there), detaches it at the end, and the log reads back whole."""

    from traction.plant import preset
    from traction.reference import step
    from traction.run import RigSpec, assemble
    from traction.run.realtime import Pacer, RealtimeSettings
    from traction.settings import override

    plant = override(preset("bench"), {"period_s": 0.002})
    rig = assemble(RigSpec(plant, "pid", reference=step("Fg", 0.3), duration_s=0.4, seed=1))
    calls = []
    pacer = Pacer(RealtimeSettings(rate_hz=500, lock_memory=False))
    real_wait = pacer.wait

    def wait(k):  # the pacer's idle hook, watched
        inner = pacer.idle
        if inner is not None and not getattr(inner, "watched", False):

            def watched(until):
                inner(until)
                calls.append(until)

            watched.watched = True
            pacer.idle = watched
        real_wait(k)

    pacer.wait = wait
    with rig.plant:
        log = rig.run(pacer=pacer, out_dir=tmp_path / "run")
    assert pacer.idle is None  # detached at the end
    # the hook runs in a cycle's spare time: on a busy machine fewer cycles have any (94 of
    # 200 measured with both cores taken by other work), so the margin is a tenth of them
    assert len(calls) > 20
    assert len(log["t_s"]) == 200 and not log.truncated
