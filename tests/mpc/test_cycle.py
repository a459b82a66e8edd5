"""The generated step's C cycle (``traction_mpc_cycle``: the reference's preview, the
governor and the first move's check around the step) against its Python reference, the MPC's
solve paths in ``traction.mpc.controller``: closed loops with the same commands bit for bit,
the same statuses and events, through the grasp mode's held F_p, targets beyond the limits,
a solver failure burst and its recovery; and the preview against numpy.interp itself."""

import shutil

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from traction.control.modes import ModeSchedule
from traction.mpc import MPC
from traction.reference import PiecewiseLinear
from traction.run import RigSpec, assemble
from traction.run.loop import run_closed_loop
from traction.studies.fault_injection import FaultyController

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")

COLUMNS = ("u1_mm_s", "u2_mm_s", "u1_ctrl_mm_s", "u2_ctrl_mm_s", "ctrl_status", "Fg_est_N")


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


def _run(monkeypatch, cache, cycle: bool, *, reference, schedule=None, fault=None, seconds=6.0):
    monkeypatch.setenv("TRACTION_CACHE", str(cache))
    with monkeypatch.context() as m:
        if not cycle:
            m.setattr(MPC, "_cycle_buffer", lambda self, ref: None)
        spec = RigSpec(
            "bench",
            "mpc",
            reference=reference,
            duration_s=seconds,
            seed=4,
            schedule=schedule,
            mpc={"solver": "generated", "prediction_dt_s": 0.05},
        )
        rig = assemble(spec)
        assert rig.controller.solver == "generated"
        ctrl = rig.controller if fault is None else FaultyController(rig.controller, fault, 2.0)
        log = run_closed_loop(
            rig.plant,
            rig.estimator,
            ctrl,
            rig.reference,
            seconds,
            seed=4,
            supervisor=rig.supervisor,
        )
        calls = getattr(rig.controller, "_cyc_ref", None) is not None
    return log, calls


def _same(a, b):
    for c in COLUMNS:
        assert np.array_equal(a[c], b[c], equal_nan=True), c
    assert [(e.time_s, e.kind, e.message) for e in a.events] == [
        (e.time_s, e.kind, e.message) for e in b.events
    ]


@pytest.mark.parametrize(
    "case",
    ["traction", "beyond_limits", "grasp_then_pull"],
)
def test_the_c_cycle_sends_the_python_paths_commands_bit_for_bit(monkeypatch, cache, case):
    from traction.reference import traction_profile

    ref, schedule = traction_profile(), None
    if case == "beyond_limits":  # F_g* above F_g_max and F_p* above F_p_max: governed
        ref = PiecewiseLinear((0.0, 1.0, 3.0, 6.0), (0.0, 1.5, 1.5, 1.5), (0.0, 0.0, 4.0, 4.0))
    if case == "grasp_then_pull":
        schedule = ModeSchedule([(0.0, "grasp"), (2.5, "joint")])
    c, used = _run(monkeypatch, cache, True, reference=ref, schedule=schedule)
    p, unused = _run(monkeypatch, cache, False, reference=ref, schedule=schedule)
    assert used and not unused  # the C cycle ran, and then the Python path alone
    _same(c, p)
    assert np.abs(c["u1_mm_s"]).max() > 0.1  # a pull, not a still run
    if case == "beyond_limits":
        assert "reference_limited" in {e.kind for e in c.events}


def test_a_solver_failure_burst_falls_back_and_recovers_the_same(monkeypatch, cache):
    from traction.reference import traction_profile

    c, _ = _run(
        monkeypatch, cache, True, reference=traction_profile(), fault="solver_failure_burst"
    )
    p, _ = _run(
        monkeypatch, cache, False, reference=traction_profile(), fault="solver_failure_burst"
    )
    _same(c, p)
    kinds = {e.kind for e in c.events}
    assert {"mpc_fallback", "mpc_recovered"} <= kinds


@pytest.fixture(scope="module")
def generated_mpc(cache):
    with pytest.MonkeyPatch.context() as m:
        m.setenv("TRACTION_CACHE", str(cache))
        spec = RigSpec(
            "bench", "mpc", duration_s=1.0, mpc={"solver": "generated", "prediction_dt_s": 0.05}
        )
        mpc = assemble(spec).controller
    while not isinstance(mpc, MPC):
        mpc = mpc.inner
    return mpc


@settings(max_examples=40, deadline=None)
@given(
    knots=st.lists(
        st.tuples(st.floats(-1e3, 1e3), st.floats(-5, 5), st.floats(-5, 5)),
        min_size=1,
        max_size=8,
        unique_by=lambda k: k[0],
    ),
    t=st.floats(-2e3, 2e3),
)
def test_the_c_preview_is_numpy_interp(generated_mpc, knots, t):
    """The C cycle's preview against numpy.interp on the same grid, bit for bit (the
    governor's upper limits off; its F_g >= 0 kept)."""
    knots = sorted(knots)
    ref = PiecewiseLinear(*map(tuple, zip(*knots, strict=True)))
    mpc = generated_mpc
    at = mpc._cycle_buffer(ref)
    mpc._cyc[3] = mpc._cyc[4] = np.inf
    mpc._cyc[0] = t
    mpc._gen.cycle(at)
    got = mpc._gen.inp[mpc._gen.slices["refs"]].reshape(-1, 2)
    grid = t + 0.05 * np.arange(1, mpc.settings.horizon + 1)
    want = np.column_stack(
        [np.interp(grid, ref.times_s, ref.Fg_N), np.interp(grid, ref.times_s, ref.Fp_N)]
    )
    want[:, 0] = np.maximum(want[:, 0], 0.0)
    assert np.array_equal(got, want)
    assert mpc._cyc[11] == float(
        bool((want != np.column_stack([np.interp(grid, ref.times_s, ref.Fg_N), want[:, 1]])).any())
    )
