"""The drift monitor's rules at their edges, in exact arithmetic (issue 32: the mutation
run's survivors). A period of 0.25 s, no low-pass (``drift_filter_s = 0``: the monitor sees
each reading as it is), and positions and forces on multiples of 1/8, so that every time,
stretch, force and secant the rules compare is a double exactly: an edge is at the edge.

The ramp: F_p* rises 0.125 N a period (0.5 N/s) from 0.25 s; the estimate holds it; the jaws
go 0.25 mm a period (a tissue of 0.5 N/mm) until ``soft_from``, then ``step`` mm a period
(the secant 0.125 / step N/mm: a zero drifting down takes them further per reported newton).
Settle 1 s, armed once F_p rose 0.5 N, segments of 0.5 mm, ``drift_soften`` 0.5."""

from __future__ import annotations

import dataclasses
import math

import pytest

from tests import factories
from tests.drift.test_drift import Sup
from traction.supervisor import SupervisorSettings
from traction.supervisor.drift import DriftMonitor

T = 0.25
EXACT = SupervisorSettings(
    drift_filter_s=0.0,
    drift_settle_s=1.0,
    drift_ramp_arm_N=0.5,
    drift_seg_mm=0.5,
    drift_soften=0.5,
)


def ramp(soft_from=99, step=0.25, periods=24, settings=EXACT, sup=None, Fg=0.2, **update):
    """Feed the ramp; returns (the monitor, the supervisor stand-in, the drift requests)."""
    mon, sup = DriftMonitor(settings, T), sup or Sup()
    x = 0.0
    for k in range(periods):
        t = k * T
        target = 0.125 * k
        if k > 0:
            x += 0.25 if k < soft_from else step
        m = factories.measurement(t, T, ts_mm=0.0, dl_mm=x)
        mon.update(t, m, factories.estimate(t, Fg_N=Fg, Fp_N=target), target, sup, **update)
    return mon, sup, [a for a in sup.asked if a[1] == "gauge_drift"]


CAUSE = (
    "the tissue's secant fell to 0.125 N/mm from 0.500 N/mm along the stretch in a steady F_p* "
    "ramp (0.500 N/s): a stiffening tissue only stiffens; the gauge's zero drifts down (or the "
    "tissue slips)"
)


def test_a_secant_at_exactly_the_threshold_is_no_drift():
    """From 3 s the jaws go 0.5 mm a period: the secant halves, exactly ``drift_soften``."""
    mon, _, fired = ramp(soft_from=12, step=0.5)
    assert fired == [] and mon.peaks["ramp_soften"] == 0.5


def test_below_it_for_two_segments_on_end_it_stops_once_and_says_why():
    """1 mm a period: the secant falls to a quarter, 1 - 1/4 = 0.75 of softening; the second
    soft segment (3.25 s) stops the run, and the monitor says nothing more after."""
    mon, sup, fired = ramp(soft_from=12, step=1.0)
    assert [(t, on, cause) for t, _, on, cause in fired] == [(3.25, True, CAUSE)]
    assert mon.fired and mon.peaks["ramp_soften"] == 0.75


def test_one_soft_segment_is_no_drift():
    """A single segment at a quarter of the secant (a limit cycle's swing), then back."""
    mon, _, fired = ramp(soft_from=12, step=1.0, periods=13)
    assert fired == [] and mon.peaks["ramp_soften"] == 0.0
    _, _, fired = ramp(soft_from=12, step=1.0, periods=14)
    assert fired  # (the second would do)


def test_an_estimate_standing_still_in_a_ramp_gives_no_secant_to_fall_from():
    """With no arming rise (``drift_ramp_arm_N = 0``) and the estimate still while the jaws
    move (a stuck gauge: gauge_stuck's finding), every secant is 0: none is a fall."""
    flat = dataclasses.replace(EXACT, drift_ramp_arm_N=0.0)
    mon, sup = DriftMonitor(flat, T), Sup()
    for k in range(24):
        t, target = k * T, 0.125 * k
        m = factories.measurement(t, T, ts_mm=0.0, dl_mm=0.25 * k)
        mon.update(t, m, factories.estimate(t, Fg_N=0.2, Fp_N=0.0), target, sup)
    assert [a for a in sup.asked if a[1] == "gauge_drift"] == []
    assert mon.peaks["ramp_soften"] == 0.0


@pytest.mark.parametrize(
    "why,sup,update",
    [
        ("the supervisor holds", dict(mode="hold"), {}),
        ("the operator lets go", dict(letting_go=True), {}),
        ("no tissue load is expected", {}, dict(pulls_tissue=False)),
    ],
)
def test_the_monitor_does_not_watch_jaws_it_does_not_move(why, sup, update):
    s = Sup()
    for k, v in sup.items():
        setattr(s, k, v)
    _, _, fired = ramp(soft_from=12, step=1.0, sup=s, **update)
    assert fired == [], why


def test_a_supervisor_that_names_no_letting_go_is_watched():
    """A supervisor stand-in with only a mode (the attribute is optional)."""

    class Bare:
        mode = "normal"

        def __init__(self):
            self.asked = []

        def request(self, t, name, on, cause=""):
            self.asked.append((t, name, on, cause))

    _, _, fired = ramp(soft_from=12, step=1.0, sup=Bare())
    assert [a[0] for a in fired] == [3.25]


def test_the_ramp_is_watched_from_its_settle_and_its_arming_rise_exactly():
    """The ramp starts at 0.25 s and is settled 1 s later (1.25 s), F_p then 0.5 N; armed at
    the period F_p has risen exactly 0.5 N from there (2 s, F_p 1 N). The first segment runs
    from the period before (1.75 s, x 1.75 mm) and closes at exactly 0.5 mm (2.25 s): the
    tissue's 0.5 N/mm. Jaws going 1 mm a period from 2.5 s then make two soft segments on end:
    the stop at 2.75 s. A period later at any of the three edges (settle, arming, segment), and
    the first segment takes in a soft period: its secant is the top, and nothing fires."""
    _, _, fired = ramp(soft_from=10, step=1.0)
    assert [a[0] for a in fired] == [2.75]
    _, _, fired = ramp(soft_from=9, step=1.0)  # the first segment soft itself: no reference
    assert fired == []


# ---------------------------------------------------------------- the creep at a steady F_p*
#: a tissue of 0.125 N/mm (the floor: no ramp before to measure it), a creep's force 0.25 N
#: on and 0.5 N back, 1 mm at F_p* = 0, the estimate within 0.125 N of F_p* to settle
STEADY = dataclasses.replace(
    EXACT,
    drift_k_min_N_per_mm=0.125,
    drift_creep_N=0.25,
    drift_creep_back_N=0.5,
    drift_creep_mm=1.0,
    drift_settle_band_N=0.125,
)


def hold(target, dx=0.0, dF=0.0, F0=None, periods=40, settings=STEADY, start=2):
    """F_p* at ``target`` + 0.5 N for ``start`` periods, then at ``target``: the hold. From
    the hold's second period the jaws move ``dx`` mm and the estimate ``dF`` N a period
    (from ``F0``, the target unless given). Returns (the monitor, the drift requests)."""
    mon, sup = DriftMonitor(settings, T), Sup()
    x, F = 0.0, target if F0 is None else F0
    for k in range(periods):
        t = k * T
        if k > start:
            x, F = x + dx, F + dF
        goal = target + 0.5 if k < start else target
        m = factories.measurement(t, T, ts_mm=0.0, dl_mm=x)
        mon.update(t, m, factories.estimate(t, Fg_N=0.2, Fp_N=F), goal, sup)
    return mon, [a for a in sup.asked if a[1] == "gauge_drift"]


def test_a_creep_at_a_steady_target_stops_the_run_past_its_force():
    """F_p* steps to 1 N at 0.5 s, steady from 0.75 s and settled 1 s later (1.75 s: the
    anchor); the jaws creep 0.125 mm a period from 0.75 s. At 0.125 N/mm the unseen force
    passes 0.25 N at 2.125 mm from the anchor (0.2656 N), at 6 s. One settle period later, or
    an estimate at exactly the band's edge taken for off the target, and it is later or never."""
    mon, fired = hold(1.0, dx=0.125)
    assert [a[0] for a in fired] == [6.0] and "moved on 2.12 mm in 4.2 s" in fired[0][3]
    assert mon.peaks["creep_on_N"] == 0.125 * 2.125 and mon.peaks["creep_back_N"] == 0.0
    mon, fired = hold(1.0, dx=0.125, F0=1.125)  # |F_p - F_p*| = 0.125 N: settled
    assert [a[0] for a in fired] == [6.0]


def test_a_creep_back_is_held_to_its_own_threshold():
    """Back 0.125 mm a period: 0.5 N unseen at the last period, exactly the threshold."""
    mon, fired = hold(1.0, dx=-0.125)
    assert fired == [] and mon.peaks["creep_back_N"] == 0.5 and mon.peaks["creep_on_N"] == 0.0
    # the estimate rising as the jaws let back excuses nothing (the tissue holds less)
    mon, fired = hold(1.0, dx=-0.125, dF=0.0625, F0=1.0 - 5 * 0.0625)
    assert fired == [] and mon.peaks["creep_back_N"] == 0.5


@pytest.mark.parametrize("way", [1.0, -1.0])
def test_a_creep_the_estimate_explains_is_no_drift(way):
    """The jaws move and the estimate moves with them by the tissue's 0.125 N/mm: seen."""
    mon, fired = hold(1.0, dx=0.125 * way, dF=0.015625 * way)
    assert fired == [] and mon.peaks["creep_on_N"] == mon.peaks["creep_back_N"] == 0.0


@pytest.mark.parametrize(
    "dF,when",
    [
        (0.0, 4.0),  # the estimate still: 1.125 mm, past 1 mm, at 4 s (1 mm exactly: not yet)
        (0.0125, 4.0),  # rising 0.1 N/mm, under half of 0.25 N a mm: unseen as well
        (0.015625, None),  # exactly half: seen
        (0.025, None),  # 0.2 N/mm: seen
    ],
)
def test_a_creep_at_a_zero_target_is_held_to_its_distance(dF, when):
    """At F_p* = 0 (a grasp's hold) the tissue's stiffness is unknown: a creep on past 1 mm
    that raised the estimate by less than half of ``drift_creep_N`` a mm is the gauge."""
    mon, fired = hold(0.0, dx=0.125, dF=dF)
    assert [a[0] for a in fired] == ([when] if when else [])
    if when:
        assert mon.peaks["creep_mm"] == 1.125


def test_the_distance_rule_is_for_a_zero_target_only_and_records_short_creeps():
    mon, fired = hold(1.0, dx=0.125, periods=23)  # at 1 N: 2 mm is only the force's 0.25 N
    assert fired == [] and mon.peaks["creep_mm"] == 0.0
    mon, fired = hold(0.0, dx=0.125, periods=12)  # 0.5 mm at F_p* = 0: recorded, not fired
    assert fired == [] and mon.peaks["creep_mm"] == 0.5


def test_a_creep_back_past_its_threshold_stops_the_run():
    """One more period back: 4.125 mm, 0.516 N unseen, past 0.5 N: a zero drifting up."""
    _, fired = hold(1.0, dx=-0.125, periods=44)
    assert [a[0] for a in fired] == [10.0] and "moved back 4.12 mm in 8.2 s" in fired[0][3]


# ------------------------------------------------- the tissue's stiffness a ramp leaves behind
def feed(rows, settings=STEADY):
    """Feed (F_p*, x, F_p) a period each; returns (the monitor, the drift requests)."""
    mon, sup = DriftMonitor(settings, T), Sup()
    for k, (goal, x, F) in enumerate(rows):
        t = k * T
        m = factories.measurement(t, T, ts_mm=0.0, dl_mm=x)
        mon.update(t, m, factories.estimate(t, Fg_N=0.2, Fp_N=F), goal, sup)
    return mon, [a for a in sup.asked if a[1] == "gauge_drift"]


def pull_then_hold(F_from=0.0, n=8, dx=0.25, x0=0.0, creep=0.125, hold=30, last=None):
    """A ramp of 0.125 N a period from ``F_from`` for ``n`` periods, the jaws ``dx`` mm a
    period (from ``x0``; ``last`` overrides the ramp's last position), the estimate on it; then
    F_p* held at the ramp's top, the jaws still for a period and then creeping ``creep`` mm a
    period, the estimate still. The secant over the last second of the ramp (to the hold's
    first period, when the ramp's rate is the last the monitor saw) is the hold's stiffness."""
    rows, x = [(F_from, x0, F_from)], x0
    for k in range(1, n + 1):
        x = x0 + dx * k if not (last is not None and k == n) else last
        rows.append((F_from + 0.125 * k, x, F_from + 0.125 * k))
    top = F_from + 0.125 * n
    for k in range(hold):
        x += creep if k else 0.0  # (still for the hold's first period)
        rows.append((top, x, top))
    return rows


def test_a_hold_after_a_pull_uses_the_secant_the_pull_showed():
    """0.5 N/mm over the ramp's last second: the creep's 0.25 N comes 0.5 mm past the anchor
    (4.5 s), not 2 mm (the floor's 0.125 N/mm); for a ramp that ends under 1 N too."""
    mon, fired = feed(pull_then_hold())
    assert mon.k_N_per_mm == 0.5 and [a[0] for a in fired] == [4.5]
    mon, fired = feed(pull_then_hold(n=7))  # a ramp to 0.875 N
    assert mon.k_N_per_mm == 0.5 and [a[0] for a in fired] == [4.25]


def test_a_ramp_the_jaws_barely_follow_leaves_no_secant():
    """Jaws 0.0125 mm a period (0.05 mm in the window's second: under 0.2 mm, a tissue too
    stiff to measure so), far from the origin: the floor's stiffness, not 10 N/mm clamped."""
    mon, _ = feed(pull_then_hold(dx=0.0125, x0=10.0, hold=12))
    assert mon.k_N_per_mm == STEADY.drift_k_min_N_per_mm
    # exactly 0.2 mm in the window's second (still, then 0.2 mm at its last period): not yet
    mon, _ = feed(pull_then_hold(dx=0.0, last=0.2, hold=12))
    assert mon.k_N_per_mm == STEADY.drift_k_min_N_per_mm


def test_a_release_from_a_push_to_zero_is_no_pull():
    """F_p* rising from -1 N to 0 (a push let go): no tissue loading, the floor's stiffness."""
    mon, _ = feed(pull_then_hold(F_from=-1.0, n=8, hold=12))
    assert mon.k_N_per_mm == STEADY.drift_k_min_N_per_mm


def test_a_ramp_whose_estimate_stalls_keeps_the_last_secant_it_showed():
    """A 1 N/mm ramp whose estimate stops at 1 N while F_p* and the jaws go on: each window
    with some rise left gives its secant, the last (one period's 0.125 N over 0.5 mm) 0.25
    N/mm; a window with none gives no new one. Then F_p* back to 1 N and held there."""
    rows = pull_then_hold(n=8, dx=0.125, hold=0)
    x = rows[-1][1]
    stall = [(1.0 + 0.125 * k, x + 0.125 * k, 1.0) for k in range(1, 7)]
    x = stall[-1][1]
    back = [(1.0, x, 1.0) for _ in range(8)]
    mon, _ = feed(rows + stall + back)
    assert mon.k_N_per_mm == 0.25


# ------------------------------------------------------------------------ the zero's age
def grasp(age, untared="warn", est=None):
    """A grasp starting at the second period with the zero ``age`` s old: the requests."""
    mon, sup = DriftMonitor(dataclasses.replace(STEADY, untared=untared), T), Sup()
    m = factories.measurement(0.0, T, ts_mm=0.0, dl_mm=0.0)
    for k, fg in enumerate((0.0, 0.2, 0.2)):
        e = est(k * T, fg) if est else factories.estimate(k * T, Fg_N=fg, zero_age_s=age)
        mon.update(k * T, m, e, 0.0, sup)
    return sup.asked


def test_the_zero_is_said_with_its_age_and_the_budget():
    """500 s at a healthy 0.0005 N/s: 0.25 N off, past the 0.1 N budget; said once, on."""
    asked = grasp(500.0)
    assert asked == [
        (
            0.25,
            "zero_untrusted",
            True,
            "the gauge's zero is 500 s old: at 0.0005 N/s it may be 0.250 N off (budget 0.1 N)",
        )
    ]
    assert grasp(200.0) == []  # exactly the budget (200 x 0.0005 = 0.1 N): within it


def test_no_zero_tracked_is_said_and_refused_as_set():
    why = "no tare with the jaws open before this grasp (the estimator tracks no zero)"
    assert grasp(math.nan) == [(0.25, "zero_untrusted", True, why)]
    assert grasp(math.nan, "refuse") == [(0.25, "zero_refused", True, why + "; refused")]


def test_an_estimate_that_carries_no_zero_age_tracks_no_zero():
    """An estimator's own estimate type without ``zero_age_s``: no zero, said so."""
    from types import SimpleNamespace

    def bare(t, fg):
        return SimpleNamespace(time_s=t, Fg_N=fg, Fp_N=0.0, healthy=True)

    asked = grasp(None, est=bare)
    assert [a[1] for a in asked] == ["zero_untrusted"] and "no tare" in asked[0][3]


def test_a_reference_with_no_f_p_target_is_no_error_and_no_finding():
    mon, sup = DriftMonitor(STEADY, T), Sup()
    for k in range(12):
        m = factories.measurement(k * T, T, ts_mm=0.0, dl_mm=0.25 * k)
        mon.update(k * T, m, factories.estimate(k * T, Fg_N=0.2, Fp_N=1.0), math.nan, sup)
    assert [a for a in sup.asked if a[1] == "gauge_drift"] == []


def test_a_ramp_off_its_line_by_rounding_is_the_same_ramp():
    """F_p* 1e-7 N off the ramp's line, alternately (a reference's rounding): its rate moves
    by 1.6e-6 N/s, under the 1e-6 N/s a period (4e-6 at 0.25 s) of a new segment."""
    mon, sup = DriftMonitor(EXACT, T), Sup()
    x = 0.0
    for k in range(24):
        t, target = k * T, 0.125 * k + (1e-7 if k % 2 else 0.0)
        x += 0.0 if k == 0 else (0.25 if k < 12 else 1.0)
        m = factories.measurement(t, T, ts_mm=0.0, dl_mm=x)
        mon.update(t, m, factories.estimate(t, Fg_N=0.2, Fp_N=0.125 * k), target, sup)
    assert [a[0] for a in sup.asked if a[1] == "gauge_drift"] == [3.25]


def test_a_zero_passing_its_budget_during_a_grasp_is_said_once():
    """Fresh at the grasp (150 s), past the budget at 210 s of age (0.105 N): said then, with
    what to do, and not again."""
    ages = (150.0, 190.0, 210.0, 220.0, 230.0)
    mon, sup = DriftMonitor(STEADY, T), Sup()
    m = factories.measurement(0.0, T, ts_mm=0.0, dl_mm=0.0)
    for k, age in enumerate(ages):
        mon.update(k * T, m, factories.estimate(k * T, Fg_N=0.2, zero_age_s=age), 0.0, sup)
    assert sup.asked == [
        (
            0.5,
            "zero_untrusted",
            True,
            "the gauge's zero is 210 s old: at 0.0005 N/s it may be 0.105 N off (budget 0.1 N)"
            ": tare with the jaws open before the next grasp",
        )
    ]


def test_a_reference_rising_slower_than_a_new_segment_from_the_start_is_no_error():
    """F_p* rising 1e-6 N/s from the first period: never a new segment (1e-6 N/s a period),
    so the ramp's rule runs with no ramp begun: it watches nothing, and raises nothing."""
    mon, sup = DriftMonitor(EXACT, T), Sup()
    for k in range(12):
        t = k * T
        m = factories.measurement(t, T, ts_mm=0.0, dl_mm=0.25 * k)
        est = factories.estimate(t, Fg_N=0.2, Fp_N=0.125 * k)
        mon.update(t, m, est, 1e-6 * t, sup)
    assert [a for a in sup.asked if a[1] == "gauge_drift"] == []


def test_a_new_monitor_has_found_nothing_and_used_no_stiffness():
    mon = DriftMonitor(STEADY, T)
    assert mon.fired is False and math.isnan(mon.k_N_per_mm)
    assert set(mon.peaks.values()) == {0.0}


@pytest.mark.parametrize("Fg,said", [(0.05, False), (0.0625, True)])
def test_a_grasp_is_an_f_g_above_its_threshold(Fg, said):
    """``drift_grasp_Fg_N`` 0.05 N: exactly that is no grasp (no zero to check)."""
    mon, sup = DriftMonitor(STEADY, T), Sup()
    m = factories.measurement(0.0, T, ts_mm=0.0, dl_mm=0.0)
    mon.update(0.0, m, factories.estimate(0.0, Fg_N=Fg), 0.0, sup)
    assert ([a[1] for a in sup.asked] == ["zero_untrusted"]) == said


def test_a_grasp_held_from_the_first_period_has_its_zero_checked():
    asked = grasp(math.nan, est=lambda t, fg: factories.estimate(t, Fg_N=0.2))
    assert [(a[0], a[1]) for a in asked] == [(0.0, "zero_untrusted")]


def test_a_target_steady_from_the_first_period_has_stood_still_since_before_it():
    """No step: the creep is counted from the first period (t = 0), not 1 s after it."""
    mon, sup = DriftMonitor(STEADY, T), Sup()
    for k in range(30):
        m = factories.measurement(k * T, T, ts_mm=0.0, dl_mm=0.125 * k)
        mon.update(k * T, m, factories.estimate(k * T, Fg_N=0.2, Fp_N=1.0), 1.0, sup)
    assert [a[0] for a in sup.asked if a[1] == "gauge_drift"] == [4.25]  # 2.125 mm


def test_a_target_moved_by_exactly_the_tolerance_is_the_same_hold():
    """F_p* from 0 to 1e-6 N at 1 s: its rate moves by 4e-6 N/s, exactly the 1e-6 N/s a period
    of a new segment, and back: the same hold (its anchor kept); off zero, its force rule."""
    mon, sup = DriftMonitor(STEADY, T), Sup()
    for k in range(30):
        m = factories.measurement(k * T, T, ts_mm=0.0, dl_mm=0.125 * k)
        goal = 0.0 if k < 4 else 1e-6
        mon.update(k * T, m, factories.estimate(k * T, Fg_N=0.2, Fp_N=0.0), goal, sup)
    assert [a[0] for a in sup.asked if a[1] == "gauge_drift"] == [4.25]


@pytest.mark.parametrize(
    "bad",
    [dict(ts_mm=math.nan), dict(Fp_N=math.nan), dict(Fp_N=100.0, healthy=False)],
    ids=["no position", "no force", "unhealthy"],
)
def test_a_reading_the_monitor_cannot_use_is_skipped_and_nothing_is_lost(bad):
    """One period with no position, no force or an unhealthy estimate (F_p 100 N) in the soft
    ramp (before its soft segments): skipped, and the stop comes as it would (3.25 s)."""
    mon, sup = DriftMonitor(EXACT, T), Sup()
    x = 0.0
    for k in range(24):
        t, target = k * T, 0.125 * k
        x += 0.0 if k == 0 else (0.25 if k < 12 else 1.0)
        ts = bad.get("ts_mm", 0.0) if k == 10 else 0.0
        m = factories.measurement(t, T, ts_mm=ts, dl_mm=x)
        e = dict(Fp_N=bad.get("Fp_N", target), healthy=bad.get("healthy", True))
        est = factories.estimate(t, Fg_N=0.2, **(e if k == 10 else dict(Fp_N=target)))
        mon.update(t, m, est, target, sup)
    assert [a[0] for a in sup.asked if a[1] == "gauge_drift"] == [3.25]


def test_the_same_time_twice_is_no_new_rate_and_no_error():
    """A period's time given again (the supervisor admits a repeated device time, logged): F_p*
    keeps the rate it had; the ramp goes on to its stop at 3.25 s as without the repeat."""
    mon, sup = DriftMonitor(EXACT, T), Sup()
    x = 0.0
    for k in range(24):
        t, target = k * T, 0.125 * k
        x += 0.0 if k == 0 else (0.25 if k < 12 else 1.0)
        m = factories.measurement(t, T, ts_mm=0.0, dl_mm=x)
        est = factories.estimate(t, Fg_N=0.2, Fp_N=target)
        for _ in range(2 if k == 6 else 1):
            mon.update(t, m, est, target, sup)
    assert [a[0] for a in sup.asked if a[1] == "gauge_drift"] == [3.25]
