"""Plants behind one interface: the simulated plant, the serial plant, the firmware emulator,
the wire protocol and the run logs.

The contract types (``Measurement``, ``Command``, ``Event``, ``Plant``, ...) live in
:mod:`traction.contracts`; they are re-exported here, where they were first published. The
plants load on first use, so ``from traction.io import Command`` loads no CasADi.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

from traction.contracts import Command, Event, Flags, Measurement, Plant, Truth

_LAZY = {
    "Departures": "traction.io.sim_settings",
    "PlantSettings": "traction.io.sim_settings",
    "preset": "traction.io.sim_settings",
    "SimulatedPlant": "traction.io.simulated",
    "SimulationError": "traction.io.simulated",
}

__all__ = [
    "Command",
    "Departures",
    "Event",
    "Flags",
    "Measurement",
    "Plant",
    "PlantSettings",
    "SimulatedPlant",
    "SimulationError",
    "Truth",
    "preset",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'traction.io' has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value
    return value
