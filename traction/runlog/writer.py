"""A file written by a background thread: the loop hands it text and never waits on the
disk (the run log's ``run.csv`` and ``events.csv``, :mod:`traction.runlog.recorder`);
:class:`RowFile` takes rows as numbers, formatted in C in the loop's spare time or on that
thread."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

from traction.runlog.rowfmt import RowBatch, RowPacker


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


class RowFile(BackgroundFile):
    """A :class:`BackgroundFile` (binary) that also takes rows as numbers
    (:meth:`write_row`): the loop packs them into bytes, formats them in C in its spare time
    (:meth:`idle`), and the thread formats what is left, with the GIL released
    (:mod:`traction.runlog.rowfmt`); rows and text keep the order they were written in."""

    #: rows a batch holds at most: its buffers stay small (a 1 s batch grew to 600 kB by
    #: reallocations in the loop's thread, each copying it, with mlockall faulting pages in)
    BATCH_ROWS = 64

    def __init__(self, path: Path, flush_s: float, n_cols: int) -> None:
        self._packer = RowPacker(n_cols)
        self._batch: RowBatch | None = None  # the batch rows go to now (in _pending)
        self._loops: list[RowBatch] = []  # batches in _pending the loop may still format
        self._scratch_loop: list = [None]  # the formatters' buffers: the loop's, the thread's
        self._scratch_thread: list = [None]
        super().__init__(path, flush_s)

    def _open(self, path: Path):
        return path.open("wb")

    def write(self, text: str) -> None:
        super().write(text)
        with self._lock:
            self._batch = None  # the rows after the text go to a new batch, after it

    def _taken(self) -> None:
        # the thread owns the batches it took: the loop starts a new one, formats none of them
        self._batch, self._loops = None, []

    def write_row(self, values: list, text: Callable[[list], str]) -> None:
        """Append a row; ``text(values)`` makes its line in this thread where the C
        formatter does not take the row (see :meth:`RowPacker.pack`)."""
        if self._error is not None:
            raise OSError(f"writing {self._f.name} failed: {self._error}") from self._error
        with self._lock:
            b = self._batch
            if b is None or len(b) >= self.BATCH_ROWS:
                b = self._batch = RowBatch()
                self._pending.append(b)
                self._loops.append(b)
            if self._packer.pack(b, values):
                return
        line = text(values)
        with self._lock:
            self._pending.append(line)
            self._batch = None  # the rows after it go to a new batch

    def idle(self, until: float) -> None:
        """Format the rows written so far, one at a time, starting none once
        ``time.perf_counter()`` has reached ``until`` (a row in progress finishes: about
        12 µs here for values from 1e-6 to 2^52, ~50 µs outside that range, longer if the
        machine stalls it). The pacer calls it in a cycle's spare time: the formatting
        then costs the cycle nothing and runs on no other core. What is left, the thread
        formats when it writes."""
        with self._lock:
            loops = self._loops
            while loops and time.perf_counter() < until:
                b = loops[0]
                if b.done < len(b):
                    self._packer.format(b, 1, self._scratch_loop, keep_gil=True)
                elif b is not self._batch:  # full, and formatted
                    loops.pop(0)
                else:
                    break

    def _write_out(self, chunk: list) -> None:
        texts: list[str] = []
        for item in chunk:
            if isinstance(item, str):
                texts.append(item)
                continue
            if texts:
                self._f.write("".join(texts).encode())
                texts = []
            self._packer.format(item, len(item), self._scratch_thread)
            if item.out:
                self._f.write(item.out)
        if texts:
            self._f.write("".join(texts).encode())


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
