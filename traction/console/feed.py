"""The console's live data: a tap on the run's recorder that hands every n-th completed row
(and every event) to the console's thread, and takes them back out there.

In the loop's thread :meth:`Feed.row` costs a counter and, every ``1 / rate_hz``, one
append of the row the recorder already built (a :class:`collections.deque`: atomic, no
lock); nothing there waits on the console, its clients or their sockets.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

from traction.io.runlog_folder import COLUMNS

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


class Feed:
    """Decimated rows (``rate_hz``) and all events of a run, from the loop to the console.

    Parameters
    ----------
    period_s : float
        The loop's period.
    rate_hz : float
        Rows handed over per second (the page draws each batch it gets).
    keep : int
        Rows and events held for a console that has not taken them yet (the oldest are
        dropped beyond it: a stalled console never grows the loop's memory).
    """

    def __init__(self, period_s: float, rate_hz: float = 50.0, keep: int = 4096) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"the console's rate {rate_hz!r} Hz must be a positive number")
        self.every = max(1, round(1.0 / (rate_hz * period_s)))
        self.rate_hz = 1.0 / (self.every * period_s)
        self._k = self.every - 1  # the first complete row goes out at once
        self._rows: deque[list[float]] = deque(maxlen=keep)
        self._events: deque[Any] = deque(maxlen=keep)
        self._index = [COLUMNS.index(c) for c in LIVE_COLUMNS]

    # --------------------------------------------------------- the loop's thread
    def row(self, values: list[float]) -> None:
        self._k += 1
        if self._k >= self.every:
            self._k = 0
            self._rows.append(values)

    def events(self, events: list[Any]) -> None:
        self._events.extend(events)

    # --------------------------------------------------------- the console's thread
    def drain(self) -> tuple[list[list[Any]], list[dict[str, Any]]]:
        """The rows (LIVE_COLUMNS, NaN as None) and events taken since the last call."""
        rows, events = [], []
        while self._rows:
            v = self._rows.popleft()
            rows.append([_json_number(v[i]) for i in self._index])
        while self._events:
            e = self._events.popleft()
            events.append(
                {
                    "t_s": _json_number(e.time_s),
                    "source": e.source,
                    "kind": e.kind,
                    "message": e.message,
                }
            )
        return rows, events


def _json_number(v: Any) -> Any:
    if isinstance(v, int):
        return v
    v = float(v)
    return v if math.isfinite(v) else None
