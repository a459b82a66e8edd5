"""The package's shape: no import cycle, no upward import, and
the contracts importable without anything heavy. Read from the source (every import
statement, the ones inside functions too), not from what a test run happened to load."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "traction"

#: each part of traction and its layer: a module may import its own part and lower layers only
#: (the contracts at the bottom, the command line at the top)
LAYERS = {
    "_version": 0,
    "contracts": 0,
    "settings": 0,
    "buildcache": 0,  # where compiled steps are kept (traction.buildcache)
    "deprecation": -1,  # moved names and renamed fields: the warning, the hook (stdlib only)
    "extras": 0,  # the optional extras and their install hint (traction.extras)
    "signals": 0,  # SIGTERM as an exception, for every command (traction.signals; stdlib only)
    "model": 1,
    "reference": 2,
    "metrics": 2,
    "plotting": 2,
    "estimation": 3,
    "plant": 3,  # the plants: simulated, serial, the emulator (traction.plant)
    "runlog": 3,  # the run log, its writer and export (traction.runlog)
    "control": 4,
    "operator": 4,  # the operator's actions and the resection's operators (traction.operator)
    "calibration": 4,  # the instrument's calibration on the rig (traction.calibration)
    "pid_baseline": 5,
    "mpc": 5,
    "supervisor": 5,
    "registry": 6,
    "console": 6,  # the live feed and the page (traction.console)
    "resection": 7,
    "run": 8,  # a run: its spec, assembly, closed loop and real-time pacing (traction.run)
    "lab": 9,
    "studies": 10,
    "cli": 11,
    "io": 12,  # deprecated aliases of plant and runlog: nothing inside imports them
    "__main__": 12,
    "": 12,  # the package itself: the Python API, which nothing inside imports
}


def module_name(path: Path) -> str:
    parts = ("traction", *path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def part(module: str) -> str:
    bits = module.split(".")
    return bits[1] if len(bits) > 1 else ""


def imports(path: Path, module: str) -> set[str]:
    """The traction modules ``path`` imports (absolute and relative, at any depth)."""
    out: set[str] = set()
    is_pkg = path.name == "__init__.py"
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "traction"}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")[: len(module.split(".")) - node.level + is_pkg]
                name = ".".join([*base, *([node.module] if node.module else [])])
            else:
                name = node.module or ""
            if name.split(".")[0] != "traction":
                continue
            out.add(name)
            for a in node.names:  # "from traction.plant import simulated": a module
                if (
                    (ROOT.parent / (name + "." + a.name).replace(".", "/"))
                    .with_suffix(".py")
                    .exists()
                ):
                    out.add(f"{name}.{a.name}")
    return out


def graph() -> dict[str, set[str]]:
    mods = {module_name(p): p for p in ROOT.rglob("*.py")}
    return {m: {i for i in imports(p, m) if i in mods and i != m} for m, p in mods.items()}


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(g[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10_000)
    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_the_checker_sees_a_cycle_and_an_upward_import():
    """The checks can fail: a made-up graph with a cycle and an upward edge is caught."""
    g = {"traction.a": {"traction.b"}, "traction.b": {"traction.a"}, "traction.c": set()}
    assert cycles(g) == [["traction.a", "traction.b"]]
    assert LAYERS[part("traction.run.loop")] > LAYERS[part("traction.model")]


def test_no_import_cycle():
    assert cycles(graph()) == []


def test_no_upward_import():
    bad = []
    for m, deps in sorted(graph().items()):
        for d in sorted(deps):
            a, b = part(m), part(d)
            assert a in LAYERS and b in LAYERS, f"{m} or {d}: add its part to LAYERS"
            if a != b and LAYERS[b] >= LAYERS[a]:
                bad.append(f"{m} (layer {LAYERS[a]}) imports {d} (layer {LAYERS[b]})")
    assert bad == []


def test_contracts_and_the_package_import_nothing_heavy():
    """``import traction``, ``traction.contracts`` and the contract types from ``traction.plant``
    load no CasADi, numpy or matplotlib, and
    the API's names resolve; importing the studies leaves matplotlib's backend alone."""
    code = (
        "import sys, traction, traction.contracts\n"
        "from traction.plant import Command, Measurement\n"
        "heavy = [m for m in ('casadi', 'numpy', 'matplotlib') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
        "import matplotlib\n"
        "matplotlib.use('svg')\n"
        "import traction.studies, traction.studies.compare, traction.plotting\n"
        "assert matplotlib.get_backend() == 'svg', matplotlib.get_backend()\n"
        "missing = [n for n in traction.__all__ if getattr(traction, n, None) is None]\n"
        "assert not missing, missing\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def test_the_public_functions_have_numpydoc_sections():
    """Every function the package exports documents its Parameters and its Returns."""
    import inspect

    import traction

    missing = []
    for name in traction.__all__:
        obj = getattr(traction, name)
        if not inspect.isfunction(obj):
            continue
        doc = inspect.getdoc(obj) or ""
        takes = [p for p in inspect.signature(obj).parameters.values() if p.name != "self"]
        for section in (["Parameters"] if takes else []) + ["Returns"]:
            if f"{section}\n---" not in doc:
                missing.append(f"{name}: {section}")
    assert missing == []


def test_every_c_source_is_package_data():
    """A C source the package builds at run time ships with it (``pip install .`` copies only
    the package data listed in pyproject.toml): a missing glob made the installed product
    fall back to its Python engines."""
    import fnmatch
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    data = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"
    ]
    for src in (root / "traction").rglob("*.c"):
        rel = src.relative_to(root)
        package = (
            ".".join(rel.parent.parts[:-1])
            if rel.parent.name == "csrc"
            else ".".join(rel.parent.parts)
        )
        inside = str(src.relative_to(root / Path(*package.split("."))))
        globs = data.get(package, [])
        assert any(fnmatch.fnmatch(inside, g) for g in globs), f"{rel} is not package data"


def test_the_old_module_paths_work_for_a_release_with_a_warning():
    """Issue 28 moved traction.io to traction.plant and traction.runlog, the rig and the loop
    to traction.run, the operators to traction.operator: every old module path is the new
    module itself, every old name the new object, each with a DeprecationWarning naming the
    new place; no module inside traction imports the old paths."""
    import importlib
    import warnings

    from traction.deprecation import MOVED_MODULES

    for name, new in MOVED_MODULES.items():
        sys.modules.pop(name, None)  # as a first import does
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            mod = importlib.import_module(name)
        if hasattr(importlib.import_module(new), "__path__"):  # an old package: forwards
            assert set(mod.__all__) == set(importlib.import_module(new).__all__), name
            for attr in mod.__all__:
                assert getattr(mod, attr) is getattr(importlib.import_module(new), attr)
        else:
            assert mod is importlib.import_module(new), name
        assert any(
            issubclass(w.category, DeprecationWarning) and new in str(w.message) for w in seen
        )
    import traction.plant as plant

    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        from traction.io import SimulatedPlant
    assert SimulatedPlant is plant.SimulatedPlant
    assert "traction.plant.SimulatedPlant" in str(seen[0].message)
    old_paths = {"traction.io", *MOVED_MODULES}
    inside = [
        path
        for path in ROOT.rglob("*.py")
        if path.parts[-2:] != ("io", "__init__.py")
        and any(d in old_paths for d in imports(path, module_name(path)))
    ]
    assert inside == []


def _only_re_exports(tree: ast.Module) -> bool:
    """A module whose statements are only a docstring, imports, ``__all__`` and a module
    ``__getattr__`` taken from elsewhere: a shim."""
    for node in tree.body:
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):
            continue
        if isinstance(node, ast.Import | ast.ImportFrom):
            continue
        if isinstance(node, ast.Assign | ast.AnnAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if all(getattr(t, "id", "") in ("__all__", "__getattr__") for t in targets):
                continue
        return False
    return True


def test_no_module_only_re_exports():
    """Issue 28's target: no module that only re-exports (a package's __init__ aside)."""
    assert _only_re_exports(ast.parse('"""doc"""\nfrom a import b\n__all__ = ["b"]\n'))
    assert not _only_re_exports(ast.parse("from a import b\nX = 1\n"))
    shims = [
        str(path.relative_to(ROOT))
        for path in sorted(ROOT.rglob("*.py"))
        if path.name != "__init__.py" and _only_re_exports(ast.parse(path.read_text()))
    ]
    assert shims == []


def test_the_studies_old_re_exports_work_with_a_warning_and_nothing_inside_uses_them():
    import importlib
    import warnings

    for mod in ("base", "compare", "faults", "robustness", "summary"):
        m = importlib.import_module(f"traction.studies.{mod}")
        for name, home in m._MOVED.items():
            with warnings.catch_warnings(record=True) as seen:
                warnings.simplefilter("always")
                value = getattr(m, name)
            assert value is getattr(importlib.import_module(home), name)
            assert seen and issubclass(seen[0].category, DeprecationWarning), (mod, name)
    for path in ROOT.rglob("*.py"):  # no module of traction imports a name through them
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith(
                "traction.studies."
            ):
                m = importlib.import_module(node.module)
                moved = getattr(m, "_MOVED", {})
                assert not [a.name for a in node.names if a.name in moved], (path, node.module)


def test_an_old_path_leaves_the_new_module_its_own_identity(tmp_path):
    """Importing ``traction.io.runlog`` once stamped the old path's spec on ``traction.runlog``,
    which then was no package for importlib.resources: every later run that wrote a log failed
    (its C row formatter's source not found). The new modules keep their spec, loader and
    package; a run that writes its log works after the old paths are imported."""
    import importlib
    import warnings
    from importlib import resources

    from traction.deprecation import MOVED_MODULES

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        for name in MOVED_MODULES:
            sys.modules.pop(name, None)
            importlib.import_module(name)
        star: dict = {}
        exec("from traction.io import *", star)  # the names it gave before
    assert {"SimulatedPlant", "preset", "Command"} <= set(star)
    for new in MOVED_MODULES.values():
        m = importlib.import_module(new)
        assert m.__spec__.name == new and m.__name__ == new, new
    assert (resources.files("traction.runlog") / "folder.py").is_file()
    assert (resources.files("traction.plant.sim") / "csrc" / "plant_step.c").is_file()
    import traction
    import traction.run

    assert callable(traction.run.assemble)  # not the module the old path traction.rig.assemble is
    log = traction.simulate(controller="pid", duration_s=0.2, out_dir=tmp_path / "run")
    assert len(log) == 20 and (tmp_path / "run" / "run.csv").exists()


def test_modules_under_an_old_package_path_hide_no_name_and_load_no_second_copy():
    """A review found: importing a module under an old package path set it on the package
    (the function traction.rig.assemble, traction.plant.emulator.serve, became modules), a
    path under a moved package not listed loaded a second copy of its module, and
    importlib.resources did not read an old package path."""
    import importlib
    import warnings
    from importlib import resources

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        for name in ("traction.rig", "traction.rig.assemble", "traction.io.emulator"):
            sys.modules.pop(name, None)
        importlib.import_module("traction.rig.assemble")
        importlib.import_module("traction.io.emulator.serve")
        importlib.import_module("traction.io.runlog.folder")
        from traction.rig import assemble

        rig_files = resources.files("traction.rig")
    import traction.plant.emulator as emulator
    import traction.run
    import traction.runlog
    import traction.runlog.folder

    assert callable(assemble) and assemble is traction.run.assemble
    assert callable(emulator.serve) and not isinstance(emulator.serve, type(sys))
    assert traction.runlog.folder.RunLog is traction.runlog.RunLog
    assert sys.modules["traction.io.runlog.folder"] is traction.runlog.folder
    assert (rig_files / "assemble.py").is_file()
