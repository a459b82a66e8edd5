"""A file written by a background thread: the loop hands it text and never waits on the
disk (the run log's ``run.csv`` and ``events.csv``, :mod:`traction.io.runlog_recorder`)."""

from __future__ import annotations

import threading
from pathlib import Path


class BackgroundFile:
    """A text file whose writes happen on a background thread.

    The loop thread only appends strings to a list (no system call, so a disk that stalls
    the writer - dirty-page throttling can take milliseconds - never stalls the loop); the
    thread writes them out and flushes them to the OS at least every ``flush_s``.
    """

    def __init__(self, path: Path, flush_s: float) -> None:
        self._f = path.open("w", newline="")
        self._pending: list[str] = []
        self._lock = threading.Lock()
        self._io = threading.Lock()  # the file's writes: the thread's, or a flush's that waits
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
