"""One status line on a terminal that prompts and messages do not collide with: a message
clears the line, prints itself on its own line, and the status is drawn again below it."""

from __future__ import annotations

import sys
import threading
from typing import TextIO


class StatusLine:
    """``status(text)`` redraws the last line in place (only on a terminal); ``say(text)``
    prints a line above it. One per stream (:meth:`of`), shared by the progress and the
    prompts, locked so two threads never interleave their writes."""

    _lines: dict[int, StatusLine] = {}

    def __init__(self, out: TextIO) -> None:
        self.out = out
        self.text = ""
        self._lock = threading.Lock()
        try:
            self.tty = bool(out.isatty())
        except (AttributeError, ValueError):
            self.tty = False

    @classmethod
    def of(cls, out: TextIO | None = None) -> StatusLine:
        out = out or sys.stderr
        line = cls._lines.get(id(out))
        if line is None or line.out is not out:
            line = cls._lines[id(out)] = cls(out)
        return line

    def status(self, text: str) -> None:
        with self._lock:
            self.text = text
            if self.tty:
                self.out.write("\r\033[K" + text)
                self.out.flush()

    def say(self, text: str) -> None:
        with self._lock:
            if self.tty:
                self.out.write("\r\033[K" + text + "\n" + self.text)
            else:
                self.out.write(text + "\n")
            self.out.flush()

    def end(self) -> None:
        """Leave the status line (a newline after it), e.g. when the run ends."""
        with self._lock:
            if self.tty and self.text:
                self.out.write("\n")
                self.out.flush()
            self.text = ""
