"""Controllers behind one interface, and a registry by name for the CLI and studies."""

from __future__ import annotations

from traction.control.base import Controller
from traction.control.simple import DecoupledP, Feedforward, Hold
from traction.model.params import ModelParams

CONTROLLERS = ("decoupled-p", "feedforward", "hold")


def make_controller(name: str, params: ModelParams, period_s: float) -> Controller:
    """A controller by name, for the nominal model ``params`` at ``period_s``."""
    if name == "decoupled-p":
        return DecoupledP(params)
    if name == "feedforward":
        return Feedforward(params, period_s)
    if name == "hold":
        return Hold()
    raise ValueError(f"unknown controller {name!r}; known: {list(CONTROLLERS)}")


__all__ = ["CONTROLLERS", "Controller", "DecoupledP", "Feedforward", "Hold", "make_controller"]
