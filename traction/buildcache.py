"""Where traction keeps what it compiles on first use (the plant's step, the MPC's step).

``$TRACTION_CACHE``, else ``$XDG_CACHE_HOME/traction``, else ``~/.cache/traction``; each build
in a folder named by the fingerprint of what it was built from, written whole or not at all.
"""

from __future__ import annotations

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
