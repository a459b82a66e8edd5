"""The run log's rows: formatted in Python in the loop's spare time, what is left by the
writer thread (issue 28 measured this against the C formatter it replaces: docs/performance.md),
the text in the order it was written, each line csv.writer's."""

from __future__ import annotations

import math
import time

from hypothesis import given, settings
from hypothesis import strategies as st

from traction.runlog.folder import _row_fields
from traction.runlog.recorder import _line
from traction.runlog.writer import TextRowFile

ROWS = st.lists(st.lists(st.floats(allow_nan=True), min_size=3, max_size=3), max_size=40)


def test_the_reference_line_is_csv_writers():
    """The line itself: csv.writer's line for the same fields (an independent writer)."""
    import csv
    import io

    row = [0.1, -0.0, 5, math.nan, 1e-7]
    buf = io.StringIO()
    csv.writer(buf).writerow(_row_fields(row))
    assert buf.getvalue() == _line(row)


@settings(max_examples=40, deadline=None)
@given(
    rows=ROWS, idles=st.lists(st.integers(0, 40), max_size=40), texts=st.sets(st.integers(0, 40))
)
def test_rows_text_and_spare_time_in_any_order_give_the_lines_in_order(
    tmp_path_factory, rows, idles, texts
):
    """Rows, text written between them and spare-time formatting at any points: the file is
    every line in the order written, whoever formatted it (the loop or the thread)."""
    path = tmp_path_factory.mktemp("rows") / "run.csv"
    f = TextRowFile(path, 60.0, _line)
    want = []
    for k, r in enumerate(rows):
        if k in texts:
            f.write(f"# text {k}\r\n")
            want.append(f"# text {k}\r\n")
        f.write_row(r)
        want.append(_line(r))
        if k in idles:
            f.idle(time.perf_counter() + 1.0)
    f.close()
    assert path.read_bytes().decode() == "".join(want)


def test_spare_time_formats_rows_until_its_time_and_the_thread_the_rest(tmp_path, monkeypatch):
    rows = [[float(k), k / 3.0, -k * 1e-7] for k in range(30)]
    f = TextRowFile(tmp_path / "run.csv", 60.0, _line)
    for r in rows:
        f.write_row(r)
    ticks = iter(range(10**6))
    monkeypatch.setattr(time, "perf_counter", lambda: float(next(ticks)))
    f.idle(5.0)  # time for five rows: the clock is read once before each
    done = sum(isinstance(x, str) for x in f._pending)
    assert done == 5
    monkeypatch.undo()
    f.idle(time.perf_counter() + 1000.0)
    assert all(isinstance(x, str) for x in f._pending)
    f.write_row([1.0, 2.0, 3.0])  # after the spare time: the thread formats it
    f.close()
    want = "".join(_line(r) for r in [*rows, [1.0, 2.0, 3.0]])
    assert (tmp_path / "run.csv").read_bytes().decode() == want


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
