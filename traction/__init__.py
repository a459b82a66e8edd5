"""traction: grasping- and pulling-force control of miniature force-sensing forceps.

The Python API. Build a run from one spec and run it::

    import traction

    log = traction.simulate(controller="mpc", duration_s=12.0)  # the traction profile
    print(log.metrics(8.0)["Fp"]["tracking"]["rms"])  # N, over the pull
    log.plot("mpc.png")

:class:`RigSpec` names every part of a run (plant, controller, estimator, supervisor,
reference, resection); :func:`assemble` builds it (:class:`Rig`, whose parts can be wrapped),
:func:`simulate` builds and runs it on the simulated plant; :func:`load_lab` reads a lab
settings file into a spec (``lab_tables``: its checked tables; ``lab_spec``: tables -> a
spec). The names are loaded on first use: ``import traction`` itself loads nothing heavy (no
CasADi, no matplotlib, no backend switch).
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

from traction import deprecation as _deprecation
from traction._version import __version__

_deprecation.install()  # the old module paths of issue 28's moves, for one release

#: public name -> the module that defines it
_API = {
    # the composition root and the lab settings file
    "RigSpec": "traction.run",
    "Rig": "traction.run",
    "assemble": "traction.run",
    "simulate": "traction.run",
    "limits": "traction.run",
    "load_lab": "traction.lab",
    "lab_tables": "traction.lab",
    "lab_spec": "traction.lab",
    # contracts
    "Measurement": "traction.contracts",
    "Command": "traction.contracts",
    "Event": "traction.contracts",
    "Estimate": "traction.contracts",
    "Plant": "traction.contracts",
    "Estimator": "traction.contracts",
    "Controller": "traction.contracts",
    "Reference": "traction.contracts",
    # parts by name, and their settings
    "make_controller": "traction.registry",
    "CONTROLLERS": "traction.control",
    "make_estimator": "traction.estimation",
    "ESTIMATORS": "traction.estimation",
    "ModelParams": "traction.model.params",
    "PlantSettings": "traction.plant.sim.settings",
    "preset": "traction.plant.sim.settings",
    "PRESETS": "traction.plant.sim.settings",
    "PIDSettings": "traction.pid_baseline",
    "MPCSettings": "traction.mpc",
    "ObserverSettings": "traction.estimation",
    "SupervisorSettings": "traction.supervisor",
    "ResectionSettings": "traction.resection",
    "ModeSchedule": "traction.control.modes",
    "SettingsError": "traction.settings",
    # plants, the loop, the log
    "SimulatedPlant": "traction.plant.sim.simulated",
    "SerialPlant": "traction.plant.serial.plant",
    "run_closed_loop": "traction.run.loop",
    "RunLog": "traction.runlog",
    # references
    "PiecewiseLinear": "traction.reference",
    "Sinusoid": "traction.reference",
    "traction_profile": "traction.reference",
    "step": "traction.reference",
    "make_profile": "traction.reference",
    "reference_from_csv": "traction.reference",
    # studies
    "run_study": "traction.studies",
    "STUDIES": "traction.studies",
}
_RENAMED = {
    "load_lab": "load_spec",
    "lab_tables": "load",
    "lab_spec": "spec",
    "reference_from_csv": "from_csv",
}

__all__ = ["__version__", *_API]


def __getattr__(name: str) -> Any:
    module = _API.get(name)
    if module is None:
        raise AttributeError(f"module 'traction' has no attribute {name!r}")
    value = getattr(import_module(module), _RENAMED.get(name, name))
    globals()[name] = value  # loaded once
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
