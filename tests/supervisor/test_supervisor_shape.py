"""The command's path through the supervisor at its edges, on both engines (the ``engine``
fixture): the move limit's rounding tolerance on each driver, the travel guard's time, a step
without a compute time, a switched-off supervisor, and a refused measurement on its own."""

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
from traction.supervisor import NOT_ADMITTED

STEP = S.a1_max_mm_s2 * T  # the move limit: 4 mm/s a period (both drivers alike here)


@pytest.mark.parametrize("driver", [0, 1])
@pytest.mark.parametrize("past,limited", [(1e-9, False), (3e-9, True), (1.0, True)])
def test_the_move_limit_tolerates_a_rounding_on_each_driver(driver, past, limited):
    """From -4 mm/s (one move limit below 0) a command of ``past`` mm/s is sent as exactly 0:
    short of it by ``past``. 1e-9 mm/s is rounding (no ``move_limited``); more is a limit."""
    assert S.a1_max_mm_s2 == S.a2_max_mm_s2
    sup = Supervisor(S, T, kt_N_per_mm=0.25)
    back, to = [0.0, 0.0], [0.0, 0.0]
    back[driver], to[driver] = -STEP, past
    first = run(sup, [(meas(0.0), est(0.0))], Command(*back))[-1]
    assert (first.u1_mm_s, first.u2_mm_s) == tuple(back) and kinds(sup) == []
    if past == 1.0:  # from rest instead: 5 mm/s, one move limit (4) and 1 mm/s past it
        sup, to[driver] = Supervisor(S, T, kt_N_per_mm=0.25), STEP + past
    sent = run(sup, [(meas(T), est(T))], Command(*to))[-1]
    assert [sent.u1_mm_s, sent.u2_mm_s][driver] == (STEP if past == 1.0 else 0.0)
    assert ("move_limited" in kinds(sup)) == limited


def test_the_travel_guard_is_said_at_the_step_it_acts():
    sup = Supervisor(S, T)
    t = 2.5
    run(sup, [(meas(t, dl_mm=S.dl_max_mm - 0.2), est(t))], Command(4.0, 0.0))
    guard = [e for e in sup.events if e.kind == "travel_guard"]
    assert guard and guard[0].time_s == t


def test_a_step_without_a_compute_time_is_no_overrun():
    """With a deadline of 0.5 s, a step given no compute time is on time; 0.6 s is not."""
    timed = dataclasses.replace(S, deadline_s=0.5)
    sup = Supervisor(timed, T)
    sup.step(0.0, meas(0.0), est(0.0), Command(0.0, 0.0))
    assert "deadline_overrun" not in kinds(sup)
    sup.step(T, meas(T), est(T), Command(0.0, 0.0), compute_s=0.6)
    assert "deadline_overrun" in kinds(sup)


def test_a_supervisor_switched_off_passes_commands_and_holds_for_anything_else():
    """``enabled=False`` (a settings file cannot say it; only ``simulate --without-supervisor``
    does, docs/safety.md): the controller's command goes out unshaped, past the speed limit
    too; an exception or something that is no command gives a hold."""
    sup = Supervisor(dataclasses.replace(S, enabled=False), T)
    fast = Command(2 * S.v1_max_mm_s, 0.0)
    assert sup.step(0.0, meas(0.0), est(0.0), fast) == fast
    for bad in (ValueError("solver"), "garbage", None):
        assert sup.step(T, meas(T), est(T), bad) == Command.hold(), bad


def test_a_refused_measurement_alone_brings_the_drivers_to_rest_within_the_move_limits():
    """``NOT_ADMITTED`` with no condition on (a caller's own refusal): no controller command
    is sent; the drivers slow toward rest by one move limit a period."""
    sup = Supervisor(S, T)
    run(sup, [(meas(k * T), est(k * T)) for k in range(2)], Command(2 * STEP, 0.0))
    assert sup.u_prev == (2 * STEP, 0.0)
    cmd = sup.step(2 * T, meas(2 * T, u1_applied_mm_s=2 * STEP), est(2 * T), NOT_ADMITTED)
    assert (cmd.u1_mm_s, cmd.u2_mm_s) == (STEP, 0.0)


@pytest.mark.parametrize(
    "field,value,words",
    [
        ("Fd_N", math.nan, "non-finite ['F_d']"),
        ("dl_mm", math.inf, "non-finite ['d_l']"),
        ("du_mm", math.nan, "non-finite ['d_u']"),
        ("ts_mm", math.nan, "non-finite ['t_s']"),
        ("dl_mm", S.dl_max_mm + 2.0, "out of range ['d_l']"),
        ("du_mm", S.du_min_mm - 2.0, "out of range ['d_u']"),
    ],
)
def test_an_invalid_sensor_is_named_in_the_cause(field, value, words):
    """The operator reads which sensor failed: the cause names it as the protocol does."""
    sup = Supervisor(S, T)
    run(sup, [(meas(0.0, **{field: value}), est(0.0))], Command(0.0, 0.0))
    said = [e.message for e in sup.events if e.kind == "sensor_invalid"]
    assert said and said[0].startswith(words), said
