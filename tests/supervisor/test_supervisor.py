"""Each supervisor rule fires at its threshold and not below."""

import dataclasses
import math
import os
import shutil
import sys

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from tests import factories
from traction.contracts import Command, Flags, Measurement
from traction.supervisor import (
    MODE_CODES,
    SupervisorSettings,
    make_supervisor,
    sanitize_measurement,
)
from traction.supervisor import Supervisor as ReferenceSupervisor

S = SupervisorSettings()
HAVE_CC = shutil.which(os.environ.get("CC", "cc").split()[0]) is not None


def Supervisor(*args, **kw):  # noqa: N802 (the class it stands for)
    """The engine this test runs (``ENGINE``, set per test by :func:`engine`)."""
    return make_supervisor(*args, engine=ENGINE, **kw)


ENGINE = "python"


@pytest.fixture(
    autouse=True,
    params=[
        "python",
        pytest.param("compiled", marks=pytest.mark.skipif(not HAVE_CC, reason="no C compiler")),
    ],
)
def engine(request, monkeypatch):
    """Every rule at its edges in both engines (issue 32: the Python supervisor's F_g limit
    made ``>=`` passed, the edge tests reaching only the compiled engine). The engines are
    also held equal step by step in tests/supervisor/test_supervisor_compiled.py."""
    monkeypatch.setattr(sys.modules[__name__], "ENGINE", request.param)
    return request.param


T = 0.01


def meas(t, **kw):
    """A measurement of a steady grasp: the gauge at 1 N, the spring 0.3 mm in."""
    return factories.measurement(t, T, **{"Fd_N": 1.0, "ts_mm": 0.3, "du_mm": 0.3, **kw})


def est(t, **kw):
    """An estimate of that grasp (F_g 0.1 N, F_p 0.5 N) on a 0.25 N/mm tissue."""
    base = dict(Fg_N=0.1, Fp_N=0.5, Fs_N=0.75, Fd_N=1.25, dp_mm=2.0, ds_mm=1.7, ts_mm=0.3)
    base.update(kt_N_per_mm=0.25, ct_N_s_per_mm=0.005, camera_age_s=0.05, du_mm=0.3)
    return factories.estimate(t, **{**base, **kw})


HOLD = Command(0.0, 0.0)


def run(sup, steps, cmd=HOLD):
    """steps: list of (Measurement, Estimate); returns the commands sent. Each measurement
    reports the command sent before it as applied, as a device does."""
    out = []
    for m, e in steps:
        if m.u1_applied_mm_s == 0.0 and m.u2_applied_mm_s == 0.0:
            u1, u2 = sup.u_prev
            m = dataclasses.replace(m, u1_applied_mm_s=u1, u2_applied_mm_s=u2)
        out.append(sup.step(m.time_s, m, e, cmd))
    return out


def kinds(sup):
    return [e.kind for e in sup.pop_events()]


@pytest.mark.parametrize(
    "field,limit,cond",
    [("Fg_N", S.Fg_max_N, "Fg_over_limit"), ("Fp_N", S.Fp_max_N, "Fp_over_limit")],
)
def test_force_limits_fire_above_and_not_at_the_limit(field, limit, cond):
    sup = Supervisor(S, T)
    run(sup, [(meas(0.0), est(0.0, **{field: limit}))])
    assert cond not in kinds(sup) and sup.mode == "normal"
    run(sup, [(meas(0.01), est(0.01, **{field: limit + 1e-6}))])
    assert cond in kinds(sup)
    assert sup.mode == ("release" if field == "Fg_N" else "backoff")


def test_release_opens_the_jaws_and_backoff_eases_the_pull_within_the_move_limit():
    sup = Supervisor(S, T)
    out = run(sup, [(meas(k * T), est(k * T, Fg_N=2.0)) for k in range(5)], Command(3, 3))
    assert all(c.u1_mm_s == 0.0 for c in out) and out[-1].u2_mm_s == -S.release_mm_s
    sup = Supervisor(S, T)
    out = run(sup, [(meas(k * T), est(k * T, Fp_N=4.0)) for k in range(5)], Command(3, 3))
    assert out[-1].u1_mm_s == -S.backoff_mm_s and all(c.u2_mm_s == 0.0 for c in out)


def test_spring_sensing_range():
    sup = Supervisor(S, T)
    run(sup, [(meas(0.0), est(0.0, Fs_N=S.Fs_max_N))])
    assert not [k for k in kinds(sup) if k.startswith("spring")]
    run(sup, [(meas(0.01), est(0.01, Fs_N=S.Fs_max_N + 1e-6))])
    assert "spring_over_range" in kinds(sup) and sup.mode == "release"
    sup = Supervisor(S, T)
    run(sup, [(meas(0.0), est(0.0, Fs_N=S.Fs_min_N))])
    assert not [k for k in kinds(sup) if k.startswith("spring")]
    run(sup, [(meas(0.01), est(0.01, Fs_N=S.Fs_min_N - 1e-6))])
    assert "spring_under_range" in kinds(sup) and sup.mode == "hold"


def test_camera_stale_at_its_age():
    sup = Supervisor(S, T)
    run(sup, [(meas(0.0, cam_time_s=-S.camera_stale_s), est(0.0))])
    assert "camera_stale" not in kinds(sup)
    run(sup, [(meas(0.01, cam_time_s=0.01 - S.camera_stale_s - 1e-6), est(0.01))])
    assert "camera_stale" in kinds(sup) and sup.mode == "hold"


def frames(n_same, n_total=None):
    """Camera frames whose t_s repeats ``n_same`` times after a first value."""
    out = []
    for k in range(n_total or n_same + 1):
        ts = 0.3 if k >= 1 and k <= n_same else 0.3 + 0.01 * k
        t = k / 30
        out.append((meas(t, cam_frame_id=k, cam_time_s=t - 0.05, ts_mm=ts), est(t)))
    return out


def test_frozen_camera_at_n_identical_frames():
    n = S.camera_frozen_frames
    sup = Supervisor(S, T)
    run(sup, frames(n - 1))
    assert "camera_frozen" not in kinds(sup)
    sup = Supervisor(S, T)
    run(sup, frames(n))
    assert "camera_frozen" in kinds(sup)


def test_gauge_stuck_only_while_moving():
    n = S.gauge_stuck_periods
    still = [(meas(k * T, Fd_N=1.0), est(k * T)) for k in range(3 * n)]
    sup = Supervisor(S, T)
    run(sup, still)
    assert "gauge_stuck" not in kinds(sup)  # at rest a constant gauge is normal
    moving = [(meas(k * T, Fd_N=1.0, u1_applied_mm_s=1.0), est(k * T)) for k in range(n)]
    sup = Supervisor(S, T)
    run(sup, moving)
    assert "gauge_stuck" not in kinds(sup)  # n - 1 repeats
    sup = Supervisor(S, T)
    run(sup, moving + [(meas(n * T, Fd_N=1.0, u1_applied_mm_s=1.0), est(n * T))])
    assert "gauge_stuck" in kinds(sup)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**31))
def test_gauge_noise_threshold(seed):
    import numpy as np

    rng = np.random.default_rng(seed)
    for sigma, fires in ((0.5 * S.gauge_noise_N, False), (2.0 * S.gauge_noise_N, True)):
        sup = Supervisor(S, T)
        run(
            sup,
            [
                (meas(k * T, Fd_N=1.0 + sigma * rng.standard_normal()), est(k * T))
                for k in range(60)
            ],
        )
        assert ("gauge_noisy" in kinds(sup)) == fires


def test_invalid_sensor_values():
    for kw in ({"Fd_N": math.nan}, {"du_mm": math.inf}, {"dl_mm": S.dl_max_mm + 2}):
        sup = Supervisor(S, T)
        run(sup, [(meas(0.0, **kw), est(0.0))])
        assert "sensor_invalid" in kinds(sup) and sup.mode == "hold"
    sup = Supervisor(S, T)
    run(sup, [(meas(0.0, dl_mm=S.dl_max_mm + 0.5), est(0.0))])  # within the encoder margin
    assert "sensor_invalid" not in kinds(sup)


def test_saturated_gauge():
    sup = Supervisor(S, T)
    run(sup, [(meas(0.0, Fd_N=S.gauge_range_N - 1e-6), est(0.0))])
    assert "gauge_saturated" not in kinds(sup)
    run(sup, [(meas(0.01, flags=int(Flags.GAUGE_SATURATED)), est(0.01))])
    assert "gauge_saturated" in kinds(sup)


def test_controller_exceptions_hold_then_latch_a_stop():
    sup = Supervisor(S, T)
    for k in range(S.latch_after - 1):
        sup.step(k * T, meas(k * T), est(k * T), RuntimeError("bug"))
    assert sup.mode == "hold" and "controller_repeated_errors" not in kinds(sup)
    k = S.latch_after - 1
    sup.step(k * T, meas(k * T), est(k * T), RuntimeError("bug"))
    assert sup.mode == "stop"
    for j in range(k + 1, k + 200):  # latched: the controller recovering does not undo it
        sup.step(j * T, meas(j * T), est(j * T), Command(1.0, 1.0))
    assert sup.mode == "stop"


def test_garbage_and_deadline():
    sup = Supervisor(S, T)
    sup.step(0.0, meas(0.0), est(0.0), Command(math.nan, 0.0))
    assert "controller_garbage" in kinds(sup) and sup.mode == "hold"
    s = dataclasses.replace(S, deadline_s=0.001)
    sup = Supervisor(s, T)
    for k in range(s.overrun_latch - 1):
        sup.step(k * T, meas(k * T), est(k * T), Command(0, 0), compute_s=0.002)
    assert "deadline_overrun" in kinds(sup) and sup.mode == "normal"
    k = s.overrun_latch - 1
    sup.step(k * T, meas(k * T), est(k * T), Command(0, 0), compute_s=0.002)
    assert sup.mode == "hold"
    sup.step((k + 1) * T, meas((k + 1) * T), est((k + 1) * T), Command(0, 0), compute_s=0.001)
    assert "deadline_overrun" not in [e for e in kinds(sup) if not e.endswith("cleared")]


def test_grasp_lost_and_force_jump():
    sup = Supervisor(S, T)
    steps = [(meas(k * T), est(k * T, Fp_N=1.0, dp_mm=2.0 + 0.01 * k)) for k in range(20)]
    dip = [(meas(0.2 + k * T), est(0.2 + k * T, Fp_N=0.1, dp_mm=2.2)) for k in range(3)]
    back = [(meas(0.23 + k * T), est(0.23 + k * T, Fp_N=1.0, dp_mm=2.2)) for k in range(3)]
    run(sup, steps + dip + back)  # a 30 ms dip that comes back is an estimate's, not a loss
    assert "grasp_lost" not in kinds(sup) and sup.mode == "normal"
    sup = Supervisor(S, T)
    gone = [(meas(0.2 + k * T), est(0.2 + k * T, Fp_N=0.1, dp_mm=2.2)) for k in range(6)]
    run(sup, steps + gone)  # collapsed and staying collapsed for 50 ms: lost
    lost = [e for e in sup.pop_events() if e.kind == "grasp_lost"]
    assert len(lost) == 1 and sup.mode == "stop"
    assert lost[0].time_s == pytest.approx(0.25, abs=1e-9)
    sup = Supervisor(S, T, kt_N_per_mm=0.25)  # a rise the motion explains is no jump
    run(
        sup,
        [
            (meas(k * T), est(k * T, Fp_N=0.5 + 0.25 * 0.1 * k, dp_mm=2.0 + 0.1 * k))
            for k in range(30)
        ],
    )
    assert "force_jump" not in kinds(sup)
    sup = Supervisor(S, T)
    run(
        sup,
        [
            (meas(k * T), est(k * T, Fp_N=0.5 if k < 10 else 0.5 + S.jump_N + 0.01))
            for k in range(15)
        ],
    )
    assert "force_jump" in kinds(sup)


@settings(max_examples=200, deadline=None)
@given(st.floats(-100, 100), st.floats(-100, 100), st.floats(-30, 30), st.floats(-8, 8))
def test_shaped_commands_never_exceed_the_limits(u1, u2, p1, p2):
    sup = Supervisor(S, T)
    sup.u_prev = (
        max(-S.v1_max_mm_s, min(S.v1_max_mm_s, p1)),
        max(-S.v2_max_mm_s, min(S.v2_max_mm_s, p2)),
    )
    prev = sup.u_prev
    c = sup.step(0.0, meas(0.0), est(0.0), Command(u1, u2))
    assert abs(c.u1_mm_s) <= S.v1_max_mm_s + 1e-9 and abs(c.u2_mm_s) <= S.v2_max_mm_s + 1e-9
    assert abs(c.u1_mm_s - prev[0]) <= S.a1_max_mm_s2 * T + 1e-9
    assert abs(c.u2_mm_s - prev[1]) <= S.a2_max_mm_s2 * T + 1e-9
    scale = max(abs(u1) / S.v1_max_mm_s, abs(u2) / S.v2_max_mm_s, 1.0)
    target = (u1 / scale, u2 / scale)
    if all(
        abs(t - p) <= a * T
        for t, p, a in zip(target, prev, (S.a1_max_mm_s2, S.a2_max_mm_s2), strict=True)
    ):
        assert (c.u1_mm_s, c.u2_mm_s) == pytest.approx(target)  # scaled: direction kept


def test_travel_guard_stops_a_driver_before_its_end():
    sup = Supervisor(S, T)
    run(sup, [(meas(k * T, dl_mm=S.dl_max_mm - 5.0), est(k * T)) for k in range(3)], Command(5, 0))
    assert sup.u_prev == (5.0, 0.0)
    kinds(sup)
    m = meas(3 * T, dl_mm=S.dl_max_mm - 0.2, u1_applied_mm_s=5.0)
    c = sup.step(3 * T, m, est(3 * T), Command(5.0, 0.0))
    # at 5 mm/s it needs 5 (T + lag) + 5^2 / 2a = 0.23 mm to stop: it starts now
    assert c.u1_mm_s < 5.0 and "travel_guard" in kinds(sup)
    assert MODE_CODES[sup.mode] == 0


def test_a_stuck_gauge_stays_suspect_while_held_still_and_clears_when_it_reads_again():
    n = S.gauge_stuck_periods
    sup = Supervisor(S, T)

    def m(k, **kw):  # a live camera (its t_s changes), so only the gauge is at fault
        return meas(k * T, ts_mm=0.3 + 1e-4 * k, **kw)

    steps = [(m(k, Fd_N=1.0, u1_applied_mm_s=float(k > 0)), est(k * T)) for k in range(n + 1)]
    steps += [(m(n + 1 + k, Fd_N=1.0), est((n + 1 + k) * T)) for k in range(200)]
    run(sup, steps[: n + 1], Command(1.0, 0.0))  # the drivers move...
    run(sup, steps[n + 1 :])  # ... then 2 s held still with the same reading
    assert "gauge_stuck" in sup.active and sup.mode == "hold"
    k0 = n + 201
    run(sup, [(m(k0 + k, Fd_N=1.0 + 0.001 * k), est((k0 + k) * T)) for k in range(80)])
    assert "gauge_stuck" not in sup.active and sup.mode == "normal"


@pytest.mark.usefixtures("generated_mpc")  # of the supervisor, not the solver
@pytest.mark.parametrize("controller", ["pid", "mpc"])
def test_nominal_runs_trigger_no_reaction_even_at_the_edge_of_the_spring_range(controller):
    """theta = 10 deg needs F_s ~ 4.9 N for F_g = 0.2 N: the supervisor must not get in the
    way of a fault-free run (only logged conditions, e.g. move limiting)."""
    from traction.control import default_estimator
    from traction.estimation import make_estimator
    from traction.plant import SimulatedPlant, preset
    from traction.reference import traction_profile
    from traction.registry import make_controller
    from traction.run.loop import run_closed_loop
    from traction.settings import override

    s = override(preset("bench"), {"forceps": {"theta_deg": 10.0}})
    log = run_closed_loop(
        SimulatedPlant(s, seed=1),
        make_estimator(default_estimator(controller), s.forceps),
        make_controller(controller, s.forceps, s.period_s),
        traction_profile(),
        seed=1,
    )
    reactions = [
        e
        for e in log.events
        if e.source == "supervisor" and e.data.get("reaction") not in (None, "log")
    ]
    assert reactions == []
    assert (log["sup_mode"] == 0).all()


def test_out_of_order_camera_frames_hold_and_never_crash():
    """Issue 15, item 1: frame ids 3, 5, 4 divided by zero in the lost-frames rate."""
    from traction.estimation.paper import PaperEstimator
    from traction.model.params import ModelParams

    s, e = Supervisor(), PaperEstimator(ModelParams())
    for k, f in enumerate([3, 5, 4, 4, 6]):
        m = Measurement(0.01 * k, k, 1.0, 0.1, f, 0.01 * k, 0.0, 0.5)
        s.step(m.time_s, m, e.update(m), Command(0, 0))
    events = s.pop_events()
    assert [ev.kind for ev in events].count("camera_out_of_order") == 1
    assert "frame 4 after frame 5" in next(ev.message for ev in events if "order" in ev.kind)
    assert s.mode == "hold"


@pytest.mark.parametrize(
    "u1", [np.array([1.0, 2.0]), "5", 1j, 10**400, True, None, [1.0], float("inf")]
)
def test_any_garbage_from_the_controller_is_a_hold_not_an_exception(u1):
    """Issue 15, item 2: arrays, strings, complex and huge ints raised out of the loop."""
    sup = Supervisor(S, T)
    cmd = sup.step(0.0, meas(0.0), est(0.0), Command(u1, 0.0))
    assert "controller_garbage" in kinds(sup) and sup.mode == "hold"
    assert cmd.is_finite() and (cmd.u1_mm_s, cmd.u2_mm_s) == (0.0, 0.0)


@settings(max_examples=40, deadline=None)
@given(
    readings=st.lists(
        st.one_of(st.floats(-2, 2, allow_nan=False), st.just(math.nan)), min_size=1, max_size=140
    ),
    frame_steps=st.lists(st.sampled_from([0, 1, 1, 1, 2, 3, -1]), min_size=140, max_size=140),
)
def test_the_windows_kept_beside_the_readings_are_the_windows_recomputed(readings, frame_steps):
    """The gauge's second differences and the missing-frame fraction, kept incrementally,
    equal the same formulas over the window recomputed from scratch at every period."""
    sup = ReferenceSupervisor(S)  # (its private windows)
    fid = 0
    for k, fd in enumerate(readings):
        t = k * T
        fid = max(0, fid + frame_steps[k])
        m = meas(t, Fd_N=fd, cam_frame_id=fid, cam_time_s=t - 0.05)
        sup.admit(m)
        sup.step(t, m, est(t), HOLD)
        f = list(sup._fd)
        want = [f[i + 1] - 2 * f[i] + f[i - 1] for i in range(1, len(f) - 1)]
        assert list(sup._d2) == want
        if sup._frames_frac is not None:
            ids = {i for i, _ in sup._frames}
            span = max(ids) - min(ids) + 1
            assert sup._frames_frac == min(max(1.0 - len(ids) / span, 0.0), 1.0)


@given(
    times=st.lists(st.floats(0, 5, allow_nan=False), min_size=1, max_size=60),
    c=st.one_of(st.floats(-1, 6, allow_nan=False), st.just(math.nan)),
    ordered=st.booleans(),
)
@example(times=[0.0, 2.5769181827824765e-44], c=1.0, ordered=True)  # one distance once rounded
@example(times=[0.0, 1.0], c=0.5, ordered=True)  # a tie either side: the earlier
def test_the_nearest_period_by_bisection_is_the_scans_answer(times, c, ordered):
    """The cable check's search for the period a frame saw: the first of the nearest, as
    ``min`` with a key gives it, for ordered windows (duplicates too) and any other."""
    from collections import deque

    from traction.supervisor.core import _nearest

    if ordered:
        times = sorted(times)
    window = deque((t, float(i), 0.0) for i, t in enumerate(times))
    inorder = all(a <= b for a, b in zip(times, times[1:], strict=False))
    got = _nearest(window, c, inorder)
    assert got is min(window, key=lambda x: abs(x[0] - c))


# -- the sanitizer's whole numbers (what mutation testing found unguarded) -----------------

BIG = 2**53  # traction.supervisor.sanitize.WHOLE_MAX: a double still counts every integer


@pytest.mark.parametrize(
    "value, whole",
    [
        (np.int64(7), 7),
        (7.0, 7),
        (np.float64(-3.0), -3),
        (float(BIG), BIG),
        (BIG, BIG),
        (-BIG, -BIG),
        (BIG + 1, None),
        (-BIG - 1, None),
        (2.5, None),
        (math.inf, None),
        (math.nan, None),
        (True, None),
        ("7", None),
        (None, None),
    ],
)
def test_a_whole_field_takes_whole_numbers_of_any_type_and_only_those(value, whole):
    """seq, cam_frame_id and flags: a whole number of any numeric type is that int; anything
    else (a fraction, not finite, a bool, not a number, past 2**53) is named and neutral."""
    m, bad = sanitize_measurement(factories.measurement(seq=value))
    if whole is None:
        assert bad == ["seq"] and m.seq == 0
    else:
        assert bad == [] and m.seq == whole and type(m.seq) is int
