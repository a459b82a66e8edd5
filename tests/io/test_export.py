"""`traction export`: each format read back by an independent reader (pyarrow, the mcap
reader, scipy.io.loadmat) gives the log's columns bit for bit (``t_unix_ns`` exact int64),
its events and its metadata; an old log without ``t_unix_ns`` gets it derived and says so;
bad input is one ``traction: error:`` line."""

from __future__ import annotations

import json
import math
import re
import sys

import mcap.reader as mcap_reader
import numpy as np
import pyarrow.parquet as pq
import pytest
import scipy.io as sio

import traction
from traction.cli import main
from traction.contracts import Event
from traction.runlog import RunLog
from traction.runlog.export import EVENTS_TOPIC, RUN_TOPIC, export

#: odd ns: a float64 (256 ns apart up here) cannot hold them, so a float on the way shows
T0 = 1_797_000_000_000_000_001
CREATED = "2024-05-06T07:08:09+00:00"
CREATED_NS = 1_714_979_289 * 10**9


@pytest.fixture(scope="module")
def log() -> RunLog:
    """A short simulated run with NaN and inf in a column, odd wall-clock ns, and events
    (on a row, between rows, after the last row; one with a NaN in its data)."""
    sim = traction.simulate(duration_s=0.5)
    c = {k: np.array(v) for k, v in sim.columns.items()}
    c["cam_age_s"][3:6] = [math.nan, math.inf, -math.inf]
    c["t_unix_ns"] = T0 + np.arange(len(sim), dtype=np.int64) * 10_000_019
    t = c["t_s"]
    events = [
        Event(float(t[2]), "supervisor", "clip", "u1 clipped", {"u1": 5.0, "why": ["rate"]}),
        Event(float(t[10]) + 0.004, "controller", "mode", "pull µ", {"x": math.nan}),
        Event(float(t[-1]) + 1.0, "loop", "end", "", {}),
    ]
    return RunLog(c, events, dict(sim.meta))


@pytest.fixture(scope="module")
def old_log(log) -> RunLog:
    """The same run as a log written before ``t_unix_ns`` existed (and without events)."""
    cols = {k: v for k, v in log.columns.items() if k != "t_unix_ns"}
    return RunLog(cols, [], {**log.meta, "created_utc": CREATED})


def expected_event_ns(log: RunLog) -> list[int]:
    """The last row at or before each event, plus the event's offset from it in t_s."""
    t, ns = log["t_s"], log["t_unix_ns"]
    out = []
    for e in log.events:
        k = max(i for i in range(len(t)) if t[i] <= e.time_s)
        out.append(int(ns[k]) + round((e.time_s - t[k]) * 1e9))
    return out


EXPECTED_DATA = [{"u1": 5.0, "why": ["rate"]}, {"x": "nan"}, {}]


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def test_the_fixture_can_catch_a_float_on_the_way(log):
    ns = log["t_unix_ns"]
    assert ns.dtype == np.int64
    assert all(int(float(v)) != int(v) for v in ns[:5])
    assert expected_event_ns(log)[0] == int(ns[2])  # an event on a row: that row's clock


def test_parquet_has_the_columns_bit_for_bit_the_meta_and_the_events(log, tmp_path):
    out = export(log, "parquet", tmp_path / "run.parquet")
    table = pq.read_table(out)
    assert table.column_names == list(log.columns)
    for name, values in log.columns.items():
        assert same_bits(table[name].to_numpy(), values), name
    assert str(table.schema.field("t_unix_ns").type) == "int64"
    meta = table.schema.metadata
    assert json.loads(meta[b"traction.meta"]) == json.loads(json.dumps(log.meta))
    info = json.loads(meta[b"traction.export"])
    assert info["t_unix_ns_source"] == "recorded"
    assert info["events_file"] == "events.parquet"
    events = pq.read_table(tmp_path / "events.parquet").to_pylist()
    assert [e["t_s"] for e in events] == [e.time_s for e in log.events]
    assert [(e["source"], e["kind"], e["message"]) for e in events] == [
        (e.source, e.kind, e.message) for e in log.events
    ]
    assert [json.loads(e["data"]) for e in events] == EXPECTED_DATA
    assert [e["t_unix_ns"] for e in events] == expected_event_ns(log)


def test_parquet_beside_another_name_keeps_its_own_events_file(log, tmp_path):
    export(log, "parquet", tmp_path / "a" / "bench-7.parquet")
    assert pq.read_table(tmp_path / "a" / "bench-7.events.parquet").num_rows == 3
    assert not (tmp_path / "a" / "events.parquet").exists()


def read_mcap(path):
    with open(path, "rb") as fh:
        reader = mcap_reader.make_reader(fh)
        msgs = list(reader.iter_messages(log_time_order=False))  # as written
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return msgs, metadata


def test_mcap_has_a_message_per_row_at_its_wall_clock_the_events_and_the_meta(log, tmp_path):
    msgs, metadata = read_mcap(export(log, "mcap", tmp_path / "run.mcap"))
    rows = [(s, c, m) for s, c, m in msgs if c.topic == RUN_TOPIC]
    assert len(rows) == len(log)
    schema, channel, _ = rows[0]
    assert (schema.encoding, channel.message_encoding) == ("jsonschema", "json")
    props = json.loads(schema.data)["properties"]
    assert set(props) == set(log.columns) and props["t_unix_ns"] == {"type": "integer"}
    assert [m.log_time for _, _, m in rows] == log["t_unix_ns"].tolist()
    decoded = [json.loads(m.data) for _, _, m in rows]
    for name, values in log.columns.items():
        got = np.array([np.nan if d[name] is None else d[name] for d in decoded])
        finite = np.isfinite(values)
        assert [d[name] is None for d in decoded] == (~finite).tolist(), name
        assert same_bits(got[finite].astype(values.dtype), values[finite]), name
    assert [d["t_unix_ns"] for d in decoded] == log["t_unix_ns"].tolist()  # exact ints
    events = [(m.log_time, json.loads(m.data)) for _, c, m in msgs if c.topic == EVENTS_TOPIC]
    assert [t for t, _ in events] == expected_event_ns(log)
    assert [(e["t_s"], e["source"], e["kind"], e["message"]) for _, e in events] == [
        (e.time_s, e.source, e.kind, e.message) for e in log.events
    ]
    assert [e["data"] for _, e in events] == EXPECTED_DATA
    times = [m.log_time for _, _, m in msgs]
    assert times == sorted(times)  # rows and events interleaved by time
    meta = {k: json.loads(v) for k, v in metadata["traction.meta"].items()}
    assert meta == json.loads(json.dumps(log.meta))
    assert json.loads(metadata["traction.export"]["t_unix_ns_source"]) == "recorded"


def test_mat_has_a_variable_per_column_the_events_and_the_meta(log, tmp_path):
    mat = sio.loadmat(export(log, "mat", tmp_path / "run.mat"))
    for name, values in log.columns.items():
        assert mat[name].shape == (len(log), 1), name
        assert same_bits(mat[name].ravel(), values), name
    ev = mat["events"][0, 0]
    assert same_bits(ev["t_s"].ravel(), np.array([e.time_s for e in log.events]))
    assert ev["t_unix_ns"].ravel().tolist() == expected_event_ns(log)
    for field in ("source", "kind", "message"):
        texts = [str(x.item()) if x.size else "" for x in ev[field].ravel()]
        assert texts == [getattr(e, field) for e in log.events], field
    assert [json.loads(x.item()) for x in ev["data"].ravel()] == EXPECTED_DATA
    assert json.loads(mat["meta"].item()) == json.loads(json.dumps(log.meta))
    assert json.loads(mat["export_info"].item())["renamed"] == {}


def test_mat_names_are_valid_matlab_names(tmp_path):
    cols = {"t_s": np.array([0.0, 0.01]), "2nd-signal": np.array([1.0, 2.0])}
    cols |= {"end": np.array([3.0, 4.0]), "meta": np.array([5.0, 6.0])}
    cols["t_unix_ns"] = np.array([T0, T0 + 1])
    log = RunLog(cols, [], {"created_utc": CREATED})
    mat = sio.loadmat(export(log, "mat", tmp_path / "odd.mat"))
    renamed = json.loads(mat["export_info"].item())["renamed"]
    assert sorted(renamed.values()) == ["2nd-signal", "end", "meta"]
    for var, name in renamed.items():
        assert re.fullmatch(r"[A-Za-z][A-Za-z0-9_]{0,62}", var) and var not in ("end", "meta")
        assert same_bits(mat[var].ravel(), cols[name])
    assert json.loads(mat["meta"].item()) == {"created_utc": CREATED}  # not the column


def test_an_old_log_gets_its_wall_clock_from_created_utc_and_says_so(old_log, tmp_path):
    want = [CREATED_NS + round(t * 1e9) for t in old_log["t_s"]]
    table = pq.read_table(export(old_log, "parquet", tmp_path / "run.parquet"))
    assert table["t_unix_ns"].to_pylist() == want
    assert str(table.schema.field("t_unix_ns").type) == "int64"
    for name, values in old_log.columns.items():
        assert same_bits(table[name].to_numpy(), values), name
    info = json.loads(table.schema.metadata[b"traction.export"])
    assert info["t_unix_ns_source"].startswith("derived") and CREATED in info["t_unix_ns_source"]
    assert pq.read_table(tmp_path / "events.parquet").num_rows == 0
    msgs, metadata = read_mcap(export(old_log, "mcap", tmp_path / "run.mcap"))
    assert [m.log_time for _, _, m in msgs] == want
    assert "derived" in metadata["traction.export"]["t_unix_ns_source"]
    mat = sio.loadmat(export(old_log, "mat", tmp_path / "run.mat"))
    assert mat["t_unix_ns"].dtype == np.int64 and mat["t_unix_ns"].ravel().tolist() == want
    assert "derived" in json.loads(mat["export_info"].item())["t_unix_ns_source"]


# ---------------------------------------------------------------------------- the CLI
@pytest.fixture(scope="module")
def run_dir(log, tmp_path_factory):
    return log.save(tmp_path_factory.mktemp("export") / "run")


@pytest.fixture(scope="module")
def old_dir(old_log, tmp_path_factory):
    """A run folder without t_unix_ns (the error tests need no int64 column on disk)."""
    return old_log.save(tmp_path_factory.mktemp("export") / "old")


def test_the_cli_writes_each_format_beside_the_log_and_says_how_much(run_dir, log, capsys):
    for fmt in ("parquet", "mcap", "mat"):
        assert main(["export", str(run_dir), "--format", fmt]) == 0
        out = capsys.readouterr().out
        assert f"wrote {run_dir / ('run.' + fmt)} ({len(log)} rows" in out, out
        assert f"{len(log.events)} events" in out, out
    assert pq.read_table(run_dir / "run.parquet")["t_unix_ns"].to_pylist() == (
        log["t_unix_ns"].tolist()
    )
    assert pq.read_table(run_dir / "events.parquet").num_rows == len(log.events)
    assert not list(run_dir.glob(".*.part"))


def test_the_cli_writes_an_old_log_and_notes_the_derived_times(old_dir, old_log, tmp_path, capsys):
    out = tmp_path / "x" / "old.mcap"
    assert main(["export", str(old_dir), "--format", "mcap", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert f"wrote {out} ({len(old_log)} rows" in captured.out
    assert "no t_unix_ns" in captured.err and "created_utc" in captured.err


def one_error_line(capsys, rc, code, *needles):
    err = capsys.readouterr().err
    assert rc == code, err
    assert err.endswith("\n") and err.count("\n") == 1, err  # one line, no traceback
    assert err.startswith("traction: error: "), err
    for n in needles:
        assert n in err, (n, err)


def test_bad_input_is_one_line(old_dir, tmp_path, capsys):
    rc = main(["export", str(tmp_path / "nowhere"), "--format", "mat"])
    one_error_line(capsys, rc, 2, "nowhere: no such folder")
    (tmp_path / "a_file").write_text("x")
    rc = main(["export", str(tmp_path / "a_file"), "--format", "mat"])
    one_error_line(capsys, rc, 2, "a_file: a file, not a run folder")
    (tmp_path / "empty").mkdir()
    rc = main(["export", str(tmp_path / "empty"), "--format", "mat"])
    one_error_line(capsys, rc, 2, "not a run folder", "meta.json")
    rc = main(["export", str(old_dir), "--format", "hdf5"])
    one_error_line(capsys, rc, 2, "unknown format 'hdf5'", "parquet, mcap or mat")
    rc = main(["export", str(old_dir), "--format", "mat", "--out", str(tmp_path)])
    one_error_line(capsys, rc, 2, "is a folder")


def test_an_output_that_cannot_be_written_is_one_line(old_dir, tmp_path, capsys):
    (tmp_path / "a_file").write_text("")
    for fmt in ("parquet", "mcap", "mat"):
        out = tmp_path / "a_file" / f"run.{fmt}"
        rc = main(["export", str(old_dir), "--format", fmt, "--out", str(out)])
        one_error_line(capsys, rc, 1, f"cannot write {out}")
    assert (tmp_path / "a_file").read_text() == ""


def test_a_write_that_fails_midway_leaves_the_old_file_whole(
    old_dir, tmp_path, capsys, monkeypatch
):
    import errno
    import os

    def full_disk(fh, *args, **kwargs):
        fh.write(b"MATLAB 5.0 MAT-file, half of it")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(sio, "savemat", full_disk)
    out = tmp_path / "run.mat"
    out.write_bytes(b"the previous export")
    rc = main(["export", str(old_dir), "--format", "mat", "--out", str(out)])
    one_error_line(capsys, rc, 1, f"cannot write {out}", os.strerror(errno.ENOSPC))
    assert out.read_bytes() == b"the previous export"
    assert [p.name for p in tmp_path.iterdir()] == ["run.mat"]


@pytest.mark.parametrize(("fmt", "module"), [("parquet", "pyarrow"), ("mcap", "mcap")])
def test_a_missing_optional_library_names_the_pip_command(
    old_dir, tmp_path, capsys, monkeypatch, fmt, module
):
    for name in [m for m in sys.modules if m == module or m.startswith(module + ".")]:
        monkeypatch.setitem(sys.modules, name, None)  # import raises ImportError
    out = tmp_path / f"run.{fmt}"
    rc = main(["export", str(old_dir), "--format", fmt, "--out", str(out)])
    one_error_line(capsys, rc, 2, module, "pip install '.[export]'")
    assert not out.exists()
