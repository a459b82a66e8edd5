"""A gap in the device's clock (the host stalled): frames more than ``time_jump_s`` ahead of
the last are held until three in a row advance from each other, each by more than nothing and
at most ``time_jump_s``; then they are the new clock. Both engines (the ``engine`` fixture)."""

import dataclasses

from tests.supervisor.test_supervisor import (  # noqa: F401 (engine: the autouse fixture)
    S,
    Supervisor,
    T,
    engine,
    meas,
)

S5 = dataclasses.replace(S, time_jump_s=0.5)


def _admitted(times):
    sup = Supervisor(S5, T)
    return [sup.admit(meas(t, seq=k + 1)) for k, t in enumerate(times)]


def test_three_frames_advancing_within_time_jump_s_are_the_new_clock():
    assert _admitted([1.0, 3.0, 3.01, 3.02, 3.03]) == [True, False, False, True, True]


def test_frames_repeating_one_stamp_are_no_new_clock():
    assert _admitted([1.0, 3.0, 3.0, 3.0, 3.0]) == [True, False, False, False, False]
    assert _admitted([1.0, 3.0, 3.0, 3.01, 3.02]) == [True, False, False, False, True]


def test_frames_exactly_time_jump_s_apart_advance_and_farther_ones_do_not():
    """2.0, 2.5, 3.0 (exact in binary): each 0.5 s after the one before, at most
    time_jump_s: the third is the new clock. 0.5 s and a hair apart, each starts again."""
    assert _admitted([1.0, 2.0, 2.5, 3.0]) == [True, False, False, True]
    assert _admitted([1.0, 2.0, 2.5000001, 3.0000002]) == [True, False, False, False]
