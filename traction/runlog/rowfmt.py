"""The run log's rows formatted in C, in the loop's spare time or on the writer thread.

Streaming a run at 1 kHz, formatting each row (32 ``repr`` calls and a CRC) in the loop's
thread cost about 16 µs a cycle, and a Python writer thread doing it instead would hold the
GIL in bursts the loop then waits for. So the loop only packs a row's numbers into bytes
(:class:`RowBatch`: one ``struct`` pack, no object kept per value); a real-time loop formats
them in C in the time it would spin before its next deadline (``RowFile.idle``), and the
writer thread formats what is left (``csrc/rowfmt.c``; ctypes releases the GIL during the
call). The text is byte for byte what :func:`traction.runlog.folder._row_fields` makes
(``tests/io/test_rowfmt.py``); a row takes about 8-12 µs in C here, 17-21 µs in Python.

A row holding anything but floats and integers (a bool, a string, an integer beyond 64
bits: a plant's garbage) is formatted by the Python reference in the loop's thread, in its
place. ``TRACTION_LOG_ENGINE=python`` formats every row so; without a C compiler the same,
logged once.
"""

from __future__ import annotations

import ctypes
import struct
from array import array
from importlib import resources
from typing import Any

import numpy as np

from traction.buildcache import BuildError, build_library, env_asks_for, load_once, warn_once

LIBRARY = "libtraction_rowfmt.so"
CFLAGS = "-O2 -fPIC -shared -std=c99"
ENV = "TRACTION_LOG_ENGINE"

#: what a cell's type is formatted as: a float's repr (numpy's floats too: the reference
#: writes ``repr(float(v))``), an integer in decimal (exact types only: a bool is written
#: ``True``, an enum by its own str, so their rows take the Python path)
_FLOATS = frozenset({float, np.float64, np.float32, np.float16})
_INTS = frozenset(
    {int, np.int64, np.int32, np.int16, np.int8, np.uint64, np.uint32, np.uint16, np.uint8}
)


class FormatUnavailable(BuildError):
    """The row formatter cannot be built or loaded here."""


_loaded: dict[str, Any] = {}


def _load():
    src = (resources.files("traction.runlog") / "csrc" / "rowfmt.c").read_text()
    path = build_library(
        "rowfmt", LIBRARY, {"rowfmt.c": src}, CFLAGS, FormatUnavailable, "the row formatter"
    )
    lib = ctypes.CDLL(str(path))  # releases the GIL while it formats: the writer thread's
    # the same library, keeping the GIL: the loop's (in its spare time it holds the GIL
    # anyway; releasing it for 8 us would let another thread take it, the loop waiting)
    held = ctypes.PyDLL(str(path))
    vp = ctypes.c_void_p
    for f in (lib.traction_rowfmt, held.traction_rowfmt):
        f.argtypes = [vp, vp, ctypes.c_long, ctypes.c_int, ctypes.c_char_p, vp, ctypes.c_long]
        f.restype = ctypes.c_long
    lib.rowfmt_keeping_gil = held.traction_rowfmt
    lib.traction_repr.argtypes = [ctypes.c_double, ctypes.c_char_p]
    lib.traction_repr.restype = ctypes.c_int
    lib.traction_rowfmt_init()
    return lib


def library():
    """The loaded formatter (built on first use); :class:`FormatUnavailable` if it cannot be."""
    return load_once(_loaded, _load, FormatUnavailable)


def available() -> bool:
    """Whether rows are formatted in C here (not asked off, and the library loads); a
    fallback is logged once."""
    if env_asks_for(ENV, ("auto", "compiled", "python"), "python"):
        return False
    try:
        library()
    except FormatUnavailable as exc:
        warn_once(f"run log rows formatted in Python: {exc}")
        return False
    return True


def c_repr(x: float) -> str:
    """The C formatter's text for one double (what ``repr(float(x))`` prints)."""
    buf = ctypes.create_string_buffer(48)
    n = library().traction_repr(float(x), buf)
    return buf.raw[:n].decode()


class RowBatch:
    """Rows packed for the C formatter: each cell 8 bytes (a double, or an int64 where the
    row's pattern says so), per row the index of its pattern; the first ``done`` rows are
    formatted already, their text in ``out``."""

    __slots__ = ("cells", "pat", "done", "out")

    def __init__(self) -> None:
        self.cells, self.pat = bytearray(), array("H")
        self.done, self.out = 0, bytearray()

    def __len__(self) -> int:
        return len(self.pat)


class RowPacker:
    """Packs rows of ``n_cols`` values into :class:`RowBatch` es (the loop's side: one
    ``struct`` pack a row) and formats them (:meth:`format`). One packer per file: it holds
    the patterns (which cells are integers) seen so far."""

    def __init__(self, n_cols: int) -> None:
        self.n_cols = n_cols
        self._patterns: dict[tuple[type, ...], tuple[int, struct.Struct] | None] = {}
        self._masks = b""  # per pattern, n_cols bytes: 1 where a cell is an integer
        self._lib = library()

    def _pattern(self, key: tuple[type, ...]) -> tuple[int, struct.Struct] | None:
        if len(key) != self.n_cols or not all(t in _FLOATS or t in _INTS for t in key):
            return None
        if len(self._masks) // self.n_cols >= 65535:  # a pattern index is 16 bits
            return None
        pid = len(self._masks) // self.n_cols
        self._masks += bytes(1 if t in _INTS else 0 for t in key)
        return pid, struct.Struct("=" + "".join("q" if t in _INTS else "d" for t in key))

    def pack(self, batch: RowBatch, values: list) -> bool:
        """Append ``values`` to ``batch``; False (``batch`` unchanged) if the row needs the
        Python formatting."""
        key = tuple(map(type, values))
        try:
            p = self._patterns[key]
        except KeyError:
            p = self._patterns[key] = self._pattern(key)
        if p is None:
            return False
        try:
            batch.cells += p[1].pack(*values)
        except (struct.error, OverflowError, TypeError, ValueError):  # an int beyond 64 bits
            return False
        batch.pat.append(p[0])
        return True

    def format(self, batch: RowBatch, rows: int, scratch: list, keep_gil: bool = False) -> None:
        """Format up to ``rows`` more of ``batch``'s rows onto ``batch.out``. ``scratch`` is
        the caller's one-item list holding its buffer (grown here): two threads formatting
        (the loop in its spare time, the writer) never share one. ``keep_gil``: the loop's
        call, which holds the GIL throughout (the writer's releases it)."""
        start = batch.done
        n = min(rows, len(batch.pat) - start)
        if n <= 0:
            return
        cap = n * (self.n_cols * 25 + 16) + 1
        if scratch[0] is None or len(scratch[0]) < cap:
            scratch[0] = ctypes.create_string_buffer(max(cap, 2 * len(scratch[0] or b"")))
        out = scratch[0]
        masks = self._masks
        cells = (ctypes.c_char * len(batch.cells)).from_buffer(batch.cells)
        fmt = self._lib.rowfmt_keeping_gil if keep_gil else self._lib.traction_rowfmt
        w = fmt(
            ctypes.addressof(cells) + start * self.n_cols * 8,
            batch.pat.buffer_info()[0] + start * batch.pat.itemsize,
            n,
            self.n_cols,
            masks,
            ctypes.addressof(out),
            len(out),
        )
        del cells  # (the export of batch.cells)
        if w < 0:  # not reached: cap holds the longest fields
            raise RuntimeError("the row formatter's buffer was too small")
        batch.out += memoryview(out)[:w]
        batch.done = start + n
