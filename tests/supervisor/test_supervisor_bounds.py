"""Each threshold on its side, in both engines: a quantity exactly at its limit is within it
(every rule is strict: "more than", "at least" where the docs say so). Where the limit is a
setting, the streams are made of binary fractions, so the quantity the rule judges is exactly
the limit, not a rounding of it; where it is a constant that no double holds (0.05 mm, a
nanosecond), the stream is built at the limit as the rule writes it, and pins that. One step
past it the rule acts, which shows the test can fail.

Also here: the windows' one-nanosecond allowance (an entry one span old is still in), the
step's own time against the measurement's, admit()'s copy used for its own measurement only,
and the first measurement of a fresh supervisor without a sequence number."""

import dataclasses
import math
import os
import shutil

import pytest

from tests.supervisor.test_supervisor import HOLD, T, est, meas
from tests.supervisor.test_supervisor_hazards import live
from traction.contracts import Command, Flags
from traction.supervisor import SupervisorSettings, make_supervisor

HAVE_CC = shutil.which(os.environ.get("CC", "cc").split()[0]) is not None
ENGINES = [
    "python",
    pytest.param("compiled", marks=pytest.mark.skipif(not HAVE_CC, reason="no C compiler")),
]


def kinds(sup, steps, cmd=HOLD, **kw):
    """{kind: first time} of the events over ``steps`` (time, Measurement, Estimate)."""
    out: dict[str, float] = {}
    for t, m, e in steps:
        sup.step(t, m, e, cmd, **kw)
        for ev in sup.pop_events():
            out.setdefault(ev.kind, ev.time_s)
    return out


def sup_of(engine, period=T, **kw):
    return make_supervisor(SupervisorSettings(**kw), period, engine=engine)


# -- the cable check: the residual and the gauge's change, exactly at their limits ----------


def cable(n, ts_of, Fd_of=lambda t: 1.0):
    """A held grasp, a camera frame every period captured at the period's time: d_u 1.0,
    t_s and F_d as given (binary fractions); r = d_u - t_s - c F_d with c = 0.25 mm/N."""
    out = []
    for k in range(n):
        t = k * T
        m = meas(t, Fd_N=Fd_of(t), du_mm=1.0, ts_mm=ts_of(t), cam_frame_id=k, cam_time_s=t)
        out.append((t, m, est(t)))
    return out


@pytest.mark.parametrize("engine", ENGINES)
def test_the_cable_residual_exactly_at_its_limit_is_within_it(engine):
    # r steps from 0.25 to 0.375 mm: the window's last five frames against its first five
    # moved exactly 0.125 mm
    ts = lambda t: 0.5 if t < 1.0 else 0.375  # noqa: E731
    at = kinds(sup_of(engine, cable_mm_per_N=0.25, cable_residual_mm=0.125), cable(300, ts))
    assert "sensor_inconsistent" not in at
    past = kinds(sup_of(engine, cable_mm_per_N=0.25, cable_residual_mm=0.124), cable(300, ts))
    assert "sensor_inconsistent" in past


@pytest.mark.parametrize("engine", ENGINES)
def test_a_gauge_change_exactly_cable_df_is_too_large_to_judge(engine):
    # F_d from 1.0 to 1.5 N (cable_dF_N 0.5): the window is not judged, and the camera's
    # 0.25 mm jump with it goes unjudged; 1.0 to 1.25 N is judged, and the jump is caught
    ts = lambda t: 0.5 if t < 1.0 else 0.25  # noqa: E731
    for dF, caught in ((0.5, False), (0.25, True)):
        Fd = lambda t, dF=dF: 1.0 if t < 1.0 else 1.0 + dF  # noqa: E731
        got = kinds(sup_of(engine, cable_mm_per_N=0.0, cable_dF_N=0.5), cable(150, ts, Fd))
        assert ("sensor_inconsistent" in got) == caught, dF


@pytest.mark.parametrize("engine", ENGINES)
def test_ten_frames_are_enough_to_judge(engine):
    # frames captured every 20.1 ms in a window of 0.2 s: never more than ten in it, and at
    # times ten, which is enough: the jump is caught
    steps = []
    for k in range(300):
        t = k * T
        fid = math.floor(t / 0.0201)
        ts = 0.5 if t < 2.0 else 0.25
        m = meas(t, Fd_N=1.0, du_mm=1.0, ts_mm=ts, cam_frame_id=fid, cam_time_s=fid * 0.0201)
        steps.append((t, m, est(t)))
    sup = sup_of(engine, cable_mm_per_N=0.0, cable_window_s=0.2)
    at = kinds(sup, steps)
    assert "sensor_inconsistent" in at and 2.0 < at["sensor_inconsistent"] < 2.2, at


# -- the drivers execute what was sent: the tolerance's ends, a stall longer than the window


@pytest.mark.parametrize("engine", ENGINES)
def test_an_applied_velocity_exactly_the_tolerance_off_is_what_was_sent(engine):
    # the host sent 0 (held); the device reports 0.25 mm/s either way, with a tolerance of
    # exactly 0.25 mm/s: its own; a hair more is a mismatch
    for a, bad in ((0.25, False), (-0.25, False), (0.2500001, True), (-0.2500001, True)):
        sup = sup_of(engine, command_tol_mm_s=0.25)
        steps = [(k * T, meas(k * T, u1_applied_mm_s=a, u2_applied_mm_s=-a), est(k * T))
                 for k in range(20)]  # fmt: skip
        assert ("command_mismatch" in kinds(sup, steps)) == bad, a


@pytest.mark.parametrize("engine", ENGINES)
def test_after_a_stall_longer_than_the_window_only_the_last_command_may_be_executing(engine):
    # the host sends 1 mm/s, then 3 mm/s, and its loop stalls 5 s: the device must then be
    # executing the last command sent (3), not the one before it (1)
    for applied, bad in ((1.0, True), (3.0, False)):
        sup = sup_of(engine)
        u = 0.0
        for k, w in enumerate((1.0, 3.0)):
            t = k * T
            sup.step(t, meas(t, u1_applied_mm_s=u), est(t), Command(w, 0.0))
            u = sup.u_prev[0]
        assert sup.pop_events() == [] and u == 3.0
        t = 5.0
        got = kinds(sup, [(t, meas(t, u1_applied_mm_s=applied), est(t))], Command(3.0, 0.0))
        assert ("command_mismatch" in got) == bad, applied


# -- the camera and the gauge at their limits -----------------------------------------------


@pytest.mark.parametrize("engine", ENGINES)
def test_a_camera_exactly_its_stale_age_with_no_frames_yet_is_not_degraded(engine):
    # no new frame yet (one id throughout): the camera judged by its age alone, which is
    # exactly camera_stale_s (0.25 s, a binary fraction): neither stale nor degraded
    for age, degraded in ((0.25, False), (0.2500001, True)):
        steps = [(k * T, meas(k * T, cam_frame_id=3, cam_time_s=k * T - age), est(k * T))
                 for k in range(5)]  # fmt: skip
        got = kinds(sup_of(engine, camera_stale_s=0.25), steps)
        assert ("camera_degraded" in got) == degraded, (age, got)


@pytest.mark.parametrize("engine", ENGINES)
def test_a_camera_missing_exactly_its_share_of_frames_is_not_degraded(engine):
    # frames 0 and 3 only (1 and 2 lost; no camera before): half the window's ids missing,
    # exactly the limit; 0 and 4 (three of five lost) are more
    def frames(ids):
        out = []
        for k in range(40):
            t = k * T
            fid = ids[min(k // 10, len(ids) - 1)]
            out.append((t, meas(t, cam_frame_id=fid, cam_time_s=t - 0.05), est(t)))
        return out

    assert "camera_degraded" not in kinds(sup_of(engine, camera_drop_frac=0.5), frames([-1, 0, 3]))
    assert "camera_degraded" in kinds(sup_of(engine, camera_drop_frac=0.5), frames([-1, 0, 4]))


@pytest.mark.parametrize("engine", ENGINES)
def test_gauge_noise_exactly_at_its_limit_is_not_noisy(engine):
    # second differences of +-0.5 (20 of every 24) and +-1 (4): over any full window of 48
    # their mean square is 0.375, and the RMS over root six sqrt(0.0625) = 0.25 exactly, the
    # limit (the window filling up, the mean is at most that); scaled by 1.0000001, above it
    block = [0.5, -0.5] * 5 + [1.0, -1.0]
    d2 = (block + [-x for x in block]) * 3
    for scale, noisy in ((1.0, False), (1.0000001, True)):
        f = [5.0, 5.0]
        for d in d2:
            f.append(2 * f[-1] - f[-2] + scale * d)
        steps = [(k * T, meas(k * T, Fd_N=v), est(k * T)) for k, v in enumerate(f)]
        got = kinds(sup_of(engine, gauge_noise_N=0.25), steps)
        assert ("gauge_noisy" in got) == noisy, scale


# -- the forces: a collapse exactly at its edges, the windows' allowance -------------------


def collapse(engine, Fp_after, dp_after, t_after=(0.0,), **kw):
    """F_p 1.0 N at d_p 2.0 mm over the 0.1 s before t = 0, then ``Fp_after`` at ``dp_after``
    at each of ``t_after``: the events."""
    sup = sup_of(engine, **kw)
    steps = [(-0.1 + k * T, meas(0.0), est(0.0, Fp_N=1.0, dp_mm=2.0)) for k in range(10)]
    steps += [(t, meas(0.0), est(0.0, Fp_N=Fp_after, dp_mm=dp_after)) for t in t_after]
    return kinds(sup, steps)


@pytest.mark.parametrize("engine", ENGINES)
def test_a_pull_that_falls_to_exactly_half_is_not_lost(engine):
    # from 1.0 N to 0.5 N (a drop of 0.5 N past grasp_lost_N 0.3 N, but not below half)
    t_after = [k * T for k in range(10)]
    assert "grasp_lost" not in collapse(engine, 0.5, 2.0, t_after)
    assert "grasp_lost" in collapse(engine, 0.4999999, 2.0, t_after)


@pytest.mark.parametrize("engine", ENGINES)
def test_jaws_retreating_exactly_the_allowance_still_lose_the_grasp(engine):
    # d_p 0.05 mm back (2.0 - 0.05, as the rule computes it) is within the allowance; more is
    # letting the pull go on purpose
    t_after = [k * T for k in range(10)]
    assert "grasp_lost" in collapse(engine, 0.0, 2.0 - 0.05, t_after)
    assert "grasp_lost" not in collapse(engine, 0.0, 2.0 - 0.0500001, t_after)


@pytest.mark.parametrize("engine", ENGINES)
def test_a_collapse_exactly_grasp_lost_s_old_to_the_nanosecond_is_lost(engine):
    # collapsed since t = 0; at t = grasp_lost_s - 1e-9 (the allowance for a clock's
    # rounding) it counts as lasting grasp_lost_s; a nanosecond before that it does not
    g = 0.05 - 1e-9
    assert "grasp_lost" in collapse(engine, 0.0, 2.0, (0.0, g))
    assert "grasp_lost" not in collapse(engine, 0.0, 2.0, (0.0, g - 1e-9))


@pytest.mark.parametrize("engine", ENGINES)
def test_an_entry_one_span_old_to_the_nanosecond_is_still_in_its_window(engine):
    # force_jump compares F_p with the oldest of the last 0.1 s: an entry exactly 0.1 s (and
    # the nanosecond's allowance) old still counts, so a rise of 1 N over it is a jump
    t1 = 1.0
    for t0, jump in ((t1 - 0.1 - 1e-9, True), (t1 - 0.1 - 2e-9, False)):
        sup = sup_of(engine)
        got = kinds(sup, [(t0, meas(t0), est(t0, Fp_N=0.5)), (t1, meas(t1), est(t1, Fp_N=1.5))])
        assert ("force_jump" in got) == jump, t0
    # the pull's window alike (1 s): 4 mm of pull at no force over exactly that second
    for t0, lost in ((t1 - 1.0 - 1e-9, True), (t1 - 1.0 - 2e-9, False)):
        sup = sup_of(engine)
        steps = [(t0, meas(t0, dl_mm=0.0), est(t0, Fp_N=0.0, ts_mm=0.0)),
                 (t1, meas(t1, dl_mm=4.0), est(t1, Fp_N=0.0, ts_mm=0.0))]  # fmt: skip
        assert ("pull_without_force" in kinds(sup, steps)) == lost, t0


# -- the tangent the pull shows, for the force filter --------------------------------------


def filtered(engine, pull_mm, dF_N):
    """The commands of a supervisor that saw the jaws pulled ``pull_mm`` at once while F_p
    rose ``dF_N`` to 2.5 N over the next 0.5 s, then was asked to pull at 1 mm/s near the F_p
    limit (3 N): the force filter scales the pull by the tangent it learnt."""
    sup = sup_of(engine)
    out = []
    for k in range(100):
        t = k * T
        x = 0.0 if t < 0.2 else pull_mm
        fp = 2.5 - dF_N + dF_N * min(max(t - 0.2, 0.0) / 0.5, 1.0)
        m = live(t, dl_mm=x, u1_applied_mm_s=sup.u_prev[0], u2_applied_mm_s=sup.u_prev[1])
        cmd = Command(1.0, 1.0) if t >= 0.8 else HOLD
        out.append(sup.step(t, m, est(t, Fp_N=fp, ts_mm=0.0, dp_mm=2.0 + x), cmd))
        assert sup.mode == "normal", [e.message for e in sup.pop_events()]
    return out


@pytest.mark.parametrize("engine", ENGINES)
def test_a_pull_of_exactly_two_tenths_of_a_mm_teaches_no_tangent(engine):
    # 0.5 N over 0.2 mm would be a 2.5 N/mm tissue, ten times the nominal: the filter would
    # slow the pull. 0.2 mm is not more than 0.2 mm: the filter acts as for no pull at all
    none = filtered(engine, 0.0, 0.5)
    assert filtered(engine, 0.2, 0.5) == none
    assert filtered(engine, 0.25, 0.5) != none  # (a longer pull does teach it)


@pytest.mark.parametrize("engine", ENGINES)
def test_the_tangent_learnt_from_a_pull_is_at_most_five_n_per_mm(engine):
    # 1.5 N over 0.25 mm (6 N/mm) counts as 5 N/mm, as 1.25 N does; 1 N (4 N/mm) less
    five = filtered(engine, 0.25, 1.25)
    assert filtered(engine, 0.25, 1.5) == five
    assert filtered(engine, 0.25, 1.0) != five


# -- the travel guard exactly at its stopping distance --------------------------------------

# binary fractions throughout: a period of 1/128 s, a lag of 1/128 s (so T + lag = 1/64),
# 64 mm/s^2 (0.5 mm/s a period; w^2 / 2a = 1/128 at 1 mm/s), a margin of 1/16 mm (e = 1/8)
EXACT = dict(stop_lag_s=1 / 128, a1_max_mm_s2=64.0, a2_max_mm_s2=64.0, travel_margin_mm=1 / 16)
P = 1 / 128


def guarded(engine, x, w, **kw):
    """The lower driver at ``x`` (upper at 0), commanded at ``w`` mm/s, reached in the second
    period (the move limit): (travel_guard seen, the second command's u1)."""
    sup = sup_of(engine, period=P, **EXACT, **kw)
    seen = False
    for k in range(2):
        t = k * P
        m = meas(t, dl_mm=x, du_mm=0.0, u1_applied_mm_s=sup.u_prev[0])
        u = sup.step(t, m, est(t), Command(w, 0.0))
        seen = seen or any(e.kind == "travel_guard" for e in sup.pop_events())
    return seen, u.u1_mm_s


@pytest.mark.parametrize("engine", ENGINES)
def test_a_driver_that_stops_exactly_at_its_guard_line_goes_on(engine):
    # at 1 mm/s the driver travels 1/64 + 1/128 = 3/128 mm before it stops: from exactly
    # that far before the guard line (40 - 1/8) it goes on; 1/1024 mm nearer it is slowed
    # toward 0 (from the first period's 0.5 mm/s: to 0), not kept at 1 mm/s
    line = 40.0 - 1 / 8
    assert guarded(engine, line - 3 / 128, 1.0) == (False, 1.0)
    assert guarded(engine, line - 3 / 128 + 1 / 1024, 1.0) == (True, 0.0)
    # the lower end alike, driving down
    line = -40.0 + 1 / 8
    assert guarded(engine, line + 3 / 128, -1.0) == (False, -1.0)
    assert guarded(engine, line + 3 / 128 - 1 / 1024, -1.0) == (True, 0.0)


# -- the step's time, admit()'s copy, a first measurement without a number ----------------


@pytest.mark.parametrize("engine", ENGINES)
def test_events_carry_the_loops_time_not_the_measurements(engine):
    # the loop steps at its own time (for a frame the supervisor refused, the host's: the
    # device's may be nonsense), and the events carry it, not the measurement's; a step with
    # no usable time of its own takes the measurement's
    sup = sup_of(engine)
    m = meas(7.0, Fd_N=math.nan)
    sup.step(1.25, m, est(1.25), HOLD)
    assert [e.time_s for e in sup.pop_events() if e.kind == "sensor_invalid"] == [1.25]
    sup = sup_of(engine)
    sup.step(math.nan, m, est(7.0), HOLD)
    assert [e.time_s for e in sup.pop_events() if e.kind == "sensor_invalid"] == [7.0]


@pytest.mark.parametrize("engine", ENGINES)
def test_admits_copy_is_used_only_for_the_measurement_it_admitted(engine):
    # admit() judged a garbage measurement; the step then gets another, clean one: the
    # garbage is not the clean one's
    sup = sup_of(engine)
    bad = meas(0.0, Fd_N="garbage")
    sup.admit(bad)
    good = meas(0.0)
    sup.step(0.0, good, est(0.0), HOLD)
    assert "sensor_invalid" not in {e.kind for e in sup.pop_events()}
    sup.admit(bad)
    sup.step(0.01, bad, est(0.01), HOLD)  # (and for its own, it is garbage)
    assert "sensor_invalid" in {e.kind for e in sup.pop_events()}


@pytest.mark.parametrize("engine", ENGINES)
def test_a_first_measurement_without_a_sequence_number_starts_the_clock(engine):
    # a fresh (or reset) supervisor whose first measurement has no number for seq: admitted
    # on its time, and the next one, numbered, is neither a restart nor an error
    for reset in (False, True):
        sup = sup_of(engine)
        if reset:
            sup.admit(meas(0.0))
            sup.reset()
        assert sup.admit(dataclasses.replace(meas(0.0), seq=math.nan))
        assert sup.admit(meas(0.01))
        assert "sequence_restart" not in {e.kind for e in sup.pop_events()}


@pytest.mark.parametrize("engine", ENGINES)
def test_a_gap_exactly_a_second_old_is_counted_in_the_next_episode(engine):
    # gaps at 0.5 s and, after the episode cleared at 1.5 s (a clock that stood there for a
    # step), at 1.5 s: the new episode's cause counts both, the second's window being [0.5,
    # 1.5]; a first gap at 0.5 - 2**-20 s is older than that and is not counted
    for t_first, n in ((0.5, 2), (0.5 - 2**-20, 1)):
        sup = sup_of(engine)
        times = [t_first] + [0.5 + k / 64 for k in range(1, 65)] + [1.5]
        flags = [int(Flags.SEQ_GAP)] + [0] * 64 + [int(Flags.SEQ_GAP)]
        msgs = []
        for t, f in zip(times, flags, strict=True):
            sup.step(t, live(t, flags=f), est(t), HOLD)
            msgs += [e.message for e in sup.pop_events() if e.kind == "frame_gap"]
        assert len(msgs) == 2 and f"({n} gaps in 1 s)" in msgs[1], msgs
