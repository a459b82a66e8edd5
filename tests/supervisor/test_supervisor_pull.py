"""The pull check (``pull_without_force``) at its edges, in both engines: the jaws (x = d_l +
t_s) pulled more than ``pull_slack_mm`` within 1 s while F_p never rose above ``pull_slack_N``
is a tissue not held."""

import math
import os
import shutil

import pytest

from tests.supervisor.test_supervisor import HOLD, T, est
from tests.supervisor.test_supervisor_hazards import live
from traction.supervisor import SupervisorSettings, make_supervisor

HAVE_CC = shutil.which(os.environ.get("CC", "cc").split()[0]) is not None
ENGINES = [
    "python",
    pytest.param("compiled", marks=pytest.mark.skipif(not HAVE_CC, reason="no C compiler")),
]


def pull(engine, x_of_t, Fp_of_t, n=200, ts_of_t=lambda t: 0.3, pulls=lambda t: True, **kw):
    """The first ``pull_without_force`` time (or None) for jaws at x(t) = d_l + t_s and an
    estimated F_p(t); the spring's t_s as given, d_l the rest."""
    sup = make_supervisor(SupervisorSettings(**kw), T, engine=engine)
    for k in range(n):
        t = k * T
        ts = ts_of_t(t)
        m = live(t, dl_mm=x_of_t(t) - ts, u1_applied_mm_s=sup.u_prev[0],
                 u2_applied_mm_s=sup.u_prev[1])  # fmt: skip
        sup.step(t, m, est(t, Fp_N=Fp_of_t(t), ts_mm=ts), HOLD, pulls_tissue=pulls(t))
        for ev in sup.pop_events():
            if ev.kind == "pull_without_force":
                return ev.time_s
    return None


def ramp(v, t0=0.5):
    return lambda t: v * max(t - t0, 0.0)


@pytest.mark.parametrize("engine", ENGINES)
def test_a_pull_past_the_slack_within_a_second_at_no_force_is_caught(engine):
    # 4 mm/s from t = 0.5 s: 3 mm (the slack) pulled at 1.25 s, more than it just after
    t = pull(engine, ramp(4.0), lambda t: 0.0)
    assert t is not None and 1.25 < t <= 1.3, t
    # 2.9 mm/s pulls at most 2.9 mm in any second: never past the slack
    assert pull(engine, ramp(2.9), lambda t: 0.0) is None
    # the slack is the setting's
    assert pull(engine, ramp(2.9), lambda t: 0.0, pull_slack_mm=2.0) is not None


@pytest.mark.parametrize("engine", ENGINES)
def test_a_force_above_the_slack_force_anywhere_in_the_second_is_a_held_tissue(engine):
    # F_p exactly at pull_slack_N (0.1 N) is not above it: not held
    assert pull(engine, ramp(5.0), lambda t: 0.1) is not None
    assert pull(engine, ramp(5.0), lambda t: 0.11) is None
    # 0.15 N at the pull's start that falls to 0 (the tissue resisted, then slid along): the
    # second's highest force counts, and only once it is a second old is the pull unheld
    fp = lambda t: 0.15 if t < 0.7 else 0.0  # noqa: E731
    t = pull(engine, ramp(5.0), fp, n=300)
    assert t is not None and 1.7 - 1e-9 <= t < 1.75, t  # the 0.15 N at 0.69 s leaves at 1.70 s
    # the slack force is the setting's
    assert pull(engine, ramp(5.0), lambda t: 0.11, pull_slack_N=0.2) is not None


@pytest.mark.parametrize("engine", ENGINES)
def test_the_jaws_are_the_driver_and_the_spring_together(engine):
    # the lower driver still while the spring's t_s runs 5 mm/s: the jaws move, caught
    x = ramp(5.0)
    assert pull(engine, x, lambda t: 0.0, ts_of_t=lambda t: 0.3 + x(t)) is not None
    # the driver pulling 5 mm/s while the spring gives it all back: the jaws stay, no pull
    still = lambda t: 0.3  # noqa: E731
    assert pull(engine, still, lambda t: 0.0, ts_of_t=lambda t: 0.3 - x(t)) is None


@pytest.mark.parametrize("engine", ENGINES)
def test_the_second_restarts_when_the_force_is_unknown_or_no_pull_is_expected(engine):
    # F_p not a number for a period at 1.0 s: the pull is judged from there (3 mm after 1.6 s)
    fp = lambda t: math.nan if abs(t - 1.0) < T / 2 else 0.0  # noqa: E731
    t = pull(engine, ramp(5.0), fp, n=300)
    assert t is not None and t > 1.6, t
    # a period moving a cut-off piece (no pull expected) at 1.0 s: the same
    t = pull(engine, ramp(5.0), lambda t: 0.0, n=300, pulls=lambda t: abs(t - 1.0) >= T / 2)
    assert t is not None and t > 1.6, t
    # while no pull is expected, nothing fires at all
    assert pull(engine, ramp(5.0), lambda t: 0.0, pulls=lambda t: False) is None


# ------------------------------------------------------------------ the travel guard
@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("driver,w", [(0, 5.0), (0, -5.0), (1, 3.0), (1, -3.0)])
def test_the_travel_guard_looks_exactly_the_stopping_distance_ahead(engine, driver, w):
    """A driver at speed w is guarded once x + w (T + lag) + w|w| / 2a passes its end less
    twice the travel margin: a micrometre short of that, not; a micrometre past, it
    decelerates by its move limit and the other driver keeps its command."""
    from traction.contracts import Command

    s = SupervisorSettings(stop_lag_s=0.02)
    lo, hi = ((s.dl_min_mm, s.dl_max_mm), (s.du_min_mm, s.du_max_mm))[driver]
    a = (s.a1_max_mm_s2, s.a2_max_mm_s2)[driver]
    ahead = w * (T + s.stop_lag_s) + w * abs(w) / (2 * a)
    edge = (hi - 2 * s.travel_margin_mm if w > 0 else lo + 2 * s.travel_margin_mm) - ahead
    other = 1.0  # the other driver's command, at 1 mm/s
    cmd = Command(*((w, other) if driver == 0 else (other, w)))
    for short, guarded in ((-1e-3, False), (1e-3, True)):
        sup = make_supervisor(s, T, engine=engine)
        x = edge + (short if w > 0 else -short)
        mid = (lo + hi) / 2
        for k in range(4):  # up to speed in the middle of the travel
            m = live(k * T, dl_mm=mid if driver else 0.0, du_mm=mid if not driver else 1.0,
                     u1_applied_mm_s=sup.u_prev[0], u2_applied_mm_s=sup.u_prev[1])  # fmt: skip
            sup.step(k * T, m, est(k * T), cmd, pulls_tissue=False)
        assert sup.u_prev[driver] == w
        sup.pop_events()
        pos = dict(dl_mm=x, du_mm=1.0) if driver == 0 else dict(dl_mm=0.0, du_mm=x)
        m = live(4 * T, **pos, u1_applied_mm_s=sup.u_prev[0], u2_applied_mm_s=sup.u_prev[1])
        u = sup.step(4 * T, m, est(4 * T), cmd, pulls_tissue=False)
        kinds = [e.kind for e in sup.pop_events()]
        got = (u.u1_mm_s, u.u2_mm_s)
        assert ("travel_guard" in kinds) is guarded, (short, kinds)
        assert "travel_end" not in kinds
        slower = math.copysign(max(abs(w) - a * T, 0.0), w)  # toward 0 by a T at most
        assert got[driver] == pytest.approx(slower if guarded else w, abs=1e-12)
        assert got[1 - driver] == pytest.approx(other, abs=1e-12)
        assert sup.limited is guarded


@pytest.mark.parametrize("engine", ENGINES)
def test_a_driver_near_its_end_moving_away_is_not_guarded(engine):
    from traction.contracts import Command

    s = SupervisorSettings()
    for driver, x, w in ((0, s.dl_max_mm - 0.06, -0.1), (0, s.dl_min_mm + 0.06, 0.1),
                         (1, s.du_max_mm - 0.06, -0.1), (1, s.du_min_mm + 0.06, 0.1)):  # fmt: skip
        sup = make_supervisor(s, T, engine=engine)
        pos = dict(dl_mm=x, du_mm=1.0) if driver == 0 else dict(dl_mm=0.0, du_mm=x)
        cmd = Command(*((w, 0.0) if driver == 0 else (0.0, w)))
        for k in range(3):
            m = live(k * T, **pos, u1_applied_mm_s=sup.u_prev[0], u2_applied_mm_s=sup.u_prev[1])
            u = sup.step(k * T, m, est(k * T), cmd, pulls_tissue=False)
        kinds = [e.kind for e in sup.pop_events()]
        assert "travel_guard" not in kinds and (u.u1_mm_s, u.u2_mm_s) == (cmd.u1_mm_s, cmd.u2_mm_s)


# ------------------------------------------------------------------ what the drivers execute
def applied_after(engine, sent, applied, flags=0, **kw):
    """Whether ``command_mismatch`` fires when, after the commands ``sent`` (one a period,
    each passed as sent: small, within every limit), the device reports ``applied``."""
    from traction.contracts import Command

    s = SupervisorSettings(**kw)
    sup = make_supervisor(s, T, engine=engine)
    for k, c in enumerate(sent):
        m = live(k * T, u1_applied_mm_s=sup.u_prev[0], u2_applied_mm_s=sup.u_prev[1])
        sup.step(k * T, m, est(k * T), Command(*c), pulls_tissue=False)
        assert sup.u_prev == c  # (sent as asked)
    k = len(sent)
    m = live(k * T, u1_applied_mm_s=applied[0], u2_applied_mm_s=applied[1], flags=flags)
    sup.step(k * T, m, est(k * T), Command(*sent[-1]), pulls_tissue=False)
    return "command_mismatch" in [e.kind for e in sup.pop_events()]


@pytest.mark.parametrize("engine", ENGINES)
def test_the_applied_velocity_may_lie_anywhere_in_the_recent_commands_range_plus_the_tolerance(
    engine,
):
    s = SupervisorSettings()
    tol = s.command_tol_mm_s
    sent = [(0.0, 0.0)] * 5 + [(1.0, -1.0), (2.0, -0.5), (1.5, -0.8)]
    for i in (0, 1):  # each driver on its own
        lo, hi = min(c[i] for c in sent), max(c[i] for c in sent)  # all within 0.1 s
        for a, bad in ((hi + 0.99 * tol, False), (hi + 1.01 * tol, True),
                       (lo - 0.99 * tol, False), (lo - 1.01 * tol, True)):  # fmt: skip
            applied = [sent[-1][0], sent[-1][1]]
            applied[i] = a
            assert applied_after(engine, sent, tuple(applied)) is bad, (i, a)
    # not a number is never what was sent
    assert applied_after(engine, sent, (math.nan, -0.8))


@pytest.mark.parametrize("engine", ENGINES)
def test_only_commands_within_the_window_and_the_one_before_it_count(engine):
    # at 100 Hz a 0.1 s window holds ten periods: 2 mm/s sent 11 periods before the report is
    # the newest command older than the window (it counts), 12 periods before it does not
    s = SupervisorSettings()
    assert not applied_after(engine, [(2.0, 0.0)] + [(0.0, 0.0)] * 10, (2.0, 0.0))
    assert applied_after(engine, [(2.0, 0.0)] + [(0.0, 0.0)] * 11, (2.0, 0.0))
    assert applied_after(engine, [(2.0, 0.0)] + [(0.0, 0.0)] * 12, (2.0, 0.0))
    # the window is the setting's: 0.2 s keeps it
    assert not applied_after(engine, [(2.0, 0.0)] + [(0.0, 0.0)] * 12, (2.0, 0.0),
                             command_window_s=0.2)  # fmt: skip
    assert s.command_window_s == 0.1


@pytest.mark.parametrize("engine", ENGINES)
def test_a_device_that_changed_the_command_itself_says_so_and_is_believed(engine):
    from traction.contracts import Flags

    sent = [(0.0, 0.0)] * 3 + [(1.0, 1.0)]
    for flag in (Flags.COMMAND_CLIPPED, Flags.LOWER_AT_TRAVEL_LIMIT, Flags.UPPER_AT_TRAVEL_LIMIT,
                 Flags.BAD_COMMAND, Flags.WATCHDOG_TRIPPED, Flags.STALE):  # fmt: skip
        assert not applied_after(engine, sent, (3.0, 3.0), flags=int(flag)), flag
    assert applied_after(engine, sent, (3.0, 3.0))  # unflagged, the same report is a mismatch


# ------------------------------------------------------------------ the travel ends
@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("driver", [0, 1])
def test_the_travel_end_band_is_the_margin_inside_and_a_millimetre_beyond(engine, driver):
    """At an end less ``travel_margin_mm`` and up to 1 mm beyond it a driver is at its end
    (stop); further beyond, the encoder is wrong (``sensor_invalid``), not the driver."""
    s = SupervisorSettings(travel_margin_mm=0.2)
    lo, hi = ((s.dl_min_mm, s.dl_max_mm), (s.du_min_mm, s.du_max_mm))[driver]
    cases = [
        (hi - 0.2 - 1e-6, False), (hi - 0.2, True), (hi + 1.0, True), (hi + 1.0 + 1e-6, False),
        (lo + 0.2 + 1e-6, False), (lo + 0.2, True), (lo - 1.0, True), (lo - 1.0 - 1e-6, False),
    ]  # fmt: skip
    for x, at_end in cases:
        sup = make_supervisor(s, T, engine=engine)
        pos = dict(dl_mm=x, du_mm=1.0) if driver == 0 else dict(dl_mm=0.0, du_mm=x)
        sup.step(0.0, live(0.0, **pos), est(0.0), HOLD, pulls_tissue=False)
        kinds = [e.kind for e in sup.pop_events()]
        assert ("travel_end" in kinds) is at_end, (x, kinds)
        assert ("sensor_invalid" in kinds) is (abs(x - (hi + lo) / 2) > (hi - lo) / 2 + 1.0)
