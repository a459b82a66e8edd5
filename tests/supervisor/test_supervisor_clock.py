"""The supervisor's admission of a measurement's clock and sequence at their edges, on both
engines (the ``engine`` fixture): a sequence number that is no number, a time a nanosecond
back, exactly ``time_jump_s`` ahead, a device time that is no number at the start, and a
refused frame that does not count toward a new clock."""

import dataclasses
import math

from tests.supervisor.test_supervisor import (  # noqa: F401 (engine: the autouse fixture)
    S,
    Supervisor,
    T,
    engine,
    meas,
)


def _events(sup):
    return {e.kind: e for e in sup.pop_events()}


def test_a_sequence_number_that_is_no_number_is_no_restart():
    sup = Supervisor(S, T)
    assert sup.admit(meas(0.0, seq=5)) and sup.admit(meas(0.01, seq=6))
    assert sup.admit(meas(0.02, seq="seven"))  # (kept as the last: no restart either)
    assert sup.admit(meas(0.03, seq=8))
    assert "sequence_restart" not in _events(sup) and sup.mode == "normal"


def test_a_time_a_nanosecond_back_is_not_backwards_and_ten_milliseconds_is():
    sup = Supervisor(S, T)
    assert sup.admit(meas(1.0, seq=1))
    assert sup.admit(meas(1.0 - 1e-9, seq=2))  # within the clocks' rounding
    assert "time_backwards" not in _events(sup)
    sup = Supervisor(S, T)
    assert sup.admit(meas(1.0, seq=1))
    assert not sup.admit(meas(0.99, seq=2))
    ev = _events(sup)["time_backwards"]
    assert ev.message.startswith("device time went back 1.000 -> 0.990 s")


def test_exactly_time_jump_s_ahead_is_no_jump():
    s = dataclasses.replace(S, time_jump_s=0.5)
    sup = Supervisor(s, T)
    assert sup.admit(meas(1.0, seq=1)) and sup.admit(meas(1.5, seq=2))
    assert "time_jump" not in _events(sup)
    assert not sup.admit(meas(math.nextafter(2.0, 3.0), seq=3))
    assert "time_jump" in _events(sup)


def test_a_first_device_time_that_is_no_number_is_a_jump_at_zero():
    sup = Supervisor(S, T)
    assert not sup.admit(dataclasses.replace(meas(0.0, seq=1), time_s=math.nan))
    ev = _events(sup)["time_jump"]
    assert ev.time_s == 0.0 and ev.message.startswith("device time nan")


def test_a_frame_refused_for_its_sequence_does_not_count_toward_a_new_clock():
    """A new clock is three frames that advance from each other past ``time_jump_s``
    (0.5 s here). A frame refused as a restart (its sequence went back) in between is not
    one of them, whatever its time."""
    s = dataclasses.replace(S, time_jump_s=0.5)
    sup = Supervisor(s, T)
    assert sup.admit(meas(1.0, seq=1)) and sup.admit(meas(1.01, seq=2))
    assert not sup.admit(meas(1.4, seq=0))  # a restart: refused
    assert not sup.admit(meas(1.6, seq=3))  # 0.59 s ahead of the clock: a jump
    assert not sup.admit(meas(1.61, seq=4))  # two frames of a new clock: not yet
    assert sup.admit(meas(1.62, seq=5))  # three: the new clock
