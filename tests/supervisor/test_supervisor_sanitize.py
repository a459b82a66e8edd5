"""What the supervisor makes of fields that are not numbers, and of a step whose time is not
one: every field becomes a plain number (NaN, or an int field's neutral value: no sequence,
no camera frame, no flags), is named, and the step goes on at the best time it has."""

import dataclasses
import math
from fractions import Fraction

import numpy as np
import pytest

from tests import factories
from tests.supervisor.test_supervisor import HOLD, T, est, meas
from tests.supervisor.test_supervisor_cable import ENGINES
from traction.supervisor import SupervisorSettings, make_supervisor, sanitize_measurement
from traction.supervisor.sanitize import _EST_REALS, _MEAS_REALS, sanitize_estimate


@pytest.mark.parametrize("field,neutral", [("seq", 0), ("cam_frame_id", -1), ("flags", 0)])
@pytest.mark.parametrize("value", ["7", None, 2.5, math.nan, True, 2**53 + 1])
def test_a_whole_field_that_is_not_one_is_named_and_neutral(field, neutral, value):
    m, bad = sanitize_measurement(factories.measurement(**{field: value}))
    assert bad == [field] and getattr(m, field) == neutral and type(getattr(m, field)) is int


@pytest.mark.parametrize("field", ["cam_frame_id", "flags"])
def test_a_whole_field_of_another_numeric_type_is_its_int(field):
    for value, want in ((np.int64(12), 12), (12.0, 12), (Fraction(24, 2), 12), (-(2**53), -(2**53)),
                        (np.int64(-(2**53)), -(2**53)), (float(2**53), 2**53)):  # fmt: skip
        m, bad = sanitize_measurement(factories.measurement(**{field: value}))
        assert bad == [] and getattr(m, field) == want and type(getattr(m, field)) is int


@pytest.mark.parametrize("name", _MEAS_REALS)
def test_a_measurement_field_that_is_not_a_real_is_nan_and_named(name):
    base = factories.measurement(0.0)
    m, bad = sanitize_measurement(dataclasses.replace(base, **{name: "1.0"}))
    assert bad == [name] and math.isnan(getattr(m, name))
    # a real of another type is that float, unnamed, and the rest untouched
    m, bad = sanitize_measurement(dataclasses.replace(base, **{name: np.float32(0.5)}))
    assert bad == [] and getattr(m, name) == 0.5 and type(getattr(m, name)) is float


def test_a_measurement_of_plain_numbers_is_returned_as_it_is():
    m = factories.measurement(1.0, Fd_N=0.3)
    assert sanitize_measurement(m) == (m, []) and sanitize_measurement(m)[0] is m
    e = factories.estimate(1.0, Fp_N=0.3)
    assert sanitize_estimate(e) == (e, []) and sanitize_estimate(e)[0] is e


@pytest.mark.parametrize("name", _EST_REALS)
def test_an_estimate_field_that_is_not_a_real_is_nan_and_named_as_the_estimates(name):
    e, bad = sanitize_estimate(factories.estimate(**{"du_mm": 0.0, name: None}))
    assert bad == [f"estimate.{name}"] and math.isnan(getattr(e, name))
    e, bad = sanitize_estimate(factories.estimate(**{"du_mm": 0.0, name: 3}))
    assert bad == [] and getattr(e, name) == 3.0 and type(getattr(e, name)) is float


@pytest.mark.parametrize("value", [1, "yes", None, np.bool_(True)])
def test_an_estimates_health_that_is_not_a_bool_is_unhealthy(value):
    e, bad = sanitize_estimate(factories.estimate(healthy=value))
    assert bad == ["estimate.healthy"] and e.healthy is False
    e, bad = sanitize_estimate(factories.estimate(healthy=True))
    assert bad == [] and e.healthy is True


@pytest.mark.parametrize("engine", ENGINES)
def test_the_fields_that_were_not_numbers_are_named_in_the_invalid_sensor_event(engine):
    sup = make_supervisor(SupervisorSettings(), T, engine=engine)
    m = meas(0.0, dl_mm="x")
    sup.step(0.0, m, est(0.0, Fs_N=None), HOLD)
    (ev,) = [e for e in sup.pop_events() if e.kind == "sensor_invalid"]
    assert "dl_mm" in ev.message and "estimate.Fs_N" in ev.message


@pytest.mark.parametrize("engine", ENGINES)
def test_a_step_whose_time_is_not_a_number_takes_the_measurements_then_the_last(engine):
    sup = make_supervisor(SupervisorSettings(), T, engine=engine)
    over = est(0.0, Fg_N=5.0)  # every step starts Fg_over_limit at its own time, once cleared
    sup.step(0.5, meas(0.5), est(0.5), HOLD)
    assert sup.t_admitted == 0.5
    for t in (math.nan, None, "soon", math.inf):
        sup.reset()
        sup.step(t, meas(1.25), over, HOLD)  # the measurement's time
        (ev,) = [e for e in sup.pop_events() if e.kind == "Fg_over_limit"]
        assert ev.time_s == 1.25 and sup.t_admitted == 1.25, t
    sup.reset()
    sup.step(0.75, meas(0.75), est(0.75), HOLD)
    nan_m = dataclasses.replace(meas(1.0), time_s=math.nan)
    sup.step(math.nan, nan_m, over, HOLD)  # neither: the last step's time
    (ev,) = [e for e in sup.pop_events() if e.kind == "Fg_over_limit"]
    assert ev.time_s == 0.75 and sup.t_admitted == 0.75
