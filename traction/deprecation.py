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


def warn_deprecated(message: str) -> None:
    """A ``DeprecationWarning`` attributed to the first caller outside traction (a user's
    script, a notebook's cell, the ``traction`` command's entry), where Python's default
    filters show it once, rather than to the traction module that noticed the old form."""
    frame, level = sys._getframe(1), 2
    while frame is not None and frame.f_globals.get("__name__", "").partition(".")[0] == (
        "traction"
    ):
        frame, level = frame.f_back, level + 1
    warnings.warn(message, DeprecationWarning, stacklevel=level)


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


def moved_to(old: str) -> str | None:
    """Where the module at the old path ``old`` is now: :data:`MOVED_MODULES`'s entry, or a
    module under a moved package (``traction.io.runlog.folder`` -> ``traction.runlog.folder``);
    None for a path that did not move."""
    if old in MOVED_MODULES:
        return MOVED_MODULES[old]
    head = old
    while "." in head:
        head, _, _ = head.rpartition(".")
        if head in MOVED_MODULES:
            return MOVED_MODULES[head] + old[len(head) :]
    return None


class _MovedModules(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """An old module path is the module it moved to, with a warning: a module the very object
    (its own identity kept), a package a module forwarding to it (:class:`_Forward`)."""

    def __init__(self) -> None:
        self._own: dict[str, tuple] = {}

    def find_spec(self, fullname: str, path: Any = None, target: Any = None):
        new = moved_to(fullname)
        if new is None or importlib.util.find_spec(new) is None:
            return None  # not moved, or moved nowhere that exists: the usual error
        spec = importlib.util.spec_from_loader(fullname, self)
        new_spec = importlib.util.find_spec(new)
        if new_spec.submodule_search_locations is not None:  # a package: a forwarding module
            spec.submodule_search_locations = list(new_spec.submodule_search_locations)
        return spec

    def create_module(self, spec):
        new = moved_to(spec.name)
        warn_moved(spec.name, new, stacklevel=2)
        module = importlib.import_module(new)
        if hasattr(module, "__path__"):
            # an old package path: a module forwarding to the new package, so that importing
            # a module under the old path, which Python then sets as an attribute of its
            # parent, cannot overwrite a name of the new package (the function
            # traction.run.assemble with the module traction.run.assemble)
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

    def get_resource_reader(self, fullname: str):
        """``importlib.resources`` on an old package path reads the new package's files."""
        new = importlib.import_module(moved_to(fullname))
        return new.__spec__.loader.get_resource_reader(new.__name__)


class _Forward(types.ModuleType):
    """An old package path: every name is the new package's; its modules are answered by the
    import hook under their old paths, and are never set on it (they would hide a name of the
    new package)."""

    def __init__(self, name: str, new: types.ModuleType) -> None:
        super().__init__(name, new.__doc__)
        object.__setattr__(self, "_new", new)
        object.__setattr__(self, "__path__", list(new.__path__))
        object.__setattr__(self, "__all__", list(getattr(new, "__all__", ())))

    def __getattr__(self, name: str) -> Any:
        return getattr(self._new, name)

    def __setattr__(self, name: str, value: Any) -> None:
        if isinstance(value, types.ModuleType) and not name.startswith("__"):
            return  # a module imported under the old path: reached through the new package
        object.__setattr__(self, name, value)


def install() -> None:
    """Answer the old module paths (once per interpreter; ``import traction`` calls it)."""
    if not any(isinstance(f, _MovedModules) for f in sys.meta_path):
        sys.meta_path.insert(0, _MovedModules())
