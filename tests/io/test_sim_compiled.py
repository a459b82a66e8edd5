"""The compiled plant engine against the Python reference, on recorded and random commands.

The tolerance, stated: every truth quantity and every measurement within 1e-9 (N, mm, mm/s)
of the reference's at every period, and the same events at the same times. The commands are
replayed open loop: in a closed loop a 1e-14 difference is amplified by the controller (a
quantised gauge flips a level, an MPC's iterative solve lands elsewhere), so closed-loop logs
are compared only for the PID, whose loop adds no such amplification over a run this short.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from traction import buildcache
from traction.plant import Command, SimulatedPlant, preset
from traction.plant.sim import compiled as sim_compiled
from traction.plant.sim.bridge import BridgePlant
from traction.run import RigSpec, assemble
from traction.settings import override


def _unavailable() -> str | None:
    """Why the compiled engine cannot run here (no C compiler), or None. A compiler that
    fails to build it is no reason to skip: ``tests/test_builds.py`` fails then (issue 32: a
    ``#error`` in plant_step.c left the suite green)."""
    if shutil.which(os.environ.get("CC", "cc").split()[0]) is None:
        return "no C compiler: the plant runs its Python engine (install gcc)"
    return None


pytestmark = pytest.mark.skipif(_unavailable() is not None, reason=str(_unavailable()))

TOL = 1e-9
TRUTH = ("Fg_N", "Fp_N", "Fd_N", "Fs_N", "ts_mm", "dp_mm", "dl_mm", "du_mm", "vl_mm_s", "vu_mm_s")
MEAS = ("Fd_N", "ts_mm", "dl_mm", "du_mm", "Fg_ref_N", "Fp_ref_N", "camera_age_s")

ALL_ON = {
    "departures": {
        "sheath_friction": True,
        "spring_hysteresis": True,
        "backlash": True,
        "calibration_error": True,
        "forceps_mismatch": True,
        "scissors_grasp": True,
    }
}


def replay(settings, commands, engine: str, seed: int = 5, cuts=()):
    """(per-period truth and measurement arrays, events, plant) with ``commands`` sent; with
    ``cuts`` (the periods before which a cut begins) on the resection's bridge."""
    if cuts:
        plant = BridgePlant(settings, seed=seed)
        plant.engine_requested = engine
        plant.reset()
    else:
        plant = SimulatedPlant(settings, seed=seed, engine=engine)
    assert plant.engine == engine
    truth, meas = [], []
    for k, (u1, u2) in enumerate(commands):
        if k in cuts:
            plant.begin_cut()
        plant.write(Command(u1, u2))
        tr, m = plant.truth(), plant.read()
        truth.append([getattr(tr, k) for k in TRUTH] + [tr.contact, tr.tissue_state])
        meas.append([getattr(m, k) for k in MEAS] + [m.cam_frame_id, m.flags, m.seq])
    events = [(e.kind, round(e.time_s, 9)) for e in plant.pop_events()]
    return truth, meas, events, plant


def assert_same(settings, commands, seed: int = 5, cuts=()) -> SimulatedPlant:
    ta, ma, ea, _ = replay(settings, commands, "python", seed, cuts)
    tb, mb, eb, plant = replay(settings, commands, "compiled", seed, cuts)
    assert eb == ea
    n = len(TRUTH)
    for k, (a, b) in enumerate(zip(ta, tb, strict=True)):
        np.testing.assert_allclose(b[:n], a[:n], atol=TOL, rtol=0, err_msg=f"truth, period {k}")
        assert b[n:] == a[n:], f"contact/tissue state, period {k}"
    m = len(MEAS)
    for k, (a, b) in enumerate(zip(ma, mb, strict=True)):
        np.testing.assert_allclose(b[:m], a[:m], atol=TOL, rtol=0, err_msg=f"reading, period {k}")
        assert b[m:] == a[m:], f"frame id / flags / seq, period {k}"
    return plant


def recorded_commands(plant: str | object, controller: str, seconds: float):
    """The commands a closed-loop run sent (its log's ``u1_mm_s``, ``u2_mm_s``)."""
    log = assemble(RigSpec(plant, controller, seed=2, duration_s=seconds)).run()
    return list(zip(log["u1_mm_s"], log["u2_mm_s"], strict=True))


@pytest.mark.parametrize(
    "plant, controller, seconds",
    [
        ("bench", "mpc", 8.0),  # a recorded MPC run, the contact event within it
        ("chicken", "pid", 25.0),  # the whole traction profile: the tissue's events
        ("beef", "pid", 12.0),  # strain stiffening and relaxation
        (override(preset("bench"), ALL_ON), "pid", 12.0),  # every departure at once
    ],
    ids=["bench-mpc", "chicken-pid", "beef-pid", "bench-all-departures"],
)
@pytest.mark.usefixtures("generated_mpc")  # the MPC only records the commands
def test_compiled_engine_replays_recorded_runs_as_the_reference(plant, controller, seconds):
    settings = preset(plant) if isinstance(plant, str) else plant
    commands = recorded_commands(plant, controller, seconds)
    assert_same(settings, commands)


@pytest.mark.parametrize("tissue, strategy", [("chicken", "pid-decoupled"), ("beef", "mpc")])
@pytest.mark.usefixtures("generated_mpc")  # the MPC only records the commands
def test_the_bridge_replays_a_recorded_resection_as_the_reference(tissue, strategy):
    """The resection's bridge (contact, hold, cuts thinning it, the scissors' push, its
    weakening, the cut-off) in C: a recorded closed-loop resection's commands and cuts."""
    rig = assemble(RigSpec(tissue, strategy, resection=strategy, seed=3))
    log = rig.run()
    T = rig.plant.period_s
    cuts = {round(e.time_s / T) for e in log.events if e.kind == "cut_start"}
    assert len(cuts) >= 2
    commands = list(zip(log["u1_mm_s"], log["u2_mm_s"], strict=True))
    plant = assert_same(rig.settings, commands, seed=3, cuts=cuts)
    kinds = [e for e, _ in replay(rig.settings, commands, "compiled", 3, cuts)[2]]
    assert {"held", "cut_start", "cut_end"} <= set(kinds)
    assert plant.stats["python_periods"] < len(commands) / 20


def test_the_bridge_weakened_by_cuts_splits_as_the_reference():
    """The split limit of a bridge thinned by cuts (its per-seed strength times w to a
    power) in C: a grasp, two cuts and a pull past it, with the same split at the same time."""
    s = override(
        preset("chicken"),
        {"tissue": {"split_Fp_N": 0.3, "slip_F0_N": 50.0, "slip_mu": 5.0, "break_Fg_N": math.inf}},
    )
    cmds = [(-3.0, 2.0)] * 150 + [(3.0, 3.0)] * 400 + [(-3.0, -3.0)] * 200
    plant = assert_same(s, cmds, seed=1, cuts={200, 400})
    kinds = [k for k, _ in replay(s, cmds, "compiled", 1, {200, 400})[2]]
    assert "split" in kinds and kinds.count("cut_start") == 2
    assert plant.stats["python_periods"] < len(cmds) / 20


def test_a_compiled_plant_copies_and_pickles():
    import copy
    import pickle

    p = SimulatedPlant("chicken", seed=2, engine="compiled")
    for _ in range(30):
        p.write(Command(-2.0, 2.0))
    for clone in (copy.deepcopy, lambda x: pickle.loads(pickle.dumps(x))):
        q = clone(p)
        assert q.engine == "compiled" and q._compiled is not p._compiled
        for plant in (p, q):
            plant.write(Command(-2.0, 2.0))
        assert q.truth() == p.truth()
        p = q


def test_a_damaged_cached_library_is_rebuilt_not_loaded(tmp_path):
    """A truncated library would kill the process that loads it: its SHA-256 is checked
    first and it is built again; one without the step's symbols is a one-line error. (Each
    in a fresh process: a library damaged under a process that has it loaded is that
    process's loss, whatever the check.)"""
    import os
    import subprocess
    import sys

    env = {**os.environ, "TRACTION_CACHE": str(tmp_path)}
    code = (
        "from traction.plant import SimulatedPlant\n"
        "from traction.plant.sim.compiled import EngineUnavailable\n"
        "try:\n"
        "    print(SimulatedPlant('bench', engine='compiled').engine)\n"
        "except EngineUnavailable as exc:\n"
        "    print('unavailable:', exc)\n"
    )

    def engine() -> str:
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
        assert out.returncode == 0, out.stderr[-2000:]
        return out.stdout.strip()

    assert engine() == "compiled"
    lib = next(tmp_path.glob("plant-*/libtraction_plant.so"))
    good = lib.read_bytes()
    lib.write_bytes(good[:3000])
    assert engine() == "compiled"
    assert len(lib.read_bytes()) == len(good)  # built again, whole
    (tmp_path / "other.c").write_text("int other(void) { return 0; }\n")
    subprocess.run(
        ["cc", "-shared", "-fPIC", "-o", str(lib), str(tmp_path / "other.c")], check=True
    )
    (lib.parent / (lib.name + ".sha256")).write_text(buildcache._sha256(lib))  # "intact"
    said = engine()
    assert said.startswith("unavailable:") and "traction_plant_sizes" in said


def test_events_of_a_compiled_run_are_the_references_own():
    """Travel limits, a split and a slip: each at the reference's time, the periods around
    them run by the reference, the rest in C."""
    s = override(
        preset("chicken"),
        {
            "tissue": {"split_Fp_N": 0.6, "slip_F0_N": 0.9, "slip_mu": 0.5, "break_Fg_N": math.inf},
            **ALL_ON,
        },
    )
    cmds = [(-3.0, 3.0)] * 60 + [(-6.0, 5.0)] * 500 + [(30.0, -9.0)] * 300
    plant = assert_same(s, cmds)
    kinds = {k for k, _ in replay(s, cmds, "compiled")[2]}
    assert {"split", "slip", "travel_limit", "command_clipped"} <= kinds
    assert 0 < plant.stats["python_periods"] < len(cmds) / 10  # C ran almost every period


flags = st.fixed_dictionaries(
    {
        k: st.booleans()
        for k in (
            "jaw_travel",
            "series_compliance",
            "tissue_nonlinear",
            "driver_lag",
            "sensor_imperfections",
            "sheath_friction",
            "backlash",
            "spring_hysteresis",
            "calibration_error",
            "forceps_mismatch",
        )
    }
)
moves = st.lists(
    st.tuples(
        st.floats(-30, 30, allow_nan=False),
        st.floats(-8, 8, allow_nan=False),
        st.integers(1, 40),
    ),
    min_size=1,
    max_size=6,
)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    name=st.sampled_from(["bench", "chicken", "beef", "bench_ideal"]),
    dep=flags,
    moves=moves,
    seed=st.integers(0, 2**16),
)
def test_compiled_engine_equals_the_reference_under_any_departures(name, dep, moves, seed):
    s = override(preset(name), {"departures": dep})
    cmds = [(u1, u2) for u1, u2, n in moves for _ in range(n)]
    assert_same(s, cmds, seed)


def test_closed_loop_pid_logs_agree_between_engines(monkeypatch):
    logs = {}
    for engine in ("python", "compiled"):
        monkeypatch.setenv("TRACTION_PLANT_ENGINE", engine)
        rig = assemble(RigSpec("chicken", "pid", seed=4, duration_s=6.0))
        logs[engine] = rig.run()
        assert rig.plant.describe()["engine"] == engine
    a, b = logs["python"], logs["compiled"]
    for col in ("Fg_true_N", "Fp_true_N", "Fd_N", "u1_mm_s", "u2_mm_s", "Fg_est_N"):
        np.testing.assert_allclose(b[col], a[col], atol=TOL, rtol=0, err_msg=col)


def test_engine_choice_and_its_errors(monkeypatch):
    with pytest.raises(ValueError, match="engine = 'fast'"):
        SimulatedPlant("bench", engine="fast")
    assert SimulatedPlant("bench", record_internal=True).engine == "python"
    assert BridgePlant("chicken").engine == "compiled"  # its physics is in C too

    class OwnTissue(BridgePlant):  # physics of its own: C does not know it
        def _tissue_force(self, p, v, tp):
            return 0.0, 0.0, 0.0

    assert OwnTissue("chicken").engine == "python"
    plant = OwnTissue("chicken")
    plant.engine_requested = "compiled"
    with pytest.raises(sim_compiled.EngineUnavailable, match="OwnTissue"):
        plant.reset()
    monkeypatch.setenv("TRACTION_PLANT_ENGINE", "python")
    assert SimulatedPlant("bench").engine == "python"
    assert BridgePlant("chicken").engine == "python"
    monkeypatch.setenv("TRACTION_PLANT_ENGINE", "compiled")  # "where it can", not strict
    assert OwnTissue("chicken").engine == "python"
    monkeypatch.setenv("TRACTION_PLANT_ENGINE", "gpu")
    with pytest.raises(ValueError, match="TRACTION_PLANT_ENGINE = 'gpu'"):
        SimulatedPlant("bench")


def test_no_compiler_falls_back_to_python_with_one_warning(monkeypatch, tmp_path, caplog):
    monkeypatch.setattr(sim_compiled, "_loaded", {})
    monkeypatch.setenv("TRACTION_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "no-such-compiler-here")
    with pytest.raises(sim_compiled.EngineUnavailable, match="no C compiler"):
        SimulatedPlant("bench", engine="compiled")
    with caplog.at_level("WARNING", logger="traction"):
        plants = [SimulatedPlant("bench", engine="auto") for _ in range(2)]
    assert [p.engine for p in plants] == ["python", "python"]
    assert sum("Python engine" in r.message for r in caplog.records) <= 1
    plants[0].write(Command(1.0, 0.5))  # and it runs
    assert math.isfinite(plants[0].truth().Fg_N)


def test_fault_injection_on_a_compiled_plant_is_seen_by_the_next_period():
    """scale_stiffness and force_slip change the state C reads at the next period."""
    s = preset("chicken")
    out = {}
    for engine in ("python", "compiled"):
        p = SimulatedPlant(s, seed=1, engine=engine)
        for _ in range(150):
            p.write(Command(-4.0, 3.0))
        p.scale_stiffness(2.0)
        for _ in range(50):
            p.write(Command(-4.0, 3.0))
        f1 = p.truth().Fp_N
        p.force_slip()
        p.write(Command(-4.0, 3.0))
        out[engine] = (f1, p.truth().Fp_N, p.truth().tissue_state)
    assert out["compiled"][2] == out["python"][2] == "slipped"
    np.testing.assert_allclose(out["compiled"][:2], out["python"][:2], atol=TOL, rtol=0)
    assert dataclasses.asdict(SimulatedPlant(s, engine="compiled").truth())  # well formed
