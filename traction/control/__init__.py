"""Controllers behind one interface, and a registry by name for the CLI and studies."""

from __future__ import annotations

from traction.control.base import Controller
from traction.control.modes import MODES, ModeSchedule
from traction.control.simple import DecoupledP, Feedforward, Hold
from traction.model.params import ModelParams

CONTROLLERS = ("pid", "decoupled-p", "feedforward", "hold")


def make_controller(
    name: str, params: ModelParams, period_s: float, schedule: ModeSchedule | None = None
) -> Controller:
    """A controller by name for the nominal model ``params`` at ``period_s``.

    ``schedule`` sets the modes over time for controllers that have modes (default: joint).
    """
    if name == "pid":
        from traction.pid_baseline import PaperPID, PIDSettings

        return PaperPID(params, PIDSettings(period_s=period_s), schedule)
    if name == "decoupled-p":
        return DecoupledP(params)
    if name == "feedforward":
        return Feedforward(params, period_s)
    if name == "hold":
        return Hold()
    raise ValueError(f"unknown controller {name!r}; known: {list(CONTROLLERS)}")


__all__ = [
    "CONTROLLERS",
    "MODES",
    "Controller",
    "DecoupledP",
    "Feedforward",
    "Hold",
    "ModeSchedule",
    "make_controller",
]
