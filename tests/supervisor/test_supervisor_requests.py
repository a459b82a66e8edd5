"""The operator's requests, the events that clear a condition, what a supervisor says of
itself, and the sanitizer's whole-number range: on both engines (the ``engine`` fixture)."""

import dataclasses
import json
import math

import numpy as np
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
from traction.supervisor import SupervisorSettings, sanitize_measurement
from traction.supervisor.sanitize import WHOLE_MAX

PULL = [(meas(k * T), est(k * T, Fp_N=1.0, dp_mm=2.0 + 0.01 * k)) for k in range(20)]
GONE = [(meas(0.2 + k * T), est(0.2 + k * T, Fp_N=0.1, dp_mm=2.2)) for k in range(10)]


def test_after_an_abort_the_tissue_leaving_the_jaws_is_no_lost_grasp():
    sup = Supervisor(S, T)
    run(sup, PULL + GONE)
    assert "grasp_lost" in kinds(sup)  # the same collapse without an abort is a loss
    sup = Supervisor(S, T)
    run(sup, PULL)
    sup.request(0.195, "operator_abort", True, "abort by test")
    run(sup, GONE)
    ev = kinds(sup)
    assert "operator_abort" in ev and "grasp_lost" not in ev
    assert sup.mode == "release" and sup.letting_go is True
    sup = Supervisor(S, T)  # a pause is no abort: it lets nothing go
    run(sup, PULL)
    sup.request(0.195, "operator_pause", True)
    assert sup.letting_go is False


def test_a_cleared_request_is_a_supervisor_event_saying_how_long_it_was_on():
    sup = Supervisor(S, T)
    run(sup, PULL[:5])
    sup.request(0.1, "operator_pause", True, "pause by test")
    sup.request(0.35, "operator_pause", False)
    ev = {e.kind: e for e in sup.pop_events()}
    on, off = ev["operator_pause"], ev["operator_pause_cleared"]
    assert on.source == off.source == "supervisor"
    assert on.message.startswith("pause by test -> ") and on.data["cause"] == "pause by test"
    assert off.time_s == pytest.approx(0.35)
    assert off.message == "operator_pause cleared after 0.250 s"


def test_a_condition_clearing_says_how_long_it_lasted():
    sup = Supervisor(S, T)
    old = S.camera_stale_s + 0.05
    steps = [(meas(k * T, cam_time_s=k * T - old), est(k * T)) for k in range(3)]
    steps += [(meas(k * T, cam_time_s=k * T - 0.05), est(k * T)) for k in range(3, 200)]
    run(sup, steps)
    ev = {e.kind: e for e in sup.pop_events()}
    on, off = ev["camera_stale"], ev["camera_stale_cleared"]
    assert off.source == "supervisor" and off.data == {}
    lasted = float(off.message.split(" after ")[1].removesuffix(" s"))
    assert lasted == pytest.approx(off.time_s - on.time_s, abs=1e-3) and lasted > 0


@pytest.mark.parametrize(
    "t,name,match",
    [
        (0.0, "operator_jump", r"'operator_jump' is not a request; known: \('operator_pause'"),
        (math.nan, "operator_pause", r"'operator_pause' at t = nan: expected a finite time"),
        (math.inf, "operator_abort", r"'operator_abort' at t = inf: expected a finite time"),
        (None, "operator_pause", r"at t = None: expected a finite time"),
        ("soon", "operator_pause", r"at t = 'soon': expected a finite time"),
    ],
)
def test_a_bad_request_is_refused_naming_what_is_wrong(t, name, match):
    sup = Supervisor(S, T)
    with pytest.raises(ValueError, match=match):
        sup.request(t, name, True)
    assert sup.pop_events() == [] and sup.mode == "normal"


def test_a_supervisor_describes_its_settings_and_engine(engine):  # noqa: F811
    fast = dataclasses.replace(S, Fp_max_N=2.5)
    d = json.loads(json.dumps(Supervisor(fast, T).describe()))
    assert set(d) == {"supervisor", "engine"} and d["engine"] == engine
    assert d["supervisor"]["Fp_max_N"] == 2.5
    assert set(d["supervisor"]) == {f.name for f in dataclasses.fields(S)}  # every setting


def test_sanitized_makes_numbers_of_a_measurement_never_admitted():
    sup = Supervisor(S, T)
    m = dataclasses.replace(meas(0.0), Fd_N=np.float32(1.0), ts_mm="0.3", seq=np.int64(7))
    s = sup.sanitized(m)  # before any admit()
    assert type(s.Fd_N) is float and s.Fd_N == 1.0
    assert math.isnan(s.ts_mm) and type(s.seq) is int and s.seq == 7
    assert sup.admit(meas(0.0))
    s = sup.sanitized(m)  # another measurement than the one admitted
    assert s.Fd_N == 1.0 and math.isnan(s.ts_mm)


@pytest.mark.parametrize("sign", [1, -1])
def test_a_whole_field_holds_up_to_2_to_the_53_either_way(sign):
    edge = sign * WHOLE_MAX
    for v in (np.int64(edge), float(edge)):
        m, bad = sanitize_measurement(dataclasses.replace(meas(0.0), seq=v))
        assert bad == [] and m.seq == edge and type(m.seq) is int
    m, bad = sanitize_measurement(dataclasses.replace(meas(0.0), seq=np.int64(edge + sign)))
    assert bad == ["seq"] and m.seq == 0
    assert SupervisorSettings() == S
