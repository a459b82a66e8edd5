"""Run logs: a tidy table of the loop's signals, an events table, and the run's metadata.

On disk a run is a folder: ``run.csv`` (one row per control period, floats written with
``repr`` so a reload is bit-exact), ``events.csv``, ``meta.json``, and ``run.parquet`` where
pyarrow is installed.
"""

from __future__ import annotations

import csv
import dataclasses
import gzip
import io
import json
import math
import threading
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


class RunLogError(ValueError):
    """A run folder is missing, incomplete or malformed."""


@dataclasses.dataclass
class RunLog:
    """Columns as numpy arrays (``COLUMNS``), events and metadata of one run.

    ``truncated`` is set when a loaded log did not finish (its process died, or a row was cut
    off); ``truncation`` says how.
    """

    columns: dict[str, np.ndarray]
    events: list[Event]
    meta: dict[str, Any]
    truncated: bool = False
    truncation: str = ""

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
            w.writerow(names)
            for row in zip(*(self.columns[n] for n in names), strict=True):
                w.writerow([repr(float(v)) for v in row])
        with (out / "events.csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(EVENT_COLUMNS)
            for e in self.events:
                w.writerow(
                    [repr(e.time_s), e.source, e.kind, e.message, json.dumps(_jsonable(e.data))]
                )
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
        folder = Path(folder)
        try:
            meta = json.loads((folder / "meta.json").read_text())
            if (folder / "run.csv").exists():
                text = (folder / "run.csv").read_text()
            else:
                text = gzip.decompress((folder / "run.csv.gz").read_bytes()).decode()
            rows = list(csv.reader(io.StringIO(text)))
            with (folder / "events.csv").open(newline="") as fh:
                ev_rows = list(csv.reader(fh))
        except (OSError, EOFError, json.JSONDecodeError) as exc:
            raise RunLogError(f"{folder}: not a readable run folder: {exc}") from None
        if not rows:
            raise RunLogError(f"{folder}/run.csv is empty (no header)")
        names, body = rows[0], rows[1:]
        notes = []
        good = []
        for i, r in enumerate(body):
            try:
                vals = [float(v) for v in r]
            except ValueError:
                vals = None
            if vals is None or len(vals) != len(names):
                if i == len(body) - 1:  # a row cut off by a crash: drop it, say so
                    notes.append(f"last row {i + 1} incomplete and dropped")
                    break
                raise RunLogError(f"{folder}/run.csv: malformed row {i + 1}: {r[:3]}...")
            good.append(vals)
        data = np.array(good, dtype=float).reshape(len(good), len(names))
        columns = {n: data[:, i].copy() for i, n in enumerate(names)}
        events = []
        for r in ev_rows[1:]:
            try:
                events.append(Event(float(r[0]), r[1], r[2], r[3], json.loads(r[4])))
            except (ValueError, IndexError, json.JSONDecodeError):
                notes.append("last event incomplete and dropped")
                break
        status = meta.get("status", "")
        if status == "running":
            notes.insert(
                0, "the run never finished (status still 'running'): the process died or was killed"
            )
        log = RunLog(columns, events, meta, truncated=bool(notes), truncation="; ".join(notes))
        return log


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
        if self._error is None:
            self._drain()
        self._f.close()
        if self._error is not None:
            raise OSError(f"writing {self._f.name} failed: {self._error}") from self._error

    @property
    def closed(self) -> bool:
        return self._f.closed


class Recorder:
    """Collects rows during a run; :meth:`finish` returns the :class:`RunLog`.

    With ``out_dir`` the log is also written as it goes: ``meta.json`` first (status
    ``running``), then each row once its applied command is known, ``run.csv`` and
    ``events.csv`` flushed to the OS at least every ``flush_s`` seconds by a background
    thread (the loop never waits on the disk), so a crash or a killed process loses at most
    that much; :meth:`finish` rewrites ``meta.json`` with the final status.
    """

    def __init__(
        self, meta: Mapping[str, Any], out_dir: str | Path | None = None, flush_s: float = 1.0
    ) -> None:
        self._rows: dict[str, list[float]] = {c: [] for c in COLUMNS}
        self.events: list[Event] = []
        self.meta = dict(meta)
        self.out_dir = None if out_dir is None else Path(out_dir)
        self.flush_s = flush_s
        self._written_rows = 0
        self._written_events = 0
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            self._write_meta("running")
            self._run = _BackgroundFile(self.out_dir / "run.csv", flush_s)
            self._ev = _BackgroundFile(self.out_dir / "events.csv", flush_s)
            self._run_w, self._ev_w = csv.writer(self._run), csv.writer(self._ev)
            self._run_w.writerow(COLUMNS)
            self._ev_w.writerow(EVENT_COLUMNS)
            self._flush()

    def _write_meta(self, status: str) -> None:
        meta = {**self.meta, "status": status}
        tmp = self.out_dir / "meta.json.tmp"
        tmp.write_text(json.dumps(_jsonable(meta), indent=2) + "\n")
        tmp.replace(self.out_dir / "meta.json")

    def _flush(self) -> None:
        self._run.flush()
        self._ev.flush()

    def _stream(self, upto: int) -> None:
        """Write rows [written, upto) and the new events; flush when due."""
        if self.out_dir is None:
            return
        for k in range(self._written_rows, upto):
            self._run_w.writerow([repr(float(self._rows[c][k])) for c in COLUMNS])
        self._written_rows = max(self._written_rows, upto)
        for e in self.events[self._written_events :]:
            self._ev_w.writerow(
                [repr(e.time_s), e.source, e.kind, e.message, json.dumps(_jsonable(e.data))]
            )
        self._written_events = len(self.events)

    def add(self, row: Mapping[str, float]) -> None:
        n = len(self._rows["t_s"])
        self._stream(n)  # the previous row is complete now
        for c in COLUMNS:
            self._rows[c].append(row[c])

    def set_last(self, **values: float) -> None:
        """Fill columns of the newest row known only after the command went out."""
        for c, v in values.items():
            self._rows[c][-1] = v

    def last_time(self) -> float:
        return self._rows["t_s"][-1] if self._rows["t_s"] else 0.0

    def add_events(self, events: Iterable[Event]) -> None:
        self.events.extend(events)

    def finish(self, status: str | None = None) -> RunLog:
        if status is not None:
            self.meta["status"] = status
        if self.out_dir is not None and not self._run.closed:
            self._stream(len(self._rows["t_s"]))
            self._flush()
            self._run.close()
            self._ev.close()
            self._write_meta(self.meta.get("status", "complete"))
        cols = {c: np.asarray(v, dtype=float) for c, v in self._rows.items()}
        return RunLog(cols, list(self.events), self.meta)
