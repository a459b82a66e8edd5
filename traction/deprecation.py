"""Names and modules that moved (issue 28's renovation): the one warning they give, and the
module ``__getattr__`` that serves a moved name from its new home for one release."""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Callable
from typing import Any


def warn_moved(old: str, new: str, stacklevel: int = 2) -> None:
    """The ``DeprecationWarning`` for ``old`` now at ``new``; ``stacklevel`` counts from the
    caller of this function (2: its caller's caller, the code that used the old name)."""
    warnings.warn(
        f"{old} moved to {new}; the old name works until the next release",
        DeprecationWarning,
        stacklevel=stacklevel + 1,
    )


def moved_names(module: str, moved: dict[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__``: each name of ``moved`` (name -> the module it lives in now)
    from there, with a warning; any other missing name an AttributeError, as Python's own."""

    def __getattr__(name: str) -> Any:
        home = moved.get(name)
        if home is None:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        warn_moved(f"{module}.{name}", f"{home}.{name}")
        return getattr(importlib.import_module(home), name)

    return __getattr__
