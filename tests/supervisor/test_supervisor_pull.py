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
