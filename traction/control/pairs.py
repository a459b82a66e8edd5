"""Controller x estimator pairs: the unit a comparison compares.

A pair is named ``CONTROLLER+ESTIMATOR`` (``pid+paper``, ``pid+observer``, ``mpc+observer``);
a bare controller name means the controller with its own default estimator
(:func:`traction.control.default_estimator`), so ``mpc`` is ``mpc+observer`` and ``pid`` is
``pid+paper``. Pair names are what the CLI's ``--controllers`` takes and what ``summary.json``
is keyed by.
"""

from __future__ import annotations

from traction.control import CONTROLLERS, default_estimator
from traction.estimation import ESTIMATORS


def parse_pair(name: str) -> tuple[str, str]:
    """``"pid+observer"`` -> ``("pid", "observer")``; ``"mpc"`` -> ``("mpc", "observer")``.

    Raises ``ValueError`` with a one-line message naming the bad part."""
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"controller pair {name!r}: expected CONTROLLER[+ESTIMATOR]")
    parts = name.strip().split("+")
    if len(parts) > 2:
        raise ValueError(f"controller pair {name!r}: expected CONTROLLER[+ESTIMATOR]")
    ctrl = parts[0].strip()
    if ctrl not in CONTROLLERS:
        raise ValueError(
            f"controller pair {name!r}: unknown controller {ctrl!r}; known: {list(CONTROLLERS)}"
        )
    est = parts[1].strip() if len(parts) == 2 else default_estimator(ctrl)
    if est not in ESTIMATORS:
        raise ValueError(
            f"controller pair {name!r}: unknown estimator {est!r}; known: {list(ESTIMATORS)}"
        )
    return ctrl, est


def pair_name(name: str) -> str:
    """The canonical ``CONTROLLER+ESTIMATOR`` form of a pair or bare controller name."""
    ctrl, est = parse_pair(name)
    return f"{ctrl}+{est}"
