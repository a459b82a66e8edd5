"""Deprecated: the plants moved to :mod:`traction.plant` and the run logs to
:mod:`traction.runlog` (issue 28's renovation). Every old name and module path keeps working
for one release, with a ``DeprecationWarning`` naming its new place (``CHANGELOG.md`` lists
them): ``from traction.io import SimulatedPlant`` gives :class:`traction.plant.SimulatedPlant`,
``import traction.io.simulated`` gives :mod:`traction.plant.sim.simulated` itself.
"""

from __future__ import annotations

from traction.deprecation import moved_names

# the old module paths (traction.io.simulated, ...) are answered by the import hook of
# traction.deprecation (MOVED_MODULES); this package keeps the old names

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
