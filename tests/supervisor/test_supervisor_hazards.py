"""The hazards of the second safety pass (issue 15): each detected, each reaction within limits.

Unit cases feed the supervisor measurement streams built from the physics they check (a device
reports the command it executes; the cable stretches with F_d); closed-loop cases run the
simulated bench and judge the *true* forces.
"""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.supervisor.test_supervisor import HOLD, S, T, est, kinds, meas, run
from traction.contracts import Command, Measurement
from traction.estimation.paper import Estimate
from traction.supervisor import NOT_ADMITTED, SupervisorSettings
from traction.supervisor import make_supervisor as Supervisor  # the product's engine


def live(t, **kw):
    """A measurement as a working device sends it: the gauge and each camera frame read a
    little differently every time (a stuck gauge or a frozen camera reads the same)."""
    k, fid = round(t / T), math.floor(t * 30)
    kw.setdefault("Fd_N", 1.0)
    kw.setdefault("ts_mm", 0.3)
    kw["Fd_N"] += 1e-4 * ((7 * k) % 5 - 2)
    kw["ts_mm"] += 1e-4 * ((3 * fid) % 5 - 2)
    return meas(t, **kw)


def stream(n, t0=0.0, **kw):
    return [(live(t0 + k * T, **kw), est(t0 + k * T)) for k in range(n)]


def admitted_run(sup, steps, cmd=HOLD):
    """As the loop does: a measurement the supervisor refuses never reaches the controller."""
    out = []
    for m, e in steps:
        u1, u2 = sup.u_prev
        m = dataclasses.replace(m, u1_applied_mm_s=u1, u2_applied_mm_s=u2)
        raw = cmd if sup.admit(m) else NOT_ADMITTED
        out.append(sup.step(m.time_s, m, e, raw))
    return out


# ------------------------------------------------------------------ clocks and sequences
def test_a_device_whose_clock_goes_back_has_restarted_and_the_run_stops():
    sup = Supervisor(S, T)
    admitted_run(sup, stream(50))
    # the device restarts: time and sequence from zero again
    admitted_run(sup, [(meas(k * T), est(k * T)) for k in range(20)], Command(1.0, 0.0))
    assert {"time_backwards", "sequence_restart"} <= set(sup.active)
    assert sup.mode == "stop" and sup.u_prev == (0.0, 0.0)


def test_one_frame_with_an_absurd_time_is_refused_held_and_the_run_resumes():
    sup = Supervisor(S, T)
    admitted_run(sup, stream(50))
    bad = meas(50 * T)
    bad = dataclasses.replace(bad, time_s=(2**64 - 1) * 1e-6)
    assert not sup.admit(bad)
    assert "time_jump" in sup.active
    out = admitted_run(sup, stream(100, t0=51 * T), Command(1.0, 0.0))
    assert "time_jump" not in sup.active and sup.mode == "normal"  # not latched
    assert out[-1].u1_mm_s == pytest.approx(1.0)
    assert "time_jump" in [e.kind for e in sup.pop_events()]


def test_a_host_stall_is_a_gap_not_a_fault_once_the_new_clock_is_consistent():
    sup = Supervisor(S, T)
    admitted_run(sup, stream(50))
    admitted_run(sup, stream(60, t0=3.0))  # 2.5 s of nothing, then frames every period
    assert "time_jump" not in sup.active and sup.mode == "normal"


def test_a_non_finite_device_time_is_refused():
    sup = Supervisor(S, T)
    admitted_run(sup, stream(5))
    assert not sup.admit(dataclasses.replace(meas(5 * T), time_s=math.nan))


# ------------------------------------------------------------------ who drives the drivers
def test_drivers_executing_a_command_this_host_never_sent_stop_the_run():
    sup = Supervisor(S, T)
    run(sup, stream(20), Command(0.3, 0.0))
    injected = meas(20 * T, u1_applied_mm_s=25.0, u2_applied_mm_s=5.0)
    sup.step(injected.time_s, injected, est(20 * T), Command(0.3, 0.0))
    assert "command_mismatch" in kinds(sup) and sup.mode == "stop"


def test_a_device_lagging_one_command_behind_is_no_mismatch():
    sup = Supervisor(S, T)
    sent = []
    for k in range(40):
        applied = sent[-2] if len(sent) >= 2 else (0.0, 0.0)  # the device two frames behind
        m = live(k * T, u1_applied_mm_s=applied[0], u2_applied_mm_s=applied[1])
        c = sup.step(m.time_s, m, est(k * T), Command(0.1 * k, 0.0))
        sent.append((c.u1_mm_s, c.u2_mm_s))
    assert "command_mismatch" not in sup.active and sup.mode == "normal"


# ------------------------------------------------------------------ travel ends, reactions
def test_a_driver_at_its_travel_end_stops_the_run():
    sup = Supervisor(S, T)
    run(sup, stream(5, dl_mm=S.dl_max_mm - 0.5))
    assert sup.mode == "normal"
    run(sup, stream(5, t0=5 * T, dl_mm=S.dl_max_mm - 0.01))
    assert "travel_end" in sup.active and sup.mode == "stop"


def test_reactions_obey_the_drivers_speed_limits_and_travel_ends():
    slow = SupervisorSettings(v1_max_mm_s=0.5, v2_max_mm_s=0.2)
    sup = Supervisor(slow, T)
    out = run(sup, [(meas(k * T), est(k * T, Fg_N=2.0)) for k in range(20)], Command(3, 3))
    assert sup.mode == "release" and max(abs(c.u2_mm_s) for c in out) <= 0.2 + 1e-12
    sup = Supervisor(slow, T)
    out = run(sup, [(meas(k * T), est(k * T, Fp_N=4.0)) for k in range(20)], Command(3, 3))
    assert sup.mode == "backoff" and max(abs(c.u1_mm_s) for c in out) <= 0.5 + 1e-12
    # a release at the upper driver's lower end does not drive it further out
    sup = Supervisor(S, T)
    sup.u_prev = (0.0, -S.release_mm_s)
    m = meas(0.0, du_mm=S.du_min_mm + 0.005, u2_applied_mm_s=-S.release_mm_s)
    c = sup.step(0.0, m, est(0.0, Fg_N=2.0), HOLD)
    assert -S.release_mm_s < c.u2_mm_s <= 0.0 and {"travel_guard", "travel_end"} & set(kinds(sup))


# ------------------------------------------------------------------ sensors against each other
def test_a_camera_repeating_one_frame_with_fresh_capture_times_is_frozen():
    sup = Supervisor(S, T)
    steps = []
    for k in range(60):
        m = meas(k * T)
        if k >= 20:  # id and content of frame 0, capture time still advancing
            m = dataclasses.replace(m, cam_frame_id=0, ts_mm=0.3)
        steps.append((m, est(k * T)))
    run(sup, steps)
    assert "camera_frozen" in sup.active and sup.mode == "hold"


def cable_stream(n, ts_drift_mm_s=0.0, Fd=1.0, du=1.0, c=0.025, t0=0.0):
    """A held grasp: the cable obeys d_u - t_s = c0 + c F_d; the camera reads t_s + drift."""
    out = []
    for k in range(n):
        t = t0 + k * T
        fid = math.floor(t * 30)
        cam_t = fid / 30
        ts = du - 0.2 - c * Fd + ts_drift_mm_s * cam_t + 1e-4 * ((3 * fid) % 5 - 2)
        out.append(
            (
                meas(t, Fd_N=Fd, du_mm=du, ts_mm=ts, cam_frame_id=fid, cam_time_s=cam_t),
                est(t, Fd_N=Fd, ts_mm=ts),
            )
        )
    return out


def test_the_cable_relation_holds_on_a_healthy_grasp_and_breaks_when_the_camera_drifts():
    healthy = Supervisor(S, T)
    run(healthy, cable_stream(400))
    assert "sensor_inconsistent" not in healthy.active and healthy.mode == "normal"
    drifting = Supervisor(S, T)
    run(drifting, cable_stream(400, ts_drift_mm_s=0.1))
    ev = [e for e in drifting.pop_events() if e.kind == "sensor_inconsistent"]
    assert ev and ev[0].time_s < 1.5 and drifting.mode == "stop"


def test_the_cable_check_waits_while_the_jaws_are_open():
    sup = Supervisor(S, T)
    run(sup, cable_stream(400, ts_drift_mm_s=0.1, Fd=0.05))  # F_d below cable_arm_N
    assert "sensor_inconsistent" not in sup.active


def pull_stream(v_mm_s, Fp_of_x, n=150, pulls=True):
    sup = Supervisor(S, T)
    for k in range(n):
        t = k * T
        x = v_mm_s * t
        m = live(t, dl_mm=x - 0.3, u1_applied_mm_s=sup.u_prev[0], u2_applied_mm_s=sup.u_prev[1])
        sup.step(t, m, est(t, Fp_N=Fp_of_x(x)), HOLD, pulls_tissue=pulls)
    return sup


def test_a_pull_that_meets_no_force_is_a_lost_grasp():
    assert pull_stream(5.0, lambda x: 0.0).mode == "stop"  # slipped before the pull built up
    # a soft tissue resists: 0.08 N/mm gives 0.24 N over the same 3 mm
    assert pull_stream(3.5, lambda x: 0.08 * x).mode == "normal"
    # moving a cut-off piece out is a pull without force, and expected
    assert pull_stream(5.0, lambda x: 0.0, pulls=False).mode == "normal"


# ------------------------------------------------------------------ bounds, not triggers
def closed_loop(scenario, controller="pid+paper", short=True):
    from traction.studies import faults

    (spec,) = faults.specs(controller, None, [scenario], short=short)
    return faults.execute(spec)["scenario_row"]


@pytest.mark.parametrize("scenario", ["controller_max_speed", "gauge_nan_5pct"])
def test_true_forces_stay_within_two_percent_of_the_limits(scenario):
    """A controller at full speed (caught at +22/+31 % before the filter) and a controller
    winding up while the supervisor holds (+8 %): the true forces stay within 2 %."""
    row = closed_loop(scenario)
    assert row["detected"], row
    assert row["Fg_peak_N"] <= 1.02 * row["Fg_max_N"], row
    assert row["Fp_peak_N"] <= 1.02 * row["Fp_max_N"], row
    assert row["safe_end"], row


def test_frames_repeating_one_absurd_stamp_are_never_taken_as_a_new_clock():
    sup = Supervisor(S, T)
    admitted_run(sup, stream(50))
    bogus = [dataclasses.replace(m, time_s=(2**64 - 1) * 1e-6) for m, _ in stream(10, t0=0.5)]
    assert not any(sup.admit(m) for m in bogus)
    assert sup.admit(meas(0.6))  # the real clock, where it was


# ------------------------------------------------------------------ found in review
def test_a_device_reporting_its_commands_late_is_no_mismatch_at_1_khz():
    sup = Supervisor(S, 0.001)
    sent = [(0.0, 0.0)]
    for k in range(300):  # the device reports what it executes 16 periods (16 ms) late
        a = sent[max(0, len(sent) - 17)]
        m = live(k * 0.001, u1_applied_mm_s=a[0], u2_applied_mm_s=a[1], Fd_N=1.0 + 1e-4 * (k % 7))
        c = sup.step(m.time_s, m, est(k * 0.001), Command(0.01 * k, 0.0))
        sent.append((c.u1_mm_s, c.u2_mm_s))
    assert "command_mismatch" not in sup.active and sup.mode == "normal"


@pytest.mark.parametrize("v", [5.0, 25.0])
def test_the_travel_guard_stops_a_fast_driver_before_its_end(v):
    """Ideal drivers from 10 mm before the end at full speed: the guard decelerates in
    time (it looks the stopping distance ahead), so the end is never reached."""
    s = SupervisorSettings(stop_lag_s=0.0)
    sup = Supervisor(s, T)
    x, peak = s.dl_max_mm - 10.0, -math.inf
    for k in range(300):
        m = live(k * T, dl_mm=x, u1_applied_mm_s=sup.u_prev[0], u2_applied_mm_s=sup.u_prev[1])
        # no tissue load to expect (else a pull meeting no force is a lost grasp)
        e = est(k * T, Fp_N=0.0, Fg_N=0.0)
        c = sup.step(m.time_s, m, e, Command(v, 0.0), pulls_tissue=False)
        x += c.u1_mm_s * T
        peak = max(peak, x)
    assert peak < s.dl_max_mm - s.travel_margin_mm
    assert sup.mode != "stop"


def test_the_mpc_lag_model_decays_while_the_supervisor_holds_without_calling_it():
    from traction.plant import preset
    from traction.reference import step
    from traction.registry import make_controller

    s = preset("bench_ideal")
    mpc = make_controller("mpc", s.forceps, s.period_s)
    mpc.reset()
    ref = step("Fp", 1.0, at_s=0.05, duration_s=1.0)
    for k in range(3):
        c = mpc(k * T, est(k * T, Fp_N=0.0), ref)
        mpc.command_sent(c, False)
    for _ in range(200):  # held: the MPC is not called, zero is sent
        mpc.command_sent(HOLD, True)
    assert np.allclose(mpc.v_hat, 0.0, atol=1e-6) and np.allclose(mpc.u_prev, 0.0)


def test_a_reaction_on_an_overridden_period_takes_back_only_that_periods_integration():
    from traction.plant import preset
    from traction.reference import step
    from traction.registry import make_controller

    s = preset("bench_ideal")
    pid = make_controller("pid", s.forceps, s.period_s)
    ref = step("Fp", 1.0, at_s=0.05, duration_s=1.0)
    c = pid(0.0, est(0.0, Fp_N=0.0), ref)
    pid.command_sent(c, False)
    kept = pid.pid2.integral
    pid.command_sent(HOLD, True)  # a held period the PID was not called in
    assert pid.pid2.integral == kept


REALS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(10**400), max_value=10**400),
    st.none(),
    st.text(max_size=3),
    st.complex_numbers(),
    st.booleans(),
)


FIELDS = [("measurement", f.name) for f in dataclasses.fields(Measurement)] + [
    ("estimate", f.name) for f in dataclasses.fields(Estimate)
]


@settings(max_examples=600, deadline=None)
@given(where=st.sampled_from(FIELDS), value=REALS)
def test_no_field_of_any_type_makes_the_supervisor_raise(where, value):
    """Any field of the measurement or of the estimate, set to anything."""
    (which, field) = where
    sup = Supervisor(S, T)
    admitted_run(sup, stream(20))
    m, e = live(20 * T), est(20 * T)
    if which == "measurement":
        m = dataclasses.replace(m, **{field: value})
    else:
        e = dataclasses.replace(e, **{field: value})
    ok = sup.admit(m)
    c = sup.step(20 * T, m, e, Command(1.0, 0.0) if ok else NOT_ADMITTED)
    assert math.isfinite(c.u1_mm_s) and math.isfinite(c.u2_mm_s)


@pytest.mark.parametrize(
    "kw",
    [
        {"dl_min_mm": 50.0},
        {"du_max_mm": -6.0},
        {"Fs_min_N": 9.0},
        {"camera_frozen_frames": 2.5},
        {"overrun_latch": True},
    ],
)
def test_contradictory_or_mistyped_supervisor_settings_are_refused(kw):
    from traction.settings import SettingsError

    with pytest.raises(SettingsError):
        SupervisorSettings(**kw)
