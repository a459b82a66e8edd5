"""One owner per value (issue 28): the control period and the force limits are each given a
number in one place in traction's source, and every other default refers to it.

The test reads the source (an AST walk, not the running objects), so a new default written
as a literal anywhere (a settings field, a keyword default, a call's keyword, a module
constant) is found; the owners are reported, not assumed.
"""

from __future__ import annotations

import ast
from pathlib import Path

import traction

ROOT = Path(traction.__file__).parent

#: a quantity -> the names it goes by (Python fields, arguments, module constants)
QUANTITIES = {
    "period": {"period_s", "PERIOD_S"},
    "F_g limit": {"Fg_max_N", "FG_MAX_N"},
    "F_p limit": {"Fp_max_N", "FP_MAX_N"},
}


def _number(node: ast.AST | None) -> bool:
    """A literal number, or ``param(<number>, ...)`` (a settings field's default)."""
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        node = node.operand
    if isinstance(node, ast.Constant):
        return isinstance(node.value, int | float) and not isinstance(node.value, bool)
    if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "param" and node.args:
        return _number(node.args[0])
    return False


def _target_name(node: ast.AST) -> str | None:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return node.attr
    return None


def literal_definitions(tree: ast.AST):
    """(name, line) of every place a name is given a literal number."""
    for node in ast.walk(tree):
        if isinstance(node, ast.AnnAssign) and _number(node.value):
            yield _target_name(node.target), node.lineno
        elif isinstance(node, ast.Assign) and _number(node.value):
            for t in node.targets:
                for e in t.elts if isinstance(t, ast.Tuple) else [t]:
                    yield _target_name(e), node.lineno
        elif isinstance(node, ast.Assign) and isinstance(node.value, ast.Tuple):
            for t in node.targets:  # A, B = 0.3, 2.4
                if isinstance(t, ast.Tuple) and len(t.elts) == len(node.value.elts):
                    for e, v in zip(t.elts, node.value.elts, strict=True):
                        if _number(v):
                            yield _target_name(e), node.lineno
        elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            a = node.args
            pos = a.posonlyargs + a.args
            for arg, d in zip(pos[len(pos) - len(a.defaults) :], a.defaults, strict=True):
                if _number(d):
                    yield arg.arg, d.lineno
            for arg, d in zip(a.kwonlyargs, a.kw_defaults, strict=True):
                if d is not None and _number(d):
                    yield arg.arg, d.lineno
        elif isinstance(node, ast.Call):
            for kw in node.keywords:
                if kw.arg and _number(kw.value):
                    yield kw.arg, kw.value.lineno
        elif isinstance(node, ast.Dict):
            for k, v in zip(node.keys, node.values, strict=True):
                if isinstance(k, ast.Constant) and isinstance(k.value, str) and _number(v):
                    yield k.value, v.lineno


def owners() -> dict[str, list[str]]:
    found: dict[str, list[str]] = {q: [] for q in QUANTITIES}
    for path in sorted(ROOT.rglob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        for name, line in literal_definitions(tree):
            for q, names in QUANTITIES.items():
                if name in names:
                    found[q].append(f"{path.relative_to(ROOT.parent)}:{line}")
    return found


def test_the_walk_finds_each_form_of_a_literal_default():
    src = """
PERIOD_S = 0.01
class S:
    period_s: float = param(0.02, lo=0.0)
def f(x, period_s=0.03, *, Fg_max_N=1.0): pass
g(Fp_max_N=2.0)
A, FP_MAX_N = 1, 2.4
d = {"Fg_max_N": 0.3}
ok = dict(period_s=PERIOD_S)
"""
    names = set().union(*QUANTITIES.values()) | {"A"}
    got = sorted((n, ln) for n, ln in literal_definitions(ast.parse(src)) if n in names)
    assert got == [
        ("A", 7),
        ("FP_MAX_N", 7),
        ("Fg_max_N", 5),
        ("Fg_max_N", 8),
        ("Fp_max_N", 6),
        ("PERIOD_S", 2),
        ("period_s", 4),
        ("period_s", 5),
    ]


def test_the_period_and_each_force_limit_have_one_owner():
    found = owners()
    assert {q: len(v) for q, v in found.items()} == {q: 1 for q in QUANTITIES}, found
    assert all(v[0].startswith("traction/contracts.py:") for v in found.values()), found


def test_the_owners_values_reach_every_default():
    from traction.contracts import FG_MAX_N, FP_MAX_N, PERIOD_S
    from traction.estimation.tissue_id import TissueIDSettings
    from traction.mpc import MPCSettings
    from traction.pid_baseline import PIDSettings
    from traction.plant import PlantSettings
    from traction.supervisor import SupervisorSettings

    for cls in (MPCSettings, PIDSettings, PlantSettings, TissueIDSettings):
        assert cls().period_s == PERIOD_S, cls
    for cls in (MPCSettings, SupervisorSettings):
        assert (cls().Fg_max_N, cls().Fp_max_N) == (FG_MAX_N, FP_MAX_N), cls


def test_old_names_load_for_one_release_with_a_warning():
    import pytest

    from traction.mpc import MPCSettings
    from traction.plant import PlantSettings
    from traction.settings import SettingsError, override

    with pytest.warns(DeprecationWarning, match="Fp_range_N"):
        s = override(PlantSettings(), {"reference": {"Fp_max_N": 4.9}})
    assert s.reference.Fp_range_N == 4.9
    with pytest.warns(DeprecationWarning, match="v1_max_mm_s"):
        assert override(MPCSettings(), {"u1_max_mm_s": 10.0}).v1_max_mm_s == 10.0
    with pytest.raises(SettingsError, match="old name"):
        override(MPCSettings(), {"u1_max_mm_s": 10.0, "v1_max_mm_s": 9.0})


def test_the_old_flags_and_the_new_set_the_same_limit():
    from traction.cli.parser import build_parser

    p = build_parser()
    for flags in (["--Fp-max", "1.5"], ["--Fp-max-N", "1.5"]):
        assert p.parse_args(["simulate", *flags]).Fp_max_N == 1.5
    for flags in (["--period", "0.002"], ["--period-s", "0.002"]):
        assert p.parse_args(["codegen", "--out", "x", *flags]).period_s == 0.002


def test_old_names_reach_through_every_path_a_lab_file_takes(tmp_path):
    """A review found the old [mpc] names refused through the registry (the run's limits came
    in under the new names beside them): a lab file, a Python mpc table and an old pickle."""
    import pickle

    import pytest

    import traction
    from traction.mpc import MPCSettings
    from traction.plant import preset
    from traction.registry import mpc_overrides
    from traction.run import limits

    with pytest.warns(DeprecationWarning):
        got = mpc_overrides(0.01, limits(preset("bench")), {"u1_max_mm_s": 20.0})
    assert got["v1_max_mm_s"] == 20.0 and "u1_max_mm_s" not in got
    with pytest.warns(DeprecationWarning):
        log = traction.simulate(controller="mpc", duration_s=0.05, mpc={"u2_max_mm_s": 3.0})
    assert len(log) == 5
    with pytest.warns(DeprecationWarning):
        s = MPCSettings(u1_max_mm_s=20.0)
        assert s.u1_max_mm_s == 20.0
    old = dict(MPCSettings().__dict__)  # a pickle's state from before the rename
    old["u1_max_mm_s"] = old.pop("v1_max_mm_s") * 0 + 21.0
    o = MPCSettings.__new__(MPCSettings)
    o.__setstate__(old)
    assert o.v1_max_mm_s == 21.0 and pickle.loads(pickle.dumps(s)).v1_max_mm_s == 20.0


def test_the_pacer_runs_at_the_plants_period_by_default_and_says_when_not():
    """A review found RealtimeSettings' default rate (1 kHz) against the default period (10 ms):
    a run paced by default ran 10x real time, silently. The default is the period's now, and
    another rate (a replay faster than real time) is an event and a warning."""
    from traction.contracts import PERIOD_S
    from traction.run import RigSpec, assemble
    from traction.run.realtime import Pacer, RealtimeSettings

    assert RealtimeSettings().rate_hz == 1.0 / PERIOD_S
    rig = assemble(RigSpec(controller="pid", duration_s=0.05))
    with rig.plant:
        log = rig.run(pacer=Pacer(RealtimeSettings(rate_hz=1000.0, clock="sim")))
    (ev,) = log.events_of("pacer_rate")
    assert "10x real time" in ev.message
    rig = assemble(RigSpec(controller="pid", duration_s=0.05))
    with rig.plant:
        log = rig.run(pacer=Pacer(RealtimeSettings(clock="sim")))
    assert not log.events_of("pacer_rate")
