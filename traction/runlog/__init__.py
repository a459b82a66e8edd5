"""Run logs: a tidy table of the loop's signals, an events table, and the run's metadata.

On disk a run is a folder: ``run.csv`` (one row per control period, floats written with
``repr`` so a reload is bit-exact), ``events.csv``, ``meta.json``, and ``run.parquet`` where
pyarrow is installed.

The format and :class:`RunLog` live in :mod:`traction.runlog.folder`, the
:class:`Recorder` that writes a run as it goes in :mod:`traction.runlog.recorder`; this
module keeps every name where it was first published.
"""

from traction.runlog.folder import (
    CHECK_COLUMN,
    COLUMNS,
    EVENT_COLUMNS,
    INT_COLUMNS,
    RunLog,
    RunLogError,
    RunLogWarning,
    _jsonable,
    measurements,
)
from traction.runlog.recorder import Recorder, RunLogWriteError

__all__ = [
    "CHECK_COLUMN",
    "COLUMNS",
    "EVENT_COLUMNS",
    "INT_COLUMNS",
    "Recorder",
    "RunLog",
    "RunLogError",
    "RunLogWarning",
    "RunLogWriteError",
    "_jsonable",
    "measurements",
]
