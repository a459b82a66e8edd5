"""A run for other tools: Parquet (pandas, polars, DuckDB), MCAP (Foxglove, PlotJuggler),
MATLAB (``.mat``); pyarrow and mcap are optional: the ``export`` extra (:mod:`traction.extras`).

Each holds the signals (the log's columns unchanged: float64, ``t_unix_ns`` exact int64),
the events and the meta. ``t_unix_ns`` is the host's wall clock at the row; a log older than
it gets it derived from ``meta["created_utc"]`` + ``t_s``, and the export's metadata says so
(``t_unix_ns_source``). An event's ``t_unix_ns``: its row's plus its offset in ``t_s``.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import heapq
import importlib
import json
import math
import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from traction._version import __version__
from traction.extras import install_hint
from traction.runlog.folder import RunLog, _jsonable

FORMATS = ("parquet", "mcap", "mat")
INSTALL = install_hint("export")
RUN_TOPIC = "/traction/run"
EVENTS_TOPIC = "/traction/events"


class ExportError(ValueError):
    """A run that cannot be exported as asked (bad input: the CLI's exit code 2)."""


def read_run(folder: str | Path) -> RunLog:
    """Read a run folder, with a one-line error when it is not one.

    Parameters
    ----------
    folder : str or Path
        A run folder: ``meta.json``, ``events.csv`` and ``run.csv`` or ``run.csv.gz``.

    Returns
    -------
    RunLog
        The run, as :meth:`RunLog.load` reads it.
    """
    folder = Path(folder)
    if not folder.is_dir():
        what = "a file, not a run folder" if folder.exists() else "no such folder"
        raise ExportError(f"{folder}: {what}")
    missing = [n for n in ("meta.json", "events.csv") if not (folder / n).is_file()]
    if not (folder / "run.csv").is_file() and not (folder / "run.csv.gz").is_file():
        missing.append("run.csv")
    if missing:
        raise ExportError(f"{folder}: not a run folder (no {', '.join(missing)})")
    return RunLog.load(folder)


def default_out(folder: str | Path, fmt: str) -> Path:
    """Where :func:`export` writes when not told.

    Parameters
    ----------
    folder : str or Path
        The run folder.
    fmt : str
        One of :data:`FORMATS`.

    Returns
    -------
    Path
        ``folder/run.parquet``, ``folder/run.mcap`` or ``folder/run.mat``.
    """
    return Path(folder) / f"run.{_check_format(fmt)}"


def events_path(out: str | Path) -> Path:
    """The Parquet events file beside the signals file ``out``.

    Parameters
    ----------
    out : str or Path
        The signals file.

    Returns
    -------
    Path
        ``events.parquet`` beside ``run.parquet``, ``NAME.events.parquet`` beside any other
        ``NAME.parquet`` (several runs can share a folder).
    """
    out = Path(out)
    return out.with_name("events.parquet" if out.stem == "run" else f"{out.stem}.events.parquet")


def export(folder_or_runlog: str | Path | RunLog, fmt: str, out: str | Path | None = None) -> Path:
    """Write a run as Parquet, MCAP or MATLAB.

    Parameters
    ----------
    folder_or_runlog : str, Path or RunLog
        A run folder, or a run already in memory.
    fmt : str
        ``"parquet"``, ``"mcap"`` or ``"mat"``: :func:`write_parquet`, :func:`write_mcap`,
        :func:`write_mat`.
    out : str or Path, optional
        The file to write (its folder is made); default :func:`default_out`. Needed for a
        RunLog in memory.

    Returns
    -------
    Path
        The file written (for Parquet, the signals; the events are beside it).
    """
    fmt = _check_format(fmt)
    if isinstance(folder_or_runlog, RunLog):
        if out is None:
            raise ExportError("exporting a RunLog from memory needs out (a file path)")
        log = folder_or_runlog
    else:
        log = read_run(folder_or_runlog)
        out = default_out(folder_or_runlog, fmt) if out is None else out
    out = Path(out)
    if out.is_dir():
        raise ExportError(f"{out}: is a folder; give a file path (e.g. {out / f'run.{fmt}'})")
    writer = {"parquet": write_parquet, "mcap": write_mcap, "mat": write_mat}[fmt]
    writer(log, out)
    return out


def write_parquet(log: RunLog, out: str | Path) -> Path:
    """The signals as Parquet in ``out``, the events in :func:`events_path` ``(out)`` (a
    table of their own, so any Parquet reader gets them as rows).

    Parameters
    ----------
    log : RunLog
        The run.
    out : str or Path
        The signals file.

    Returns
    -------
    Path
        ``out`` (the meta, JSON, in its schema metadata under ``traction.meta``).
    """
    pa, pq = _need("pyarrow", "pyarrow.parquet")
    out = Path(out)
    columns, ev, info = _prepare(log)
    info["events_file"] = events_path(out).name
    meta = {b"traction.meta": _dumps(log.meta), b"traction.export": _dumps(info)}
    table = pa.table({n: pa.array(v) for n, v in columns.items()}).replace_schema_metadata(meta)
    types = {"t_s": pa.float64(), "t_unix_ns": pa.int64()}
    events = pa.table({k: pa.array(v, types.get(k, pa.string())) for k, v in ev.items()})
    events = events.replace_schema_metadata({b"traction.export": _dumps(info)})
    with _opened(out) as fh:
        pq.write_table(table, fh)
    with _opened(events_path(out)) as fh:
        pq.write_table(events, fh)
    return out


def write_mcap(log: RunLog, out: str | Path) -> Path:
    """The run as MCAP, JSON messages with JSON schemas (Foxglove and PlotJuggler plot it):
    a message per row on ``/traction/run`` (log time ``t_unix_ns``), the events on
    ``/traction/events``, the meta in a metadata record ``traction.meta`` (values JSON).

    Parameters
    ----------
    log : RunLog
        The run.
    out : str or Path
        The file.

    Returns
    -------
    Path
        ``out``; NaN and inf are ``null`` in the messages (JSON has no NaN).
    """
    (writer_mod,) = _need("mcap.writer")
    out = Path(out)
    columns, ev, info = _prepare(log)
    row_props = {n: "integer" if v.dtype.kind in "iu" else "number" for n, v in columns.items()}
    ev_props = dict.fromkeys(("source", "kind", "message"), "string")
    ev_props |= {"t_s": "number", "t_unix_ns": "integer", "data": "object"}
    names = list(columns)
    values = zip(*(_json_values(v) for v in columns.values()), strict=True)
    rows = (
        (int(t), 1, json.dumps(dict(zip(names, r, strict=True)), allow_nan=False).encode())
        for t, r in zip(columns["t_unix_ns"], values, strict=True)
    )
    events = sorted(
        (int(t), 0, _dumps({**{c: ev[c][k] for c in ev}, "data": json.loads(ev["data"][k])}))
        for k, t in enumerate(ev["t_unix_ns"])
    )
    with _opened(out) as fh:
        w = writer_mod.Writer(fh)
        w.start(profile="", library=f"traction {__version__}")
        channels = [
            w.register_channel(
                topic, "json", w.register_schema(name, "jsonschema", _schema(name, doc, props))
            )
            for topic, name, doc, props in (
                (EVENTS_TOPIC, "traction.Event", "an event of the run", ev_props),
                (RUN_TOPIC, "traction.Run", "one control period (null: NaN or inf)", row_props),
            )
        ]
        seq = [0, 0]
        for t, ch, data in heapq.merge(events, rows, key=lambda m: m[0]):  # by log time
            w.add_message(channels[ch], t, data, t, sequence=seq[ch])
            seq[ch] += 1
        w.add_metadata("traction.meta", {str(k): _dumps(v).decode() for k, v in log.meta.items()})
        w.add_metadata("traction.export", {k: _dumps(v).decode() for k, v in info.items()})
        w.finish()
    return out


def write_mat(log: RunLog, out: str | Path) -> Path:
    """The run as a MATLAB file (``load('run.mat')``; Octave reads it too).

    Parameters
    ----------
    log : RunLog
        The run.
    out : str or Path
        The file.

    Returns
    -------
    Path
        ``out``: one column vector per signal (a name MATLAB rejects is made valid, the
        renames listed in ``export_info``), ``t_unix_ns`` int64; ``events`` a struct whose
        fields are columns (``events.kind{3}``, its ``data`` JSON text); ``meta`` the run's
        metadata as JSON text (``jsondecode(meta)``).
    """
    from scipy.io import savemat

    out = Path(out)
    columns, ev, info = _prepare(log)
    variables: dict[str, Any] = {"events": None, "meta": None, "export_info": None}
    renamed = {}
    for name, values in columns.items():
        var = _matlab_name(name, set(variables))
        variables[var] = values
        if var != name:
            renamed[var] = name
    variables["events"] = {  # a struct of columns: numbers in vectors, text in cell arrays
        k: np.asarray(v, dtype=object if isinstance(v, list) else None).reshape(-1, 1)
        for k, v in ev.items()
    }
    info["renamed"] = renamed
    variables["meta"] = _dumps(log.meta).decode()
    variables["export_info"] = _dumps(info).decode()
    with _opened(out) as fh:
        savemat(fh, variables, oned_as="column", do_compression=True, long_field_names=True)
    return out


# ---------------------------------------------------------------------------- helpers
def _check_format(fmt: str) -> str:
    if fmt not in FORMATS:
        raise ExportError(f"unknown format {fmt!r}: parquet, mcap or mat")
    return fmt


def _need(*modules: str) -> tuple:
    try:
        return tuple(importlib.import_module(m) for m in modules)
    except ImportError:
        lib = modules[0].split(".")[0]
        raise ExportError(f"exporting needs {lib}, not installed: {INSTALL}") from None


def _created_ns(meta: dict) -> tuple[int, str]:
    """The run's start from ``meta["created_utc"]``, ns since the epoch, and a note saying so."""
    created = meta.get("created_utc")
    try:
        when = _dt.datetime.fromisoformat(str(created))
    except ValueError:
        return 0, "derived: t_s from the Unix epoch (the log has no t_unix_ns, no created_utc)"
    if when.tzinfo is None:
        when = when.replace(tzinfo=_dt.UTC)
    ns = (when - _dt.datetime(1970, 1, 1, tzinfo=_dt.UTC)) // _dt.timedelta(microseconds=1) * 1000
    return ns, (
        f"derived: meta created_utc ({created}) + t_s (the log has no t_unix_ns; "
        "as exact as created_utc, and on the plant's clock)"
    )


def _absolute_times(log: RunLog) -> tuple[np.ndarray, str]:
    """Each row's wall clock, int64 ns since the epoch (the log's own ``t_unix_ns``, never
    through a float; else derived from created_utc + t_s), and where it came from."""
    if "t_unix_ns" in log.columns:
        ns = np.asarray(log.columns["t_unix_ns"])
        if not np.issubdtype(ns.dtype, np.integer):
            raise ExportError(f"t_unix_ns is {ns.dtype}, not int64: it cannot be exact")
        return ns.astype(np.int64, copy=False), "recorded"
    t = np.asarray(log.columns["t_s"], dtype=float)
    if not np.all(np.isfinite(t)):
        raise ExportError("t_s has NaN or infinite values: no time for those rows")
    base, how = _created_ns(log.meta)
    return base + np.round(t * 1e9).astype(np.int64), how


def _prepare(log: RunLog) -> tuple[dict[str, np.ndarray], dict, dict[str, Any]]:
    """The columns to write (the log's own, ``t_unix_ns`` added where derived), the events
    as columns and the export's own metadata."""
    ns, source = _absolute_times(log)
    columns = {n: np.asarray(v) for n, v in log.columns.items()}
    columns["t_unix_ns"] = ns
    info = {
        "traction_version": __version__,
        "rows": len(ns),
        "events": len(log.events),
        "t_unix_ns_source": source,
        "truncated": log.truncated,
        "truncation": log.truncation,
        "skipped": list(log.skipped),
    }
    return columns, _event_columns(log, ns), info


def _event_columns(log: RunLog, ns: np.ndarray) -> dict[str, np.ndarray | list]:
    """The events as columns; each one's absolute time is the row before it (or the first)
    plus its offset in t_s (so the events line up with the rows on the wall clock)."""
    t_ev = np.array([e.time_s for e in log.events], dtype=float)
    t_rows = np.asarray(log.columns["t_s"], dtype=float)
    if len(t_rows):
        k = np.clip(np.searchsorted(t_rows, t_ev, side="right") - 1, 0, len(t_rows) - 1)
        base, dt = ns[k], t_ev - t_rows[k]
    else:
        base, dt = np.full(len(t_ev), _created_ns(log.meta)[0], dtype=np.int64), t_ev
    dt = np.where(np.isfinite(dt), dt, 0.0)
    return {
        "t_s": t_ev,
        "t_unix_ns": base.astype(np.int64) + np.round(dt * 1e9).astype(np.int64),
        **{k: [str(getattr(e, k)) for e in log.events] for k in ("source", "kind", "message")},
        "data": [_dumps(e.data).decode() for e in log.events],
    }


def _json_values(v: np.ndarray) -> list:
    """A column as JSON-ready Python numbers: NaN and inf become None (null)."""
    finite = v.dtype.kind != "f" or bool(np.all(np.isfinite(v)))
    return v.tolist() if finite else [x if math.isfinite(x) else None for x in v.tolist()]


def _dumps(value: Any) -> bytes:
    """Strict JSON (no NaN: non-finite floats as their text, as events.csv has them)."""
    return json.dumps(_jsonable(value), allow_nan=False, default=str).encode()


def _schema(title: str, doc: str, types: dict[str, str]) -> bytes:
    schema = {"title": title, "description": doc, "type": "object"}
    return json.dumps(schema | {"properties": {n: {"type": t} for n, t in types.items()}}).encode()


_MATLAB_KEYWORDS = frozenset(
    "break case catch classdef continue else elseif end for function global if otherwise "
    "parfor persistent return spmd switch try while".split()
)


def _matlab_name(name: str, taken: set[str]) -> str:
    """A valid MATLAB variable name for ``name`` (letters, digits, _; a letter first; at most
    63 characters; no keyword), different from those ``taken``."""
    var = re.sub(r"\W", "_", name, flags=re.ASCII)
    var = (var if var[:1].isalpha() else "x" + var)[:63]
    var += "_" if var in _MATLAB_KEYWORDS else ""
    base, i = var, 2
    while var in taken:
        var, i = f"{base[:59]}_{i}", i + 1
    return var


@contextlib.contextmanager
def _opened(path: Path) -> Iterator:
    """``path`` opened for writing through a temporary file beside it, renamed into place
    when complete (a failure leaves no half-written file); one-line OSErrors."""
    tmp = path.with_name(f".{path.name}.part")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as fh:
            yield fh
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        if isinstance(exc, FileExistsError | NotADirectoryError):  # from mkdir or open
            raise OSError(f"cannot write {path}: a part of its folder is a file") from None
        if isinstance(exc, OSError):
            raise OSError(f"cannot write {path}: {exc.strerror or exc}") from None
        raise
