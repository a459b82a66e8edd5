"""Where traction keeps what it compiles on first use (the plant's step, the MPC's step).

``$TRACTION_CACHE``, else ``$XDG_CACHE_HOME/traction``, else ``~/.cache/traction``; each build
in a folder named by the fingerprint of what it was built from, written whole or not at all.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path


def cache_dir() -> Path:
    """The cache's root (not created here)."""
    if os.environ.get("TRACTION_CACHE"):
        return Path(os.environ["TRACTION_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "traction"


class BuildError(RuntimeError):
    """Building or loading compiled code failed (the MPC's ``CodegenError``, the plant's
    ``EngineUnavailable``): one line for the user, never a traceback."""


def env_asks_for(var: str, choices: tuple[str, ...], reference: str) -> bool:
    """Whether ``$var`` asks for ``reference`` (the Python plant, osqp): the one value that
    is strict there; any other of ``choices`` means "where it can". A value not among
    ``choices`` is a ValueError naming the variable."""
    value = os.environ.get(var) or "auto"
    if value not in choices:
        raise ValueError(f"{var} = {value!r}: expected one of {choices}")
    return value == reference


_warned: set[str] = set()


def warn_once(message: str) -> None:
    """Log a fallback (no compiler, a damaged build) once per process."""
    if message not in _warned:
        _warned.add(message)
        logging.getLogger("traction").warning(message)
