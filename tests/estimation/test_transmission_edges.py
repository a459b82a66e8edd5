"""The transmission-aware estimator at its edges: the sheath's sliding direction in every mode,
an estimate it cannot form, the bound over the whole band and its growth with each
uncertainty, the sliding window's length, the spring guide's memory, and when the camera
stream counts as stale (here and in the observer)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from tests.estimation.test_zero_and_tare import _calibration, meas
from traction.contracts import Measurement
from traction.estimation import make_estimator
from traction.model.params import ModelParams
from traction.model.transmission import spring_elastic

FRICTION = dict(sheath_mu_theta=0.2, sheath_coulomb_N=0.05, gauge_gain=1.0)


def _estimator(settings=None, **values):
    c = _calibration(**{**FRICTION, **values})
    return make_estimator("transmission", ModelParams(), settings=settings, calibration=c)


def test_in_play_mode_sliding_is_plus_one_on_the_low_edge_and_minus_one_on_the_high():
    """The module's convention: the gauge rising past the band about a held F_j (the proximal
    end pulling harder than the sheath holds), the cable slides proximally, +1, F_j on the
    low edge; falling past it, distally, -1, on the high edge; the band still: stuck, 0."""
    e = _estimator({"sheath": "play"})
    seen = []
    Fd = 0.4
    for k in range(80):
        if 10 <= k < 25:
            Fd += 0.05
        elif 35 <= k < 65:
            Fd -= 0.05
        e.update(meas(1.0 + 0.01 * k, Fd, ts=0.3))
        seen.append((e.sliding, e.Fj_N, e.band_N))
    s, Fj, (lo, _) = seen[24]
    assert s == +1 and Fj == pytest.approx(lo), seen[24]
    s, Fj, (_, hi) = seen[64]
    assert s == -1 and Fj == pytest.approx(hi), seen[64]
    for k in (5, 30, 79):  # the gauge still: the cable stuck where it slid last
        assert seen[k][0] == 0, (k, seen[k])
    assert seen[79][1] == seen[65][1] == pytest.approx(seen[64][2][1])  # held on that edge


@pytest.mark.parametrize("mode", ["play", "direction"])
def test_the_sliding_direction_names_the_edge_the_force_is_on(mode):
    """In every mode and state: +1 with F_j on the low edge, -1 on the high one."""
    e = _estimator({"sheath": mode})
    n = {+1: 0, -1: 0}
    for k in range(200):
        Fd = 0.4 + 0.3 * math.sin(0.05 * k)
        du = 0.02 * math.sin(0.031 * k + 1.0)
        e.update(meas(1.0 + 0.01 * k, Fd, ts=0.3, du=du))
        lo, hi = e.band_N
        if e.sliding:
            n[e.sliding] += 1
            assert e.Fj_N == pytest.approx(lo if e.sliding > 0 else hi), (k, e.sliding)
    assert n[+1] > 5 and n[-1] > 5, n


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.filterwarnings(
    "ignore:invalid value encountered:RuntimeWarning"
)  # (1e308 N, on purpose)
def test_an_estimate_it_cannot_form_is_nan_in_every_force_and_position():
    e = _estimator()
    e.update(meas(0.0, 0.4))
    bad = e.update(Measurement(0.01, 1, math.nan, 0.3, 1, 0.01, 0.0, 0.0))
    assert not bad.healthy and bad.problem == "non-finite F_d"
    for f in ("Fg_N", "Fp_N", "Fs_N", "dp_mm", "ts_mm"):
        v = getattr(bad, f)
        assert isinstance(v, float) and math.isnan(v), f
    # every input finite, the forces not: a gauge reading at a double's range (the band
    # through the friction's inverse overflows), or a driver there (the spring's force does)
    for k, (Fd, du) in enumerate([(1.7e308, 0.0), (1e308, 0.0), (0.4, 1e308)]):
        f = make_estimator("transmission", ModelParams(), calibration=e.calibration)
        f.update(meas(0.0, 0.4))
        huge = f.update(Measurement(0.01, 1, Fd, 0.3, 1, 0.01, 0.0, du))
        assert not huge.healthy and huge.problem == "no finite estimate", (k, huge)
        for name in ("Fg_N", "Fp_N", "Fs_N", "ts_mm"):
            assert math.isnan(getattr(huge, name)), (k, name)
        assert math.isfinite(f.Fj_N), k  # what it held stays a number
        if k == 0:  # refused before any state moved: the next sane reading is read
            assert f.update(meas(0.02, 0.4)).healthy


def _at_edge(direction):
    """The default sheath mode with the driver moving ``direction`` (+1 proximal): F_j on
    that edge; every uncertainty but the friction's zero."""
    e = _estimator(**{k: 0.0 for k in ("u_gauge_zero_N", "u_gauge_gain", "u_G")})
    du = 0.0
    for k in range(30):
        du += direction * 0.002 if k >= 10 else 0.0
        est = e.update(meas(1.0 + 0.01 * k, 0.4, ts=0.3, du=du))
    return e, est


@pytest.mark.parametrize("direction", [+1, -1])
def test_the_bound_spans_the_whole_band_whichever_edge_the_force_is_on(direction):
    e, est = _at_edge(direction)
    lo, hi = e.band_N
    assert e.sliding == direction and e.Fj_N == pytest.approx(lo if direction > 0 else hi)
    G = e.calibration["G"]
    assert est.Fg_bound_N >= G * (hi - lo) > 0.0
    assert est.Fp_bound_N >= hi - lo


@pytest.mark.parametrize(
    "u",
    ["u_G", "u_gauge_gain", "u_gauge_zero_N", "u_sheath_coulomb_N", "u_sheath_mu_theta",
     "u_ks_N_per_mm", "u_spring_n_per_mm", "u_camera_offset_mm"],
)  # fmt: skip
def test_each_uncertainty_widens_the_bound_on_a_loaded_cable(u):
    """A property of any honest bound: a wider calibrated uncertainty never narrows it. At a
    2 N pull through a frictional sheath (F_j far from zero), each uncertainty at 0.02 and at
    0.04 (its unit's), the others as calibrated."""

    def bound(x):
        e = _estimator(**{u: x})
        for k in range(20):
            est = e.update(meas(0.01 * k, 2.0, ts=0.6))
        return est.Fg_bound_N, est.Fp_bound_N

    (g1, p1), (g2, p2) = bound(0.02), bound(0.04)
    assert g2 >= g1 and p2 >= p1 and (g2 > g1 or p2 > p1), (u, g1, g2, p1, p2)


@pytest.mark.parametrize("window_periods, slides", [(1, False), (2, True)])
def test_sliding_is_judged_over_the_window(window_periods, slides):
    """The cable creeping 0.6 slide_mm a period: over one period it has not slid; over a
    window of two it has (the window's periods counted at the clock's first step)."""
    s = {"slide_window_s": 0.01 * window_periods, "slide_mm": 0.001}
    e = _estimator(s, sheath_k_N_per_mm=1e9)  # (the proximal stretch constant: x = d_u)
    for k in range(20):
        e.update(meas(1.0 + 0.01 * k, 0.4, ts=0.3, du=0.0006 * k))
    assert (e.sliding != 0) is slides


def test_the_window_counts_periods_of_the_clocks_first_step():
    """A first step of 10 ms, then 20 ms steps: a 20 ms window is two samples (the first
    step's), so the same creep slides."""
    e = _estimator({"slide_window_s": 0.02, "slide_mm": 0.001}, sheath_k_N_per_mm=1e9)
    times = [1.0] + [1.01 + 0.02 * k for k in range(20)]
    for k, t in enumerate(times):
        e.update(meas(t, 0.4, ts=0.3, du=0.0006 * k))
    assert e.sliding == 1


def test_a_still_grasp_leaves_the_spring_guide_relaxed():
    """No motion, no hysteresis: through 50 periods of the same readings (no camera frame to
    correct the spring's prediction) F_s stays the calibrated spring's elastic force at t_s,
    from the first estimate on, in each sheath mode."""
    for mode in ("middle", "play", "direction"):
        e = _estimator({"sheath": mode}, spring_hyst_N=0.5, spring_hyst_k_N_per_mm=50.0)
        c = e.calibration
        for k in range(50):
            est = e.update(meas(1.0 + 0.01 * k, 0.4, ts=0.3, frame=-1))
            Fs0 = spring_elastic(est.ts_mm, c["ks_N_per_mm"], c["spring_n_per_mm"])
            assert est.Fs_N == pytest.approx(Fs0, abs=1e-12), (mode, k)


def test_the_spring_guide_follows_the_predicted_travel_of_the_spring():
    """With a guide far from its stop, h moves by k_h times the change of the spring's
    travel predicted at loop rate: the last frame's corrected t_s carried forward by the
    driver's step (no play here, F_j steady: the gauge reads the same). With the driver at
    a constant speed that is h_k - h_(k-1) = k_h (t_s(k-1) - t_s(k-2)). Camera frames that
    disagree with the prediction move both coefficients of t_s, and with them h."""
    e = _estimator({"sheath": "middle"}, spring_hyst_N=100.0, spring_hyst_k_N_per_mm=50.0)
    c = e.calibration
    assert c["backlash_upper_mm"] == 0.0
    kh = c["spring_hyst_k_N_per_mm"]
    hs, ts = [], []
    for k in range(60):
        ts_read = 0.3 + 0.05 * math.sin(0.3 * k)  # what the camera reads: not the model's
        est = e.update(meas(1.0 + 0.01 * k, 0.4, ts=ts_read, du=0.001 * k))
        hs.append(est.Fs_N - spring_elastic(est.ts_mm, c["ks_N_per_mm"], c["spring_n_per_mm"]))
        ts.append(est.ts_mm)
    for k in range(2, 60):
        assert hs[k] - hs[k - 1] == pytest.approx(kh * (ts[k - 1] - ts[k - 2]), abs=1e-9), k
    assert sum(abs(ts[k] - ts[k - 1] - 0.001) > 1e-4 for k in range(1, 60)) > 10


@pytest.mark.parametrize("name", ["transmission", "observer"])
def test_the_stream_is_stale_after_more_than_stale_frames_periods(name):
    """3 frame periods at 32 Hz (0.09375 s, exact in binary) after the last new frame: not
    yet stale at that age, stale past it; the problem says how old the last frame is."""
    s = {"camera_rate_hz": 32.0, "stale_frames": 3.0}
    e = make_estimator(name, ModelParams(), settings=s)
    e.update(meas(0.25, 0.4, frame=1))
    at = e.update(meas(0.25 + 0.09375, 0.4, frame=1))
    assert not e.stale and at.problem == ""
    past = e.update(meas(math.nextafter(0.25 + 0.09375, 1.0), 0.4, frame=1))
    assert e.stale and past.problem == "camera stream stale: no new frame for 0.094 s"
    later = e.update(meas(0.5, 0.4, frame=1))
    assert later.problem == "camera stream stale: no new frame for 0.250 s"


def test_settings_of_another_sheath_mode_are_refused():
    with pytest.raises(Exception, match="sheath"):
        _estimator({"sheath": "sideways"})
    assert dataclasses.is_dataclass(_estimator().settings)
