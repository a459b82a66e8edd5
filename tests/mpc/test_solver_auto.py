"""``MPCSettings.solver = "auto"`` (the default): the generated C step, built once into the
build cache, where a C compiler is; osqp where none is, said once; faults injected into
either solver are seen by the supervisor."""

import shutil

import numpy as np
import pytest

from traction.mpc import MPC, MPCSettings
from traction.mpc.codegen import CodegenError
from traction.run import RigSpec, assemble
from traction.studies.fault_injection import FaultyController

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


@pytest.fixture
def auto(monkeypatch, cache):
    """The default's own behaviour: the suite's osqp pin lifted, a cache of the test's."""
    monkeypatch.delenv("TRACTION_MPC_SOLVER", raising=False)
    monkeypatch.setenv("TRACTION_CACHE", str(cache))
    return cache


def test_auto_builds_the_generated_step_once_and_reuses_it(auto):
    spec = RigSpec("bench", "mpc", duration_s=2.0, seed=1)
    first = assemble(spec)
    assert first.controller.solver == "generated"
    assert first.controller.describe()["solver"] == "generated"
    builds = sorted(p.name for p in auto.iterdir() if p.name.startswith("mpc-"))
    assert len(builds) == 1
    lib = next(auto.glob("mpc-*/libtraction_mpc.so"))
    stamp = lib.stat().st_mtime_ns
    second = assemble(spec)
    assert second.controller.solver == "generated"
    assert lib.stat().st_mtime_ns == stamp  # loaded, not rebuilt
    assert not list(auto.glob(".building-*"))  # no half-built folder left behind


def test_auto_and_osqp_track_the_same_in_closed_loop(auto, monkeypatch):
    """Two solvers of different families (ADMM in Python, the dual active set in C) in the
    loop: the same commands to their shared tolerance until a quantised sensor level flips,
    and the same tracking over a run."""
    logs = {}
    for pin in ("osqp", None):
        if pin:
            monkeypatch.setenv("TRACTION_MPC_SOLVER", pin)
        else:
            monkeypatch.delenv("TRACTION_MPC_SOLVER")
        rig = assemble(RigSpec("bench", "mpc", duration_s=8.0, seed=2))
        assert rig.controller.solver == (pin or "generated")
        logs[pin or "auto"] = rig.run()
    a, b = logs["osqp"], logs["auto"]
    early = a["t_s"] < 1.0
    np.testing.assert_allclose(b["u1_mm_s"][early], a["u1_mm_s"][early], atol=1e-4)
    for col in ("Fg", "Fp"):
        err = {
            k: np.sqrt(np.mean((v[f"{col}_true_N"] - v[f"{col}_target_N"]) ** 2))
            for k, v in logs.items()
        }
        assert err["auto"] == pytest.approx(err["osqp"], rel=0.05, abs=2e-3), (col, err)


def test_no_compiler_auto_runs_osqp_and_generated_is_a_clear_error(auto, monkeypatch, tmp_path):
    monkeypatch.setenv("TRACTION_CACHE", str(tmp_path))  # nothing built here yet
    monkeypatch.setenv("CC", "no-such-compiler-here")
    mpc = MPC(assemble(RigSpec("bench", "pid", duration_s=1.0)).model, MPCSettings())
    assert mpc.solver == "osqp"
    with pytest.raises(CodegenError, match="no C compiler"):
        MPC(mpc.params, MPCSettings(solver="generated"))
    monkeypatch.setenv("TRACTION_MPC_SOLVER", "gpu")
    with pytest.raises(ValueError, match="TRACTION_MPC_SOLVER = 'gpu'"):
        MPC(mpc.params, MPCSettings())


def test_a_solver_failure_burst_on_the_generated_step_falls_back_and_recovers(auto):
    rig = assemble(RigSpec("bench", "mpc", duration_s=4.0, seed=1))
    assert rig.controller.solver == "generated"
    rig.controller = FaultyController(rig.controller, "solver_failure_burst", 2.0)
    log = rig.run()
    kinds = [(e.kind, e.time_s) for e in log.events if e.source in ("mpc", "supervisor")]
    falls = [t for k, t in kinds if k == "controller_fallback"]
    assert falls and 2.0 <= falls[0] < 2.05
    assert any(k == "mpc_recovered" and t >= 2.5 for k, t in kinds)


def test_the_cli_solver_generated_without_a_folder_uses_the_cache(auto, tmp_path, monkeypatch):
    import json

    from traction.cli import main

    monkeypatch.chdir(tmp_path)  # no build/mpc here (the flag's old default, used if it is)
    out = tmp_path / "run"
    argv = ["simulate", "--controller", "mpc", "--solver", "generated", "--duration", "0.5"]
    assert main([*argv, "--no-figure", "--out", str(out)]) == 0
    ctrl = json.loads((out / "meta.json").read_text())["controller"]
    assert ctrl["solver"] == "generated" and ctrl["settings"]["generated_dir"] == ""
