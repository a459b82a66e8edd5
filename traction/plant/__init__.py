"""Plants behind one interface (:class:`traction.contracts.Plant`): the simulated plant
(:mod:`traction.plant.sim`), the serial plant and its wire protocol
(:mod:`traction.plant.serial`), the firmware emulator (:mod:`traction.plant.emulator`), and
one conformance check for every plant (:mod:`traction.plant.conformance`).

The contract types are re-exported here (they live in :mod:`traction.contracts`). The plants
load on first use, so ``from traction.plant import Command`` loads no CasADi.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

from traction.contracts import Command, Event, Flags, Measurement, Plant, Truth

_LAZY = {
    "Departures": "traction.plant.sim.settings",
    "PlantSettings": "traction.plant.sim.settings",
    "preset": "traction.plant.sim.settings",
    "SimulatedPlant": "traction.plant.sim.simulated",
    "SimulationError": "traction.plant.sim.simulated",
    "SerialPlant": "traction.plant.serial.plant",
    "SerialLinkError": "traction.plant.serial.link",
}

__all__ = [
    "Command",
    "Departures",
    "Event",
    "Flags",
    "Measurement",
    "Plant",
    "PlantSettings",
    "SerialLinkError",
    "SerialPlant",
    "SimulatedPlant",
    "SimulationError",
    "Truth",
    "preset",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'traction.plant' has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value
    return value
