"""Plants behind one interface: the simulated plant (and, later, the serial plant)."""

from traction.io.interface import Command, Event, Flags, Measurement, Plant, Truth
from traction.io.sim_settings import Departures, PlantSettings, preset
from traction.io.simulated import SimulatedPlant, SimulationError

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
