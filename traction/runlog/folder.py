"""The run folder on disk and :class:`RunLog`, a run read back from it.

On disk a run is a folder: ``run.csv`` (one row per control period, floats written with
``repr`` so a reload is bit-exact), ``events.csv``, ``meta.json``, and ``run.parquet`` where
pyarrow is installed. Every row and event ends in a CRC-32 (:data:`CHECK_COLUMN`), so a
loader drops a cut or altered line instead of reading a wrong value.
"""

from __future__ import annotations

import csv
import dataclasses
import gzip
import json
import math
import warnings
import zlib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from traction.contracts import Event
from traction.settings import SettingsError, load_json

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
    "t_unix_ns",
    "dp_est_mm",
    # the estimate's stated bound on |estimate - truth| (NaN where the estimator states none)
    "Fg_bound_N",
    "Fp_bound_N",
)

#: Columns held as exact integers (int64 in memory, written as integers): ``t_unix_ns`` is the
#: host's wall clock when the row's cycle began, ns since the Unix epoch (a float would round
#: it to 256 ns). Logs written before it existed load without it.
INT_COLUMNS = ("t_unix_ns",)

EVENT_COLUMNS = ("t_s", "source", "kind", "message", "data")

#: The last column of every row on disk (not a signal: the loader checks and drops it): the
#: CRC-32 of the row's other fields, 8 hex digits. A row cut anywhere (a crash mid-write, a
#: truncated copy) or altered fails it, so it is dropped instead of being read with a wrong
#: value. Logs written before it existed load as before.
CHECK_COLUMN = "crc32"


def _crc(fields: list[str]) -> str:
    return f"{zlib.crc32(chr(31).join(fields).encode()):08x}"


def _row_fields(values: Iterable[float]) -> list[str]:
    # (a plain float's repr first: the loop formats a row every period; the union check
    # costs twice the repr)
    fields = [
        repr(v)
        if type(v) is float
        else (str(v) if isinstance(v, int | np.integer) else repr(float(v)))
        for v in values
    ]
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
        """The signals as a pandas DataFrame (pandas is in the ``export`` extra)."""
        try:
            import pandas as pd
        except ImportError:
            from traction.extras import install_hint

            raise ImportError(f"RunLog.to_pandas needs pandas: {install_hint('export')}") from None

        return pd.DataFrame(self.columns)

    def plot(self, path: str | Path | None = None):
        """The run's figure (forces with their errors, commands, drivers); written to
        ``path`` if given, else returned (a matplotlib Figure: a notebook shows it)."""
        from traction.plotting import plot_run

        return plot_run(self, path)

    def metrics(self, t_from: float | None = None, t_to: float | None = None) -> dict:
        """Tracking and estimation errors of F_g and F_p over ``[t_from, t_to]`` s (default
        the whole run): ``m["Fp"]["tracking"]["rms"]`` (target - estimate, N),
        ``["tracking_true"]`` (target - truth, on a simulated plant), ``["estimation"]``
        (estimate - reference sensor); each with mean, rms, max."""
        from traction.metrics import run_metrics

        return run_metrics(self.columns, t_from, t_to)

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
            meta = load_json(folder / "meta.json", "the run's meta")  # bounded: size, depth
            if not isinstance(meta, dict):
                raise RunLogError(f"{folder}: meta.json is not a JSON object")
            if (folder / "run.csv").exists():
                with (folder / "run.csv").open(newline="") as fh:
                    names, columns, notes, skipped = _read_rows(fh, folder / "run.csv")
            else:
                with gzip.open(folder / "run.csv.gz", "rt", newline="") as fh:
                    names, columns, notes, skipped = _read_rows(fh, folder / "run.csv.gz")
            with (folder / "events.csv").open(newline="") as fh:
                events, ev_notes, ev_skipped = _read_events(fh)
        except (OSError, EOFError, json.JSONDecodeError, SettingsError) as exc:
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
    ints = [j for j, n in enumerate(names) if n in INT_COLUMNS]
    as_float = [False] * len(ints)
    chunks: list[np.ndarray] = []
    int_chunks: list[np.ndarray] = []
    buf: list[list[float]] = []
    ibuf: list[list[int]] = []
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
            ivals = []
            if vals is not None and len(vals) == m:
                for n_int, j in enumerate(ints):
                    try:
                        ivals.append(int(r[j]))
                    except ValueError:  # written as a float (a log made by hand): keep it so
                        ivals.append(0)
                        as_float[n_int] = True
        if vals is None or len(vals) != m:
            bad = (i, r)
            continue
        buf.append(vals)
        ibuf.append(ivals)
        if len(buf) == _CHUNK:
            chunks.append(np.array(buf, dtype=float))
            int_chunks.append(np.array(ibuf, dtype=np.int64).reshape(len(ibuf), len(ints)))
            buf, ibuf = [], []
    if bad is not None:
        if bad[0] == i:  # the last row: cut off by a crash; drop it, say so
            notes.append(f"last row {i} incomplete and dropped")
        else:
            skipped.append(_bad_row_text(*bad))
    if buf:
        chunks.append(np.array(buf, dtype=float))
        int_chunks.append(np.array(ibuf, dtype=np.int64).reshape(len(ibuf), len(ints)))
    if not chunks:
        chunks = [np.zeros((0, m))]
        int_chunks = [np.zeros((0, len(ints)), dtype=np.int64)]
    columns = {n: np.concatenate([c[:, j] for c in chunks]) for j, n in enumerate(names)}
    for i_col, j in enumerate(ints):
        if not as_float[i_col]:
            columns[names[j]] = np.concatenate([c[:, i_col] for c in int_chunks])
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
    from traction.contracts import Measurement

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
