"""The transmission-aware estimator's edges that exact binary numbers reach: its sliding
window before the clock has advanced, a motion of exactly ``slide_mm``, a driver exactly at
the at-start limit; and the spring guide's memory while the cable slides on an edge."""

from __future__ import annotations

import math

import pytest

from tests.estimation.test_transmission_edges import _estimator
from tests.estimation.test_zero_and_tare import meas
from traction.model.transmission import spring_elastic

EXACT = dict(sheath_k_N_per_mm=1e9, gauge_zero_N=0.0, backlash_upper_mm=0.0)


def test_before_the_clock_advances_the_window_is_one_step():
    """Three readings stamped alike (the period unknown yet): the cable creeping 0.6
    slide_mm a reading has not slid over the one step the window has then."""
    e = _estimator({"slide_window_s": 0.1, "slide_mm": 0.001}, **EXACT)
    for k in range(3):
        e.update(meas(1.0, 0.4, ts=0.3, frame=-1, du=0.0006 * k))
        assert e.sliding == 0, k


def test_a_motion_of_exactly_slide_mm_is_not_sliding():
    """F_d 0 (so x = d_u exactly) and slide_mm 2^-10: a step of exactly 2^-10 mm over the
    one-period window is not more than slide_mm; the next double above it is."""
    for step, slides in ((2.0**-10, 0), (math.nextafter(1.0 + 2.0**-10, 2.0) - 1.0, 1)):
        e = _estimator({"slide_window_s": 0.01, "slide_mm": 2.0**-10}, **EXACT)
        e.update(meas(1.0, 0.0, ts=0.3, frame=-1, du=1.0))
        e.update(meas(1.01, 0.0, ts=0.3, frame=-1, du=1.0 + step))
        assert e.sliding == slides, step


def test_a_driver_exactly_at_the_at_start_limit_is_not_at_the_start():
    """No play: the limit is max(0, 0.005) + 1e-3 = 0.006 mm from where the driver started.
    A frame at rest there does not correct the zero; one a hair inside does."""
    for du, corrected in ((0.006, 0), (math.nextafter(0.006, 0.0), 1)):
        e = _estimator(**EXACT)
        e.update(meas(1.0, 0.0, ts=0.3, frame=-1, du=0.0))
        e.update(meas(1.01, 0.0, ts=0.0, frame=7, du=du))
        assert e.zero_updates == corrected, du


def test_the_spring_guide_follows_the_prediction_with_the_force_on_its_edge():
    """As with the band's middle (test_transmission_edges), now with the cable sliding
    proximally at a steady speed, F_j on the low edge: h_k - h_(k-1) = k_h (t_s(k-1) -
    t_s(k-2)), the prediction made with the edge's force, not the band's middle."""
    e = _estimator({"sheath": "direction"}, spring_hyst_N=100.0, spring_hyst_k_N_per_mm=50.0)
    c = e.calibration
    kh = c["spring_hyst_k_N_per_mm"]
    hs, ts, sliding = [], [], []
    for k in range(60):
        ts_read = 0.3 + 0.05 * math.sin(0.3 * k)
        est = e.update(meas(1.0 + 0.01 * k, 0.4, ts=ts_read, du=0.01 * k))
        hs.append(est.Fs_N - spring_elastic(est.ts_mm, c["ks_N_per_mm"], c["spring_n_per_mm"]))
        ts.append(est.ts_mm)
        sliding.append(e.sliding)
    assert all(s == 1 for s in sliding[2:])
    for k in range(3, 60):
        assert hs[k] - hs[k - 1] == pytest.approx(kh * (ts[k - 1] - ts[k - 2]), abs=1e-9), k
