"""Controllers behind one interface (the trivial ones, the modes, the backlash inverse) and the
names of every controller; :func:`traction.registry.make_controller` builds one by name."""

from __future__ import annotations

from traction.control.base import Controller
from traction.control.modes import MODES, ModeSchedule
from traction.control.simple import DecoupledP, Feedforward, Hold

CONTROLLERS = ("pid", "mpc", "mpc-adaptive", "decoupled-p", "feedforward", "hold")

#: each controller's estimator: the PID keeps the paper's; the MPCs use the multi-rate
#: observer (forces at loop rate, the camera's latency compensated: part of their design)
DEFAULT_ESTIMATORS = {"mpc": "observer", "mpc-adaptive": "observer"}


def default_estimator(controller: str) -> str:
    return DEFAULT_ESTIMATORS.get(controller, "paper")


def __getattr__(name: str):
    if name == "make_controller":  # it needs the MPC and the PID: it lives above them now
        raise AttributeError(
            "traction.control.make_controller moved to traction.registry.make_controller"
        )
    raise AttributeError(f"module 'traction.control' has no attribute {name!r}")


__all__ = [
    "CONTROLLERS",
    "DEFAULT_ESTIMATORS",
    "MODES",
    "Controller",
    "default_estimator",
    "DecoupledP",
    "Feedforward",
    "Hold",
    "ModeSchedule",
]
