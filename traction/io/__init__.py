"""Deprecated: the plants moved to :mod:`traction.plant` and the run logs to
:mod:`traction.runlog` (issue 28's renovation). Every old name and module path keeps working
for one release, with a ``DeprecationWarning`` naming its new place (``CHANGELOG.md`` lists
them): ``from traction.io import SimulatedPlant`` gives :class:`traction.plant.SimulatedPlant`,
``import traction.io.simulated`` gives :mod:`traction.plant.sim.simulated` itself.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
from typing import Any

from traction.deprecation import moved_names, warn_moved

#: each old module under traction.io and where it is now
MOVED = {
    "interface": "traction.contracts",
    "simulated": "traction.plant.sim.simulated",
    "sim_settings": "traction.plant.sim.settings",
    "sim_compiled": "traction.plant.sim.compiled",
    "bridge": "traction.plant.sim.bridge",
    "conformance": "traction.plant.conformance",
    "serial_plant": "traction.plant.serial.plant",
    "serial_link": "traction.plant.serial.link",
    "protocol": "traction.plant.serial.protocol",
    "emulator": "traction.plant.emulator",
    "emulator_device": "traction.plant.emulator.device",
    "emulator_transport": "traction.plant.emulator.transport",
    "emulator_serve": "traction.plant.emulator.serve",
    "runlog": "traction.runlog",
    "runlog_folder": "traction.runlog.folder",
    "runlog_recorder": "traction.runlog.recorder",
    "runlog_writer": "traction.runlog.writer",
    "rowfmt": "traction.runlog.rowfmt",
    "export": "traction.runlog.export",
}


class _MovedModules(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """``traction.io.X`` is the module it moved to (the same object, private names too)."""

    def find_spec(self, fullname: str, path: Any = None, target: Any = None):
        head, _, tail = fullname.rpartition(".")
        if head == __name__ and tail in MOVED:
            return importlib.util.spec_from_loader(fullname, self)
        return None

    def create_module(self, spec):
        new = MOVED[spec.name.rpartition(".")[2]]
        warn_moved(spec.name, new, stacklevel=2)
        module = importlib.import_module(new)
        # the import system is about to stamp the old path's spec on it: keep its own
        self._own[spec.name] = (module.__spec__, module.__loader__, module.__package__)
        return module

    def exec_module(self, module) -> None:
        # the module it moved to is already imported; give it back its own identity (its
        # spec, which importlib.resources and pickle read, its loader and its package)
        spec, loader, package = self._own.pop(module.__spec__.name)
        module.__spec__, module.__loader__, module.__package__ = spec, loader, package

    def __init__(self) -> None:
        self._own: dict[str, tuple] = {}


if not any(isinstance(f, _MovedModules) for f in sys.meta_path):
    sys.meta_path.insert(0, _MovedModules())


#: ``from traction.io import *``: the names it gave before (each warns, as any old name does)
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


__getattr__ = moved_names(__name__, {name: "traction.plant" for name in __all__})
