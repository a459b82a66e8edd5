"""The :class:`Recorder`: a run's rows and events collected, or streamed to its folder.

Streaming, a background thread (:class:`~traction.runlog.writer.BackgroundFile`) does
the writes so the loop never waits on the disk; a failed write is kept and raised once
(:class:`RunLogWriteError`), and :meth:`Recorder.finish` returns what it can. The folder's format is
:mod:`traction.runlog.folder`'s.
"""

from __future__ import annotations

import csv
import json
import math
import time
import warnings
from array import array
from collections import deque
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from traction.contracts import Event, as_real
from traction.runlog.folder import (
    CHECK_COLUMN,
    COLUMNS,
    EVENT_COLUMNS,
    INT_COLUMNS,
    RunLog,
    RunLogError,
    RunLogWarning,
    _event_fields,
    _jsonable,
    _row_fields,
)
from traction.runlog.writer import BackgroundFile, TextRowFile


def _cell(v: Any, column: str) -> float | int:
    """A value an in-memory column can hold: a real number as a float (NaN if it is none),
    the wall clock's column as an int (0 if it is not one)."""
    if column in INT_COLUMNS:
        try:
            return int(v)
        except (TypeError, ValueError, OverflowError):
            return 0
    f = as_real(v)
    return math.nan if f is None else f


def _line(values: list[float]) -> str:
    # csv.writer's line for fields that never need quoting (numbers and the check), at 40 %
    # of its cost: the loop writes a row every period
    return ",".join(_row_fields(values)) + "\r\n"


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
        #: readers of the rows as they complete (the console's feed): ``tap.row(values)``
        #: with the row's values in COLUMNS order, ``tap.events(list)``; called in the loop's
        #: thread, so a tap only hands the data over (see traction.console.feed)
        self.taps: list[Any] = []
        self._data_ok = True  # run.csv and events.csv hold everything so far
        self._reported = False
        self._finished: RunLog | None = None
        if self.out_dir is None:
            # each column a C array of doubles (int64 for the wall clock): a row keeps no
            # Python objects alive, so a long run's memory grows by 8 bytes a value, not by
            # a float object each (at 1 kHz, 1 MB/s of new memory)
            self._rows: dict[str, array] = {
                c: array("q" if c in INT_COLUMNS else "d") for c in COLUMNS
            }
            self.events: list[Event] | deque[Event] = []
            return
        # streaming: the newest row (its applied command comes later), then a bounded tail
        self._pending: list[float] | None = None
        self._tail: deque[list[float]] = deque(maxlen=max(1, tail_rows))
        self.events = deque(maxlen=max(1, tail_events))
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self._write_meta("running")
        # the rows formatted in the loop's spare time (idle), else by the writer's thread
        self._run = TextRowFile(self.out_dir / "run.csv", flush_s, _line)
        self._spilled = time.perf_counter()
        try:
            self._ev = BackgroundFile(self.out_dir / "events.csv", flush_s)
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

    def _flush(self, wait: bool = False) -> None:
        self._run.flush(wait)
        self._ev.flush(wait)

    def flush(self, wait: bool = False) -> None:
        """Ask the writer threads to write out now (returns at once; nothing without a
        folder), or with ``wait`` write out in the caller's thread. The loop calls it every
        second of the plant's time, waiting in a simulation (no wall clock to keep): so a
        simulation faster than real time keeps the "at most a second lost" promise in its
        own time too, and a failed write stops it within a simulated second however fast it
        runs (the writer thread alone may not get the GIL before a 200x run ends). A failed
        write raises :class:`RunLogWriteError`."""
        if not self.streaming:
            return
        try:
            self._flush(wait)
        except OSError as exc:
            self._failed(exc)
            self._reported = True
            raise self.write_error from exc

    def _failed(self, exc: Exception) -> None:
        self._data_ok = False
        if self.write_error is None:
            self.write_error = RunLogWriteError(f"writing the log to {self.out_dir} failed: {exc}")
            self.write_error.__cause__ = exc

    def _write_row(self, values: list[float]) -> None:
        if self._data_ok:
            try:
                self._run.write_row(values)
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
            rows = self._rows
            for c in COLUMNS:
                v = row[c]
                try:
                    rows[c].append(v)
                except (TypeError, OverflowError):  # not a plain number (a plant's garbage)
                    rows[c].append(_cell(v, c))
            if self.taps and self.n_rows > 1:  # the previous row is complete now
                prev = [self._rows[c][-2] for c in COLUMNS]
                for tap in self.taps:
                    tap.row(prev)
            return
        prev, self._pending = self._pending, [row[c] for c in COLUMNS]
        if prev is not None:  # the previous row is complete now
            self._tail.append(prev)
            self._write_row(prev)
            for tap in self.taps:
                tap.row(prev)
        if self.write_error is not None and not self._reported:
            self._reported = True  # once: the loop stops; its exit path must not fail again
            raise self.write_error

    #: a real-time run writes its log out this often, in its spare time: a crash (SIGKILL)
    #: loses at most about this much (issue 32; the writer threads wake only every flush_s)
    SPILL_S = 0.05

    def idle(self, until: float) -> None:
        """Work the log can do in a cycle's spare time, until ``time.perf_counter()`` is
        ``until``: the rows are formatted in the loop's thread between cycles rather than by
        the writer's thread, whose bursts the loop would wait on for the GIL (the real-time
        pacer calls it; see TextRowFile.idle), and every :attr:`SPILL_S` what is formatted
        is written out to the OS."""
        if self.streaming and self._data_ok:
            self._run.idle(until)
            now = time.perf_counter()
            if now - self._spilled >= self.SPILL_S and now < until:
                self._run.spill()
                self._ev.spill()
                self._spilled = now

    def set_last(self, **values: float) -> None:
        """Fill columns of the newest row known only after the command went out."""
        if not self.streaming:
            for c, v in values.items():
                try:
                    self._rows[c][-1] = v
                except (TypeError, OverflowError):
                    self._rows[c][-1] = _cell(v, c)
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
        if events:
            for tap in self.taps:
                tap.events(events)
        if self.streaming and events:
            self._write_events(events)

    def memory_rows(self) -> int:
        """Rows held in memory now (bounded when streaming)."""
        if not self.streaming:
            return len(self._rows["t_s"])
        return len(self._tail) + (self._pending is not None)

    def _end_taps(self, last: list[float] | None) -> None:
        """The run's last row to the taps (complete only now), then their ``flush`` (a tap
        that holds rows back, the console's feed, sends the final state)."""
        for tap in self.taps:
            if last is not None:
                tap.row(last)
            flush = getattr(tap, "flush", None)
            if flush is not None:
                flush()

    def finish(self, status: str | None = None) -> RunLog:
        """Close the log with ``status`` and return it (never raises on a write failure: see
        ``write_error``). Calling it again returns the same log."""
        if self._finished is not None:
            return self._finished
        if status is not None:
            self.meta["status"] = status
        status = self.meta.get("status", "complete")
        if not self.streaming:
            last = [self._rows[c][-1] for c in COLUMNS] if self.taps and self.n_rows else None
            self._end_taps(last)
            cols = {
                c: np.asarray(v, dtype=np.int64 if c in INT_COLUMNS else float)
                for c, v in self._rows.items()
            }
            self._finished = RunLog(cols, list(self.events), self.meta)
            return self._finished
        last, self._pending = self._pending, None
        if last is not None:
            self._tail.append(last)
            self._write_row(last)
        self._end_taps(last)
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
        for i, c in enumerate(COLUMNS):
            if c in INT_COLUMNS:
                cols[c] = np.array([r[i] for r in self._tail], dtype=np.int64)
        n, m = len(self._tail), len(self.events)
        span = f", t = {data[0, 0]:.3f} .. {data[-1, 0]:.3f} s" if n else ""
        note = (
            f"{self.write_error}; this log holds only what was still in memory: the last {n} "
            f"of {self.n_rows} rows{span} and the last {m} of {self.n_events} events"
        )
        meta = {**self.meta, "status": status, "log_write_error": str(self.write_error)}
        return RunLog(cols, list(self.events), meta, truncated=True, truncation=note)


_INDEX = {c: i for i, c in enumerate(COLUMNS)}
