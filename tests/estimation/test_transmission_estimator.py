"""The transmission-aware estimator: on the drawings' instrument it is the observer; bad
sensor values give an unhealthy estimate, never an exception, and it recovers."""

import math

import numpy as np
import pytest

from traction.contracts import Measurement
from traction.estimation import make_estimator
from traction.model.params import ModelParams


def _replay(log):
    t = np.asarray(log["t_s"])
    return [
        Measurement(
            float(t[k]),
            int(log["seq"][k]),
            float(log["Fd_N"][k]),
            float(log["ts_mm"][k]),
            int(log["cam_frame_id"][k]),
            float(t[k] - log["cam_age_s"][k]),
            float(log["dl_mm"][k]),
            float(log["du_mm"][k]),
        )
        for k in range(len(t))
    ]


def test_on_the_drawings_instrument_it_is_the_observer():
    """bench_ideal (no sheath, play or calibration error) with the nominal calibration: the
    two estimators' F_p and F_g agree to a few mN, and the stated bound holds the truth."""
    from traction.run import RigSpec, assemble

    rig = assemble(RigSpec(plant="bench_ideal", controller="pid+observer", seed=2, duration_s=10.0))
    log = rig.run()
    ms = _replay(log)
    model = rig.model
    obs = make_estimator("observer", model)
    tra = make_estimator("transmission", model)  # the drawings: TransmissionParams.nominal
    a = [obs.update(m) for m in ms]
    b = [tra.update(m) for m in ms]
    t = np.asarray(log["t_s"])
    w = t > 2.0
    for f in ("Fp_N", "Fg_N"):
        x = np.array([getattr(e, f) for e in a])[w]
        y = np.array([getattr(e, f) for e in b])[w]
        assert np.sqrt(np.mean((x - y) ** 2)) < 0.005, f
    true = np.asarray(log["Fp_true_N"])[w]
    est = np.array([e.Fp_N for e in b])[w]
    bound = np.array([e.Fp_bound_N for e in b])[w]
    assert np.mean(np.abs(est - true) <= bound) >= 0.95


def test_bad_values_are_unhealthy_and_it_recovers():
    e = make_estimator("transmission", ModelParams())
    good = Measurement(0.0, 0, 0.5, 0.1, 0, 0.0, 0.0, 0.2)
    assert e.update(good).healthy
    for bad in (
        Measurement(0.01, 1, math.nan, 0.1, 0, 0.0, 0.0, 0.2),
        Measurement(0.02, 2, 0.5, 0.1, 0, 0.0, math.inf, 0.2),
        Measurement(math.nan, 3, 0.5, 0.1, 0, 0.0, 0.0, 0.2),
    ):
        est = e.update(bad)
        assert not est.healthy and est.problem
    est = e.update(Measurement(0.04, 4, 0.5, 0.1, 1, 0.03, 0.0, 0.2))
    assert est.healthy and math.isfinite(est.Fp_N) and math.isfinite(est.Fp_bound_N)


def test_a_tare_is_the_mean_of_its_readings_and_a_tare_of_none_keeps_the_zero():
    from traction.estimation.tare import Tare

    tare = Tare()
    assert math.isnan(tare.age(3.0))  # no tare yet
    tare.begin()
    for fd in (0.1, math.nan, 0.3):
        tare.sample(fd)
    assert tare.end(2.0) == (pytest.approx(0.2), 2)
    assert tare.age(3.5) == pytest.approx(1.5)
    tare.sample(9.0)  # outside a tare: not counted
    tare.begin()
    assert tare.end(4.0) == (pytest.approx(0.2), 0)  # nothing read: the zero it had
    assert tare.age(4.0) == pytest.approx(2.0)
