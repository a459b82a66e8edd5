"""The supervisor's pure helpers: the safety filter's stopping-rate bound (its closed form
without stiffening, and that form as the limit of the stiffening one) and the equality of
two capture times where NaN counts as equal only to NaN."""

import dataclasses
import math

import pytest

from traction.supervisor import Supervisor as ReferenceSupervisor
from traction.supervisor import SupervisorSettings
from traction.supervisor.core import _same_time

T = 0.01


def _bound(b, F=1.0, lim=2.0, gain=0.5, a=20.0):
    s = dataclasses.replace(SupervisorSettings(), stiffening_per_mm=b)
    return ReferenceSupervisor(s, T)._rate_bound(F, lim, gain, a), s


def test_without_stiffening_the_rate_stops_the_force_at_its_limit():
    """b = 0: F rises linearly, room / gain of travel is left; the largest rate r with
    r (T + lag) + r^2 / (2 a) = room / gain (the driver's reaction, then its braking)."""
    r, s = _bound(0.0)
    lag = T + s.stop_lag_s
    assert r * lag + r * r / (2 * 20.0) == pytest.approx(1.0 / 0.5, rel=1e-12)
    assert r > 0


def test_the_bound_without_stiffening_is_the_limit_of_the_bound_with_it():
    r0, _ = _bound(0.0)
    for b in (1e-3, 1e-6, 1e-9):
        rb, _ = _bound(b)
        assert rb <= r0 and rb == pytest.approx(r0, rel=10 * b), b  # stiffening: slower
    assert _bound(0.5)[0] < _bound(0.1)[0] < r0


def test_at_or_over_its_limit_a_force_gets_no_rate():
    for b in (0.0, 0.3):
        assert _bound(b, F=2.0)[0] == 0.0
        assert _bound(b, F=2.5)[0] == 0.0


def test_capture_times_are_the_same_when_equal_or_both_not_numbers():
    nan = math.nan
    assert _same_time(1.0, 1.0) and _same_time(nan, float("nan"))
    assert not _same_time(1.0, 2.0)
    assert not _same_time(nan, 1.0) and not _same_time(1.0, nan)
