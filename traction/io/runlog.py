"""Run logs: a tidy table of the loop's signals, an events table, and the run's metadata.

On disk a run is a folder: ``run.csv`` (one row per control period, floats written with
``repr`` so a reload is bit-exact), ``events.csv``, ``meta.json``, and ``run.parquet`` where
pyarrow is installed.
"""

from __future__ import annotations

import csv
import dataclasses
import gzip
import json
import math
import threading
import warnings
import zlib
from collections import deque
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from traction.io.interface import Event

#: Public log columns (users' scripts read them: extend, never rename).
COLUMNS = (
    "t_s",
    "Fg_target_N",
    "Fp_target_N",
    "Fg_est_N",
    "Fp_est_N",
    "Fg_ref_N",
    "Fp_ref_N",
    "Fg_true_N",
    "Fp_true_N",
    "Fd_N",
    "ts_mm",
    "dl_mm",
    "du_mm",
    "u1_mm_s",
    "u2_mm_s",
    "u1_applied_mm_s",
    "u2_applied_mm_s",
    # extensions
    "seq",
    "cam_frame_id",
    "cam_age_s",
    "flags",
    "est_healthy",
    "Fd_true_N",
    "ts_true_mm",
    "dp_true_mm",
    "ctrl_status",
    "u1_ctrl_mm_s",
    "u2_ctrl_mm_s",
    "sup_mode",
    "compute_s",
)

EVENT_COLUMNS = ("t_s", "source", "kind", "message", "data")

#: The last column of every row on disk (not a signal: the loader checks and drops it): the
#: CRC-32 of the row's other fields, 8 hex digits. A row cut anywhere (a crash mid-write, a
#: truncated copy) or altered fails it, so it is dropped instead of being read with a wrong
#: value. Logs written before it existed load as before.
CHECK_COLUMN = "crc32"


def _crc(fields: list[str]) -> str:
    return f"{zlib.crc32(chr(31).join(fields).encode()):08x}"


def _row_fields(values: Iterable[float]) -> list[str]:
    fields = [repr(float(v)) for v in values]
    fields.append(_crc(fields))
    return fields


def _event_fields(e: Event) -> list[str]:
    fields = [repr(e.time_s), e.source, e.kind, e.message, json.dumps(_jsonable(e.data))]
    fields.append(_crc(fields))
    return fields


class RunLogError(ValueError):
    """A run folder is missing, incomplete or malformed."""


class RunLogWarning(UserWarning):
    """A loaded log had rows or events that were corrupt and skipped (``RunLog.skipped``)."""


@dataclasses.dataclass
class RunLog:
    """Columns as numpy arrays (``COLUMNS``), events and metadata of one run.

    ``truncated`` is set when a loaded log did not finish (its process died, or a row was cut
    off); ``truncation`` says how. ``skipped`` lists the rows and events a load dropped
    because they were malformed or failed their checksum (each one, not what follows).
    """

    columns: dict[str, np.ndarray]
    events: list[Event]
    meta: dict[str, Any]
    truncated: bool = False
    truncation: str = ""
    skipped: list[str] = dataclasses.field(default_factory=list)

    def __len__(self) -> int:
        return len(self.columns["t_s"])

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def events_of(self, kind: str) -> list[Event]:
        return [e for e in self.events if e.kind == kind]

    def to_pandas(self):
        """The signals as a pandas DataFrame (pandas is optional)."""
        import pandas as pd

        return pd.DataFrame(self.columns)

    def plot(self, path: str | Path | None = None):
        from traction.plotting import plot_run

        return plot_run(self, path)

    # ------------------------------------------------------------------ disk
    def save(self, out: str | Path, compress: bool = False) -> Path:
        """Write the run folder; ``compress`` writes ``run.csv.gz`` instead of ``run.csv``."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "meta.json").write_text(json.dumps(_jsonable(self.meta), indent=2) + "\n")
        names = list(self.columns)
        path = out / ("run.csv.gz" if compress else "run.csv")
        opener = gzip.open if compress else open
        with opener(path, "wt", newline="") as fh:
            w = csv.writer(fh)
            w.writerow([*names, CHECK_COLUMN])
            for row in zip(*(self.columns[n] for n in names), strict=True):
                w.writerow(_row_fields(row))
        with (out / "events.csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow([*EVENT_COLUMNS, CHECK_COLUMN])
            for e in self.events:
                w.writerow(_event_fields(e))
        self.write_parquet(out)
        return out

    def write_parquet(self, out: str | Path) -> bool:
        """``run.parquet`` beside the CSV where pyarrow is installed; True if written."""
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            return False
        pq.write_table(pa.table(self.columns), Path(out) / "run.parquet")
        return True

    @staticmethod
    def load(folder: str | Path) -> RunLog:
        """Read a run folder. A cut last row or event (a crash) is dropped and noted in
        ``truncation``; a malformed row or event elsewhere is dropped alone, listed in
        ``skipped`` and warned about (:class:`RunLogWarning`)."""
        folder = Path(folder)
        try:
            meta = json.loads((folder / "meta.json").read_text())
            if (folder / "run.csv").exists():
                with (folder / "run.csv").open(newline="") as fh:
                    names, columns, notes, skipped = _read_rows(fh, folder / "run.csv")
            else:
                with gzip.open(folder / "run.csv.gz", "rt", newline="") as fh:
                    names, columns, notes, skipped = _read_rows(fh, folder / "run.csv.gz")
            with (folder / "events.csv").open(newline="") as fh:
                events, ev_notes, ev_skipped = _read_events(fh)
        except (OSError, EOFError, json.JSONDecodeError) as exc:
            raise RunLogError(f"{folder}: not a readable run folder: {exc}") from None
        notes += ev_notes
        skipped += ev_skipped
        status = meta.get("status", "")
        if status == "running":
            notes.insert(
                0, "the run never finished (status still 'running'): the process died or was killed"
            )
        if skipped:
            warnings.warn(
                f"{folder}: skipped {len(skipped)} malformed row(s)/event(s): "
                + "; ".join(skipped[:5])
                + (" ..." if len(skipped) > 5 else ""),
                RunLogWarning,
                stacklevel=2,
            )
        return RunLog(
            columns,
            events,
            meta,
            truncated=bool(notes),
            truncation="; ".join(notes),
            skipped=skipped,
        )


_CHUNK = 8192


def _read_rows(fh, path: Path) -> tuple[list[str], dict[str, np.ndarray], list[str], list[str]]:
    """Parse ``run.csv`` row by row into columns (chunked: never a list of every row)."""
    reader = csv.reader(fh)
    header = next(reader, None)
    if not header:
        raise RunLogError(f"{path} is empty (no header)")
    checked = header[-1] == CHECK_COLUMN
    names = header[:-1] if checked else header
    m = len(names)
    chunks: list[np.ndarray] = []
    buf: list[list[float]] = []
    notes: list[str] = []
    skipped: list[str] = []
    bad: tuple[int, list[str]] | None = None  # the newest bad row: the last one is a cut
    i = 0
    for i, r in enumerate(reader, start=1):  # noqa: B007
        if bad is not None:  # not the last row after all: a corrupt row in the middle
            skipped.append(_bad_row_text(*bad))
            bad = None
        vals = None
        if not checked or (len(r) == m + 1 and len(r[-1]) == 8 and _crc(r[:-1]) == r[-1]):
            try:
                vals = [float(v) for v in (r[:-1] if checked else r)]
            except ValueError:
                vals = None
        if vals is None or len(vals) != m:
            bad = (i, r)
            continue
        buf.append(vals)
        if len(buf) == _CHUNK:
            chunks.append(np.array(buf, dtype=float))
            buf = []
    if bad is not None:
        if bad[0] == i:  # the last row: cut off by a crash; drop it, say so
            notes.append(f"last row {i} incomplete and dropped")
        else:
            skipped.append(_bad_row_text(*bad))
    if buf:
        chunks.append(np.array(buf, dtype=float))
    if not chunks:
        chunks = [np.zeros((0, m))]
    columns = {n: np.concatenate([c[:, j] for c in chunks]) for j, n in enumerate(names)}
    return names, columns, notes, skipped


def _bad_row_text(i: int, r: list[str]) -> str:
    return f"run.csv row {i} malformed or failed its checksum (starts {r[:2]})"


def _read_events(fh) -> tuple[list[Event], list[str], list[str]]:
    reader = csv.reader(fh)
    header = next(reader, None) or []
    checked = bool(header) and header[-1] == CHECK_COLUMN
    m = len(EVENT_COLUMNS)
    rows = list(reader)
    events, notes, skipped = [], [], []
    for i, r in enumerate(rows, start=1):
        try:
            if checked and not (len(r) == m + 1 and len(r[-1]) == 8 and _crc(r[:-1]) == r[-1]):
                raise ValueError("checksum")
            if len(r) < m:
                raise ValueError("fields missing")
            data = json.loads(r[4])
            if not isinstance(data, dict):
                raise ValueError("data is not a table")
            events.append(Event(float(r[0]), r[1], r[2], r[3], data))
        except (ValueError, IndexError, json.JSONDecodeError):
            if i == len(rows):
                notes.append("last event incomplete and dropped")
            else:
                skipped.append(f"events.csv event {i} malformed or failed its checksum: {r[:3]}")
    return events, notes, skipped


def measurements(columns: Mapping[str, np.ndarray]) -> list:
    """The measurements a run's log recorded (for replaying estimators on the same data)."""
    from traction.io.interface import Measurement

    c = columns
    out = []
    for k in range(len(c["t_s"])):
        t = float(c["t_s"][k])
        fid = int(c["cam_frame_id"][k])
        out.append(
            Measurement(
                time_s=t,
                seq=int(c["seq"][k]),
                Fd_N=float(c["Fd_N"][k]),
                ts_mm=float(c["ts_mm"][k]),
                cam_frame_id=fid,
                cam_time_s=t - float(c["cam_age_s"][k]) if fid >= 0 else math.nan,
                dl_mm=float(c["dl_mm"][k]),
                du_mm=float(c["du_mm"][k]),
                Fg_ref_N=float(c["Fg_ref_N"][k]),
                Fp_ref_N=float(c["Fp_ref_N"][k]),
                u1_applied_mm_s=float(c["u1_applied_mm_s"][k]),
                u2_applied_mm_s=float(c["u2_applied_mm_s"][k]),
                flags=int(c["flags"][k]),
            )
        )
    return out


def _jsonable(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return repr(v)
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return _jsonable(dataclasses.asdict(v))
    return v


class _BackgroundFile:
    """A text file whose writes happen on a background thread.

    The loop thread only appends strings to a list (no system call, so a disk that stalls
    the writer - dirty-page throttling can take milliseconds - never stalls the loop); the
    thread writes them out and flushes them to the OS at least every ``flush_s``.
    """

    def __init__(self, path: Path, flush_s: float) -> None:
        self._f = path.open("w", newline="")
        self._pending: list[str] = []
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._closing = False
        self._error: BaseException | None = None
        self.flush_s = flush_s
        self._thread = threading.Thread(target=self._run, name=f"log-{path.name}", daemon=True)
        self._thread.start()

    def write(self, text: str) -> None:
        if self._error is not None:
            raise OSError(f"writing {self._f.name} failed: {self._error}") from self._error
        with self._lock:
            self._pending.append(text)

    def flush(self) -> None:
        """Ask the thread to write out now (returns at once)."""
        self._wake.set()

    def _drain(self) -> None:
        with self._lock:
            chunk, self._pending = self._pending, []
        if chunk:
            self._f.write("".join(chunk))
        self._f.flush()

    def _run(self) -> None:
        try:  # small, frequent chunks: the thread holds the GIL only briefly each time
            while not self._closing:
                self._wake.wait(min(self.flush_s, 0.05))
                self._wake.clear()
                self._drain()
        except BaseException as exc:  # reported to the loop at its next write or close
            self._error = exc

    def close(self) -> None:
        self._closing = True
        self._wake.set()
        self._thread.join()
        try:
            if self._error is None:
                self._drain()
        except OSError as exc:
            self._error = exc
        try:
            self._f.close()
        except OSError as exc:  # its buffer could not be written out
            self._error = self._error or exc
        if self._error is not None:
            raise OSError(f"writing {self._f.name} failed: {self._error}") from self._error

    @property
    def closed(self) -> bool:
        return self._f.closed


class RunLogWriteError(OSError):
    """Writing the run folder failed (disk full, folder gone or read-only, I/O error)."""


class Recorder:
    """Collects rows during a run; :meth:`finish` returns the :class:`RunLog`.

    With ``out_dir`` the log is written as it goes: ``meta.json`` first (status
    ``running``), then each row once its applied command is known, ``run.csv`` and
    ``events.csv`` flushed to the OS at least every ``flush_s`` seconds by a background
    thread (the loop never waits on the disk), so a crash or a killed process loses at most
    that much; :meth:`finish` rewrites ``meta.json`` with the final status and returns the
    log read back from the folder. Memory stays flat however long the run: only the newest
    ``tail_rows`` rows and ``tail_events`` events are kept in memory (the disk has the rest).
    Without ``out_dir`` every row is kept in memory.

    A failed write (disk full, a folder gone) is kept in ``write_error`` and raised
    (:class:`RunLogWriteError`) once, from the next :meth:`add`: the loop stops there. From
    then on rows and events go to the in-memory tail only; :meth:`finish` never raises and
    returns what it can: the folder read back, or else the tail (``truncated``, saying so).
    A folder that became read-only still takes the open files and an in-place ``meta.json``.
    """

    def __init__(
        self,
        meta: Mapping[str, Any],
        out_dir: str | Path | None = None,
        flush_s: float = 1.0,
        tail_rows: int = 4096,
        tail_events: int = 4096,
    ) -> None:
        self.meta = dict(meta)
        self.out_dir = None if out_dir is None else Path(out_dir)
        self.flush_s = flush_s
        self.write_error: OSError | None = None
        self.n_rows = 0
        self.n_events = 0
        self._data_ok = True  # run.csv and events.csv hold everything so far
        self._reported = False
        self._finished: RunLog | None = None
        if self.out_dir is None:
            self._rows: dict[str, list[float]] = {c: [] for c in COLUMNS}
            self.events: list[Event] | deque[Event] = []
            return
        # streaming: the newest row (its applied command comes later), then a bounded tail
        self._pending: list[float] | None = None
        self._tail: deque[list[float]] = deque(maxlen=max(1, tail_rows))
        self.events = deque(maxlen=max(1, tail_events))
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self._write_meta("running")
        self._run = _BackgroundFile(self.out_dir / "run.csv", flush_s)
        try:
            self._ev = _BackgroundFile(self.out_dir / "events.csv", flush_s)
        except BaseException:
            self._run.close()
            raise
        self._run_w, self._ev_w = csv.writer(self._run), csv.writer(self._ev)
        self._run_w.writerow([*COLUMNS, CHECK_COLUMN])
        self._ev_w.writerow([*EVENT_COLUMNS, CHECK_COLUMN])
        self._flush()

    @property
    def streaming(self) -> bool:
        return self.out_dir is not None

    def _write_meta(self, status: str) -> None:
        text = json.dumps(_jsonable({**self.meta, "status": status}), indent=2) + "\n"
        tmp = self.out_dir / "meta.json.tmp"
        try:
            tmp.write_text(text)
            tmp.replace(self.out_dir / "meta.json")
        except OSError:
            # a folder that no longer takes new files (read-only, full of inodes): the
            # existing meta.json may still be writable in place (not atomic, but truthful)
            try:
                tmp.unlink(missing_ok=True)
            except OSError:
                pass
            path = self.out_dir / "meta.json"
            with path.open("r+" if path.exists() else "w") as fh:
                fh.write(text)
                fh.truncate()

    def _flush(self) -> None:
        self._run.flush()
        self._ev.flush()

    def _failed(self, exc: Exception) -> None:
        self._data_ok = False
        if self.write_error is None:
            self.write_error = RunLogWriteError(f"writing the log to {self.out_dir} failed: {exc}")
            self.write_error.__cause__ = exc

    def _write_row(self, values: list[float]) -> None:
        if self._data_ok:
            try:
                self._run_w.writerow(_row_fields(values))
            except OSError as exc:
                self._failed(exc)

    def _write_events(self, events: list[Event]) -> None:
        if self._data_ok:
            try:
                for e in events:
                    self._ev_w.writerow(_event_fields(e))
            except OSError as exc:
                self._failed(exc)

    def add(self, row: Mapping[str, float]) -> None:
        self.n_rows += 1
        if not self.streaming:
            for c in COLUMNS:
                self._rows[c].append(row[c])
            return
        prev, self._pending = self._pending, [row[c] for c in COLUMNS]
        if prev is not None:  # the previous row is complete now
            self._tail.append(prev)
            self._write_row(prev)
        if self.write_error is not None and not self._reported:
            self._reported = True  # once: the loop stops; its exit path must not fail again
            raise self.write_error

    def set_last(self, **values: float) -> None:
        """Fill columns of the newest row known only after the command went out."""
        if not self.streaming:
            for c, v in values.items():
                self._rows[c][-1] = v
            return
        for c, v in values.items():
            self._pending[_INDEX[c]] = v

    def last_time(self) -> float:
        if not self.streaming:
            return self._rows["t_s"][-1] if self._rows["t_s"] else 0.0
        last = self._pending if self._pending is not None else (self._tail or [None])[-1]
        return 0.0 if last is None else last[0]

    def add_events(self, events: Iterable[Event]) -> None:
        events = list(events)
        self.n_events += len(events)
        self.events.extend(events)
        if self.streaming and events:
            self._write_events(events)

    def memory_rows(self) -> int:
        """Rows held in memory now (bounded when streaming)."""
        if not self.streaming:
            return len(self._rows["t_s"])
        return len(self._tail) + (self._pending is not None)

    def finish(self, status: str | None = None) -> RunLog:
        """Close the log with ``status`` and return it (never raises on a write failure: see
        ``write_error``). Calling it again returns the same log."""
        if self._finished is not None:
            return self._finished
        if status is not None:
            self.meta["status"] = status
        status = self.meta.get("status", "complete")
        if not self.streaming:
            cols = {c: np.asarray(v, dtype=float) for c, v in self._rows.items()}
            self._finished = RunLog(cols, list(self.events), self.meta)
            return self._finished
        if self._pending is not None:
            self._tail.append(self._pending)
            self._write_row(self._pending)
            self._pending = None
        for f in (self._run, self._ev):
            try:
                f.close()
            except OSError as exc:
                self._failed(exc)
        meta_error = None
        try:
            self._write_meta(status)
        except OSError as exc:
            meta_error = exc
            if self.write_error is None:
                self.write_error = RunLogWriteError(
                    f"writing {self.out_dir / 'meta.json'} failed: {exc}"
                )
        log = None
        if self._data_ok:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RunLogWarning)
                    log = RunLog.load(self.out_dir)
            except (RunLogError, OSError) as exc:
                self._failed(exc)
        if log is not None:  # the whole run, from disk
            log.meta = self.meta  # as given (the disk has its JSON form)
            notes = (
                []
                if meta_error is None
                else [
                    f"{self.out_dir / 'meta.json'} could not be updated ({meta_error}): on disk it "
                    "still says 'running'"
                ]
            )
            log.truncated, log.truncation = bool(notes), "; ".join(notes)
        else:
            log = self._tail_log(status)
        self._finished = log
        return log

    def _tail_log(self, status: str) -> RunLog:
        """The rows and events still in memory, when the folder cannot give the run back."""
        data = np.array(list(self._tail), dtype=float).reshape(len(self._tail), len(COLUMNS))
        cols = {c: data[:, i].copy() for i, c in enumerate(COLUMNS)}
        n, m = len(self._tail), len(self.events)
        span = f", t = {data[0, 0]:.3f} .. {data[-1, 0]:.3f} s" if n else ""
        note = (
            f"{self.write_error}; this log holds only what was still in memory: the last {n} "
            f"of {self.n_rows} rows{span} and the last {m} of {self.n_events} events"
        )
        meta = {**self.meta, "status": status, "log_write_error": str(self.write_error)}
        return RunLog(cols, list(self.events), meta, truncated=True, truncation=note)


_INDEX = {c: i for i, c in enumerate(COLUMNS)}
