"""The safety filter's inputs at their edges, on both engines (the ``engine`` fixture): the
stiffness it predicts with is the largest of the nominal tissue's, the estimate's and the one
observed; the grasp's row needs a gauge reading above 0.05 N and a positive F_g; a filter
switched off shapes nothing. The pull: a command of (1, 1) mm/s with F_p near its 3 N limit."""

import dataclasses
import math

import pytest

from tests.supervisor.test_supervisor import (  # noqa: F401 (engine: the autouse fixture)
    S,
    Supervisor,
    T,
    engine,
    est,
    kinds,
    meas,
    run,
)
from traction.contracts import Command

PULL = Command(1.0, 1.0)


def _shaped(settings=S, **fields):
    sup = Supervisor(settings, T, kt_N_per_mm=0.25)
    out = run(sup, [(meas(k * T), est(k * T, **fields)) for k in range(3)], PULL)
    return out[-1], kinds(sup)


def test_the_filter_predicts_with_the_stiffest_of_nominal_estimate_and_observed():
    nominal, ev = _shaped(Fp_N=2.9, kt_N_per_mm=0.25)
    assert nominal.u1_mm_s < 0.5 and "force_bound" in ev  # the nominal 0.25 N/mm binds
    softer, _ = _shaped(Fp_N=2.9, kt_N_per_mm=0.01)  # a softer estimate: still the nominal
    assert softer.u1_mm_s == pytest.approx(nominal.u1_mm_s, rel=1e-12)
    for kt in (math.nan, math.inf):  # none (or no number): the nominal
        unknown, _ = _shaped(Fp_N=2.9, kt_N_per_mm=kt)
        assert unknown.u1_mm_s == pytest.approx(nominal.u1_mm_s, rel=1e-12), kt
    free, ev = _shaped(Fp_N=2.8, kt_N_per_mm=0.25)
    assert free == PULL and "force_bound" not in ev  # 0.2 N of room at 0.25 N/mm: free
    stiff, ev = _shaped(Fp_N=2.8, kt_N_per_mm=2.0)  # a stiffer estimate binds there
    assert stiff.u1_mm_s < 0.5 and "force_bound" in ev


def test_the_grasp_row_needs_a_gauge_reading_above_a_twentieth_of_a_newton():
    """F_g 0.99 N, 10 mN under its limit: with the gauge at 1.25 N (G 0.79) the closing
    command is bound; with the gauge at exactly 0.05 N, or at 0 (no ratio to take), F_g has
    no row and only F_p (far from its limit) bounds it: not at all."""
    bound, ev = _shaped(Fg_N=0.99, Fp_N=0.5)
    assert bound.u1_mm_s < 1.0 and "force_bound" in ev
    for Fd in (0.05, 0.0):
        free, ev = _shaped(Fg_N=0.99, Fp_N=0.5, Fd_N=Fd)
        assert free == PULL and "force_bound" not in ev, Fd


def test_a_filter_switched_off_shapes_nothing():
    off = dataclasses.replace(S, force_filter=False)
    cmd, ev = _shaped(off, Fp_N=2.9)
    assert cmd == PULL and "force_bound" not in ev


def test_an_estimate_without_f_p_is_no_force_bound():
    """F_p not a number (F_g one) in an estimate that says it is healthy: the supervisor
    holds on it as invalid (it passed the pull unshaped: the force limits and the filter skip
    what is not a number), and says nothing of a bound."""
    cmd, ev = _shaped(Fp_N=math.nan, Fg_N=0.5)
    assert "sensor_invalid" in ev and "force_bound" not in ev
    assert cmd.u1_mm_s == 0.0 and cmd.u2_mm_s == 0.0


@pytest.mark.parametrize("steps", [6, 20])
def test_a_rising_f_p_is_filtered_as_the_force_it_reaches_by_the_stop(steps):
    """The estimate is a frame old and F_p rises: the filter bounds the pull as it would for
    a still estimate at F_p + its rate (over the last five periods) x ``stop_lag_s``, from the
    sixth period on (before, there is no rate to take). The same pull at the same F_p, still,
    is bound less; a falling F_p is bound as a still one (no credit for a fall)."""

    def last(fps):
        sup = Supervisor(S, T, kt_N_per_mm=0.25)
        t0 = 3.0  # a time of day well away from 0 (the rate is over t - t0, not t + t0)
        # (the gauge moves as the drivers do: a still one is gauge_stuck after 10 periods)
        steps = [
            (meas(t0 + k * T, Fd_N=1.0 + 1e-3 * k), est(t0 + k * T, Fp_N=f))
            for k, f in enumerate(fps)
        ]
        return run(sup, steps, PULL)[-1]

    rate, top = 0.3, 2.86  # N/s (under 1 N/s), N: both bound, neither to zero
    rising = [top - rate * T * (steps - 1 - k) for k in range(steps)]
    ahead = top + rate * S.stop_lag_s
    assert last(rising).u1_mm_s == pytest.approx(last([ahead] * steps).u1_mm_s, rel=1e-9)
    still = last([top] * steps)
    assert still.u1_mm_s > last(rising).u1_mm_s * 1.05  # the lag is worth more than 5 %
    falling = [top + rate * T * (steps - 1 - k) for k in range(steps)]
    assert last(falling).u1_mm_s == pytest.approx(still.u1_mm_s, rel=1e-9)
    five = last(rising[-5:])  # five periods: no rate yet, the estimate as it stands
    assert five.u1_mm_s == pytest.approx(last([top] * 5).u1_mm_s, rel=1e-9)
