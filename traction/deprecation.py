"""Names and modules that moved (issue 28's renovation): the one warning they give, the
module ``__getattr__`` that serves a moved name from its new home, and the import hook that
makes an old module path the new module itself, each for one release (``CHANGELOG.md``).

No module is kept only to re-export another: an old path is answered by :data:`MOVED_MODULES`
(installed on ``sys.meta_path`` when ``traction`` is imported), an old name by a package's
``__getattr__`` (:func:`moved_names`).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import types
import warnings
from collections.abc import Callable
from typing import Any

#: each old module path -> the module it is now (the same object, private names too)
MOVED_MODULES = {
    **{
        f"traction.io.{old}": new
        for old, new in {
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
            "export": "traction.runlog.export",
        }.items()
    },
    "traction.console.controls": "traction.operator.controls",
    "traction.console.terminal": "traction.operator.terminal",
    "traction.resection.operators": "traction.operator.resection",
    "traction.rig": "traction.run",
    "traction.rig.spec": "traction.run.spec",
    "traction.rig.assemble": "traction.run.assemble",
    "traction.loop": "traction.run.loop",
    "traction.realtime": "traction.run.realtime",
}


def warn_moved(old: str, new: str, stacklevel: int = 2) -> None:
    """The ``DeprecationWarning`` for ``old`` now at ``new``; ``stacklevel`` counts from the
    caller of this function (2: its caller's caller, the code that used the old name)."""
    warnings.warn(
        f"{old} moved to {new}; the old name works until the next release",
        DeprecationWarning,
        stacklevel=stacklevel + 1,
    )


def moved_names(module: str, moved: dict[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__``: each name of ``moved`` (name -> the module it lives in now)
    from there, with a warning; any other missing name an AttributeError, as Python's own."""

    def __getattr__(name: str) -> Any:
        home = moved.get(name)
        if home is None:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        warn_moved(f"{module}.{name}", f"{home}.{name}")
        return getattr(importlib.import_module(home), name)

    return __getattr__


class _MovedModules(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """An old module path (:data:`MOVED_MODULES`) is the module it moved to, with a warning."""

    def __init__(self) -> None:
        self._own: dict[str, tuple] = {}

    def find_spec(self, fullname: str, path: Any = None, target: Any = None):
        if fullname in MOVED_MODULES:
            return importlib.util.spec_from_loader(fullname, self)
        return None

    def create_module(self, spec):
        new = MOVED_MODULES[spec.name]
        warn_moved(spec.name, new, stacklevel=2)
        module = importlib.import_module(new)
        if any(old.startswith(spec.name + ".") for old in MOVED_MODULES):
            # an old package whose modules moved too (traction.rig): a module forwarding to
            # the new one, so that importing an old submodule, which Python then sets as an
            # attribute of its parent, cannot overwrite a name of the new package (the
            # function traction.run.assemble with the module traction.run.assemble)
            return _Forward(spec.name, module)
        # the import system is about to stamp the old path's spec on it: keep its own
        self._own[spec.name] = (module.__spec__, module.__loader__, module.__package__)
        return module

    def exec_module(self, module) -> None:
        if isinstance(module, _Forward):
            return
        # the module it moved to is already imported; give it back its own identity (its
        # spec, which importlib.resources and pickle read, its loader and its package)
        spec, loader, package = self._own.pop(module.__spec__.name)
        module.__spec__, module.__loader__, module.__package__ = spec, loader, package


class _Forward(types.ModuleType):
    """An old package path: every name is the new package's (its submodules are answered by
    the import hook, by their old paths)."""

    def __init__(self, name: str, new: types.ModuleType) -> None:
        super().__init__(name, new.__doc__)
        self.__path__: list[str] = []
        self.__all__ = list(getattr(new, "__all__", ()))
        self._new = new

    def __getattr__(self, name: str) -> Any:
        return getattr(self._new, name)


def install() -> None:
    """Answer the old module paths (once per interpreter; ``import traction`` calls it)."""
    if not any(isinstance(f, _MovedModules) for f in sys.meta_path):
        sys.meta_path.insert(0, _MovedModules())
