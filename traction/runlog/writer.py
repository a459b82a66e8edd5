"""A file written by a background thread: the loop hands it text and never waits on the
disk (the run log's ``run.csv`` and ``events.csv``, :mod:`traction.runlog.recorder`);
:class:`TextRowFile` takes rows as numbers, formatted in the loop's spare time or on that
thread.

The rows were formatted in C until issue 28 measured both (``benchmarks/log_cost.py``, the MPC
at 1 kHz, pinned): formatted in Python in the spare time they cost the cycle no more than the
C did (busy p50 310 µs against the C's 332 and 316 with the log in memory, at a slow moment
of this machine), so the C formatter and its bit-for-bit twin went (docs/performance.md).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path


class BackgroundFile:
    """A text file whose writes happen on a background thread.

    The loop thread only appends strings to a list (no system call, so a disk that stalls
    the writer - dirty-page throttling can take milliseconds - never stalls the loop); the
    thread writes them out and flushes them to the OS at least every ``flush_s``.
    """

    def __init__(self, path: Path, flush_s: float) -> None:
        self._f = self._open(path)
        self._pending: list = []
        self._lock = threading.Lock()
        self._io = threading.Lock()  # the file's writes: the thread's, or a flush's that waits
        self._wake = threading.Event()
        self._closing = False
        self._error: BaseException | None = None
        self.flush_s = flush_s
        self._thread = threading.Thread(target=self._run, name=f"log-{path.name}", daemon=True)
        self._thread.start()

    def _open(self, path: Path):
        return path.open("w", newline="")

    def _write_out(self, chunk: list) -> None:
        if chunk:
            self._f.write("".join(chunk))

    def write(self, text: str) -> None:
        if self._error is not None:
            raise OSError(f"writing {self._f.name} failed: {self._error}") from self._error
        with self._lock:
            self._pending.append(text)

    def flush(self, wait: bool = False) -> None:
        """Ask the thread to write out now (returns at once), or with ``wait`` write out in
        the caller's thread (an OSError then raises here)."""
        if not wait:
            self._wake.set()
            return
        if self._error is not None:
            raise OSError(f"writing {self._f.name} failed: {self._error}") from self._error
        try:
            self._drain()
        except OSError as exc:
            self._error = exc
            raise

    def _drain(self) -> None:
        with self._io:
            with self._lock:
                chunk, self._pending = self._pending, []
                self._taken()
            self._write_out(chunk)
            self._f.flush()

    def _taken(self) -> None:
        """Called under the lock when the thread takes the pending items."""

    def spill(self) -> None:
        """Write out what is pending now, in the caller's thread (a real-time loop's spare
        time: a write to the OS's cache, no disk wait), unless the writer thread is writing
        just then; a failure is kept for the next write, as the thread's are."""
        if self._error is not None or not self._io.acquire(blocking=False):
            return
        try:
            with self._lock:
                chunk, self._pending = self._pending, []
                self._taken()
            self._write_out(chunk)
            self._f.flush()
        except OSError as exc:
            self._error = exc
        finally:
            self._io.release()

    def _run(self) -> None:
        # wakes every flush_s (and at each flush()): on a 2-CPU VM a loop that is not
        # pinned ran about 2x slower while a thread woke every 50 ms (docs/settings.md, Run logs)
        try:
            while not self._closing:
                self._wake.wait(self.flush_s)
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


class TextRowFile(BackgroundFile):
    """A :class:`BackgroundFile` that also takes rows as numbers (:meth:`write_row`): the
    loop hands over the row's values (no formatting in the cycle), formats them in Python in
    its spare time (:meth:`idle`), and the thread formats what is left when it writes; rows
    and text keep the order they were written in."""

    def __init__(self, path: Path, flush_s: float, text: Callable[[list], str]) -> None:
        self._text = text
        self._next = 0  # the first item of _pending the loop has not formatted
        super().__init__(path, flush_s)

    def _taken(self) -> None:
        self._next = 0  # the thread took every pending item

    def write_row(self, values: list) -> None:
        """Append a row (its values; they must not change after)."""
        if self._error is not None:
            raise OSError(f"writing {self._f.name} failed: {self._error}") from self._error
        with self._lock:
            self._pending.append(values)

    def idle(self, until: float) -> None:
        """Format the rows written so far, one at a time, starting none once
        ``time.perf_counter()`` has reached ``until`` (a row in progress finishes: 15-50 µs
        on this machine). The pacer calls it in a cycle's spare time, so the formatting
        costs the cycle nothing; what is left, the thread formats when it writes."""
        with self._lock:
            pending, text = self._pending, self._text
            k = self._next
            while k < len(pending) and time.perf_counter() < until:
                item = pending[k]
                if not isinstance(item, str):
                    pending[k] = text(item)
                k += 1
            self._next = k

    def _write_out(self, chunk: list) -> None:
        text = self._text
        self._f.write("".join(item if isinstance(item, str) else text(item) for item in chunk))
