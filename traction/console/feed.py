"""The console's live data, from the loop's process to the console's: a tap on the run's
recorder that writes every n-th completed row (with the run's status) and every event to a
pipe, and the source that reads the operator's actions back from the other pipe.

The console's server runs in a process of its own (:mod:`traction.console.server`), so its
Python (JSON, the WebSocket, its clients) never holds the loop's GIL. In the loop's thread
:meth:`Feed.row` costs a counter and, every ``1 / rate_hz``, one non-blocking ``os.write`` of
a few hundred bytes; a console that stalls fills the pipe and loses rows (counted), it never
stops the loop. :class:`PipeSource` is polled by the loop's
:class:`~traction.operator.controls.Operated` every ``poll_s``: one non-blocking ``os.read``.
"""

from __future__ import annotations

import json
import math
import os
import pickle
import select
import struct
from collections.abc import Callable
from typing import Any

from traction.operator.controls import Action
from traction.runlog.folder import COLUMNS

#: the columns the page shows, in the order its rows carry them
LIVE_COLUMNS = (
    "t_s",
    "t_unix_ns",
    "Fg_target_N",
    "Fp_target_N",
    "Fg_est_N",
    "Fp_est_N",
    "Fg_true_N",
    "Fp_true_N",
    "dp_est_mm",
    "dp_true_mm",
    "dl_mm",
    "du_mm",
    "u1_mm_s",
    "u2_mm_s",
    "sup_mode",
    "compute_s",
    "cam_age_s",
)

#: a frame at most this long is written whole or not at all (POSIX: PIPE_BUF >= 512; 4096
#: on Linux)
ATOMIC = getattr(select, "PIPE_BUF", 512)
_HEAD = struct.Struct("<I")


def frame(obj: Any) -> bytes:
    payload = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    return _HEAD.pack(len(payload)) + payload


def unframe(buf: bytearray) -> list[Any]:
    """The whole frames at the start of ``buf`` (removed from it)."""
    out = []
    while len(buf) >= _HEAD.size:
        (n,) = _HEAD.unpack_from(buf)
        if len(buf) < _HEAD.size + n:
            break
        out.append(pickle.loads(bytes(buf[_HEAD.size : _HEAD.size + n])))
        del buf[: _HEAD.size + n]
    return out


class Feed:
    """Decimated rows (``rate_hz``, with ``status()``) and all events of a run, written to
    ``fd`` (the write end of a pipe, made non-blocking here).

    Parameters
    ----------
    period_s : float
        The loop's period.
    rate_hz : float
        Rows handed over per second (the page draws each one it gets).
    fd : int, optional
        Where to write (None: nowhere; :attr:`sent` still counts).
    status : callable, optional
        The run's state with each row (read in the loop's thread: plain attribute reads).
    """

    def __init__(
        self,
        period_s: float,
        rate_hz: float = 25.0,
        fd: int | None = None,
        status: Callable[[], dict[str, Any]] | None = None,
    ) -> None:
        if not (isinstance(rate_hz, int | float) and math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"the console's rate {rate_hz!r} Hz must be a positive number")
        self.every = max(1, round(1.0 / (rate_hz * period_s)))
        self.rate_hz = 1.0 / (self.every * period_s)
        self._k = self.every - 1  # the first complete row goes out at once
        self._index = [COLUMNS.index(c) for c in LIVE_COLUMNS]
        self.fd, self.status = fd, status
        if fd is not None:
            os.set_blocking(fd, False)
        self.sent = 0
        self.dropped = 0  # rows and event batches a full pipe did not take
        self.closed = False  # the console went away (its process ended)
        self._last: list[float] | None = None

    def _write(self, obj: Any) -> None:
        if self.fd is None or self.closed:
            return
        data = frame(obj)
        if len(data) > ATOMIC:  # too long to be written whole: never half a frame
            self.dropped += 1
            return
        try:
            os.write(self.fd, data)
            self.sent += 1
        except BlockingIOError:  # the console is behind: this one is lost
            self.dropped += 1
        except OSError:  # its process ended: the run goes on without it
            self.closed = True

    # --------------------------------------------------------- the loop's thread
    def row(self, values: list[float]) -> None:
        self._k += 1
        self._last = values
        if self._k >= self.every:
            self._k = 0
            st = self.status() if self.status is not None else {}
            self._write(("row", [values[i] for i in self._index], st))

    def events(self, events: list[Any]) -> None:
        batch: list[tuple] = []
        for e in events:
            batch.append((e.time_s, str(e.source), str(e.kind), str(e.message)[:300]))
            if len(batch) == 8:
                self._write(("events", batch))
                batch = []
        if batch:
            self._write(("events", batch))

    def flush(self) -> None:
        """The last row and status out, if decimation held them back (the run's end: the
        recorder calls it)."""
        if self._k and self._last is not None:  # the final state, not only the decimated
            self._k = self.every - 1
            self.row(self._last)

    def close(self) -> None:
        """End of the run: the last row and status go out, then the console stops."""
        self.flush()
        if self.fd is not None and not self.closed:
            self.closed = True
            try:
                os.close(self.fd)
            except OSError:
                pass


class PipeSource:
    """The operator's actions and the console's refusals, read from ``fd`` (JSON lines) by
    the loop's :class:`~traction.operator.controls.Operated` (``controls.sources``)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        os.set_blocking(fd, False)
        self._buf = b""
        self.stats: dict[str, Any] = {}  # the console's last report (clients, drops)

    def messages(self) -> list[dict[str, Any]]:
        try:
            while chunk := os.read(self.fd, 65536):
                self._buf += chunk
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            return []
        *lines, self._buf = self._buf.split(b"\n")
        out = []
        for line in lines:
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            if isinstance(msg, dict):
                out.append(msg)
        return out

    def poll(self, t: float, operated: Any) -> None:
        for msg in self.messages():
            self.take(msg, operated.controls)

    def take(self, msg: dict[str, Any], controls: Any) -> None:
        kind = msg.get("type")
        if kind in ("action", "refused"):
            action = Action(str(msg.get("kind")), str(msg.get("by")), msg.get("value"))
            if kind == "action":
                controls.submit(action)
            else:
                controls.refused(action, str(msg.get("reason")))
        elif kind == "stats":
            self.stats = msg


def json_number(v: Any) -> Any:
    if isinstance(v, int):
        return v
    v = float(v)
    return v if math.isfinite(v) else None
