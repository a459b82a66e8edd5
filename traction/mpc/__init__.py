"""Linear MPC built from the symbolic model, solved by OSQP or by generated C.

The names below load their module on first use (PEP 562): checking an ``[mpc]`` table
(``MPCSettings``) does not import the solvers.
"""

from __future__ import annotations

import importlib
from typing import Any

_HOME = {
    "MPC": "controller",
    "STATUS_ESTIMATE_FALLBACK": "settings",
    "STATUS_OK": "settings",
    "STATUS_RESOLVED": "settings",
    "STATUS_SOLVER_FALLBACK": "settings",
    "MPCSettings": "settings",
    "Limits": "qp",
    "Weights": "qp",
}

__all__ = sorted(_HOME)


#: test-only code moved out of the package (issue 28)
_TEST_ONLY = {"CondensedQP", "prediction"}


def __getattr__(name: str) -> Any:
    home = _HOME.get(name)
    if name in _TEST_ONLY:
        raise AttributeError(
            f"traction.mpc.{name} was test-only code: it is tests/mpc/condensed.py now"
        )
    if home is None:
        raise AttributeError(f"module 'traction.mpc' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"traction.mpc.{home}"), name)
    globals()[name] = value
    return value
