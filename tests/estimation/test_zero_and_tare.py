"""The gauge's zero in every estimator: a tare takes it off (the estimate of a reading after a
tare of z is the untared estimate of the reading less z), and the transmission-aware
estimator's zero state follows its closed forms: a random walk's prediction at the calibrated
drift, and n corrections at rest as one batch in information form (issue 32, from the
mutation run: these paths had no test of their own)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from traction.contracts import Measurement
from traction.estimation import make_estimator
from traction.model.params import ModelParams
from traction.model.transmission import SPRING_FIT_RANGE_MM, TransmissionParams


def meas(t, Fd, ts=0.3, frame=None, du=0.0, dl=0.0):
    """A reading at ``t``; a new camera frame each call unless ``frame`` says otherwise."""
    fid = int(round(t * 1000)) if frame is None else frame
    return Measurement(t, fid, Fd, ts, fid, t, dl, du)


@pytest.mark.parametrize("name", ["paper", "observer", "compensated", "transmission"])
def test_a_tare_of_z_makes_every_reading_read_as_the_reading_less_z(name):
    params = ModelParams()
    z = 0.137
    tared, plain = make_estimator(name, params), make_estimator(name, params)
    tared.tare_begin(0.0)
    for k in range(10):  # jaws open and still: the gauge reads its zero, z (no frame yet)
        tared.update(meas(0.01 * k, z, ts=0.0, frame=-1))
        plain.update(meas(0.01 * k, 0.0, ts=0.0, frame=-1))
    zero, n = tared.tare_end(0.1)
    assert (zero, n) == (pytest.approx(z), 10)
    for k in range(10, 60):  # then a grasp: the gauge reads the force plus z
        Fd = 0.02 * (k - 10)
        ts = 0.05 + 0.002 * (k - 10)  # the spring compressed (no frame at rest)
        a = tared.update(meas(0.01 * k, Fd + z, ts=ts))
        b = plain.update(meas(0.01 * k, Fd, ts=ts))
        for f in ("Fg_N", "Fp_N", "Fs_N", "ts_mm", "dp_mm"):
            assert getattr(a, f) == pytest.approx(getattr(b, f), abs=1e-9), (f, k)
        assert a.zero_age_s == pytest.approx(0.01 * k - 0.1)  # the tare's age
    assert math.isnan(plain.update(meas(1.0, 0.0)).zero_age_s) or name == "transmission"


def _calibration(**values):
    nominal = TransmissionParams.nominal(ModelParams())
    unc = dict(nominal.uncertainty)
    for k in [k for k in values if k.startswith("u_")]:
        unc[k[2:]] = values.pop(k)
    return dataclasses.replace(nominal, values={**nominal.values, **values}, uncertainty=unc)


def test_the_zero_walks_at_the_calibrated_drift_and_its_variance_grows_with_its_square():
    """No frame at rest: the zero is predicted, z0 + rate * dt, with variance
    (u_z / 2)^2 + (u_rate / 2 * dt)^2 (the uncertainties are 95 % half-widths)."""
    c = _calibration(gauge_zero_N=0.05, gauge_drift_N_per_s=0.01, u_gauge_zero_N=0.02,
                     u_gauge_drift_N_per_s=0.004)  # fmt: skip
    e = make_estimator("transmission", ModelParams(), calibration=c)
    first = e.update(meas(2.0, 0.5, ts=1.0))  # a run whose clock starts at 2 s
    assert (e.zero_N, e.zero_var_N2, first.zero_age_s) == (0.05, pytest.approx(1e-4), 0.0)
    for k in range(1, 1001):
        est = e.update(meas(2.0 + 0.01 * k, 0.5, ts=1.0))  # the spring compressed: no rest
    assert e.zero_N == pytest.approx(0.05 + 0.01 * 10.0)
    assert e.zero_var_N2 == pytest.approx(1e-4 + (0.002 * 10.0) ** 2)
    assert est.zero_age_s == pytest.approx(10.0) and e.zero_updates == 0
    # the zero's part of the bound grows with it: wider than with a drift known exactly
    c0 = _calibration(gauge_zero_N=0.05, gauge_drift_N_per_s=0.01, u_gauge_zero_N=0.02,
                      u_gauge_drift_N_per_s=0.0)  # fmt: skip
    known = make_estimator("transmission", ModelParams(), calibration=c0)
    for k in range(0, 1001):
        ref = known.update(meas(2.0 + 0.01 * k, 0.5, ts=1.0))
    assert ref.Fp_N == pytest.approx(est.Fp_N) and ref.Fg_N == pytest.approx(est.Fg_N)
    assert est.Fg_bound_N > ref.Fg_bound_N and est.Fp_bound_N > ref.Fp_bound_N


def test_corrections_at_rest_are_the_batch_estimate_in_information_form():
    """Frames with the spring at rest and the jaws open each measure the zero with the
    sheath's band as a uniform error (variance F_c^2 / 3 at the gauge, gain^2 times that)
    plus the gauge's noise. With no drift, n of them give the batch posterior:
    1/P = 1/P0 + n/r, z = P (z0/P0 + n z_read / r)."""
    c = _calibration(gauge_zero_N=0.05, sheath_coulomb_N=0.04, spring_hyst_N=0.02,
                     gauge_gain=1.1, u_gauge_zero_N=0.02, u_gauge_drift_N_per_s=0.0)  # fmt: skip
    e = make_estimator("transmission", ModelParams(), calibration=c)
    P0, r = 0.01**2, (0.06**2 / 3.0) * 1.1**2 + e.settings.gauge_noise_N**2
    z_read = 0.2
    for n in range(1, 31):
        est = e.update(meas(0.01 * n, z_read, ts=0.0))  # a new frame at rest each period
        info = 1.0 / P0 + n / r
        assert e.zero_var_N2 == pytest.approx(1.0 / info, rel=1e-9), n
        assert e.zero_N == pytest.approx((0.05 / P0 + n * z_read / r) / info, rel=1e-9), n
        assert e.zero_updates == n and est.zero_age_s == 0.0  # measured just now
    # a frame with the spring compressed measures nothing
    e.update(meas(0.5, z_read, ts=0.5))
    assert e.zero_updates == 30


def test_a_tare_sets_the_zero_and_its_variance_and_a_tare_of_nothing_keeps_them():
    c = _calibration(sheath_coulomb_N=0.04, spring_hyst_N=0.02, gauge_gain=1.1)
    e = make_estimator("transmission", ModelParams(), calibration=c)
    e.update(meas(0.0, 0.3, ts=1.0))
    e.tare_begin(0.0)
    for k in range(1, 11):
        e.update(meas(0.01 * k, 0.3, ts=1.0))
    assert e.tare_end(0.1) == (pytest.approx(0.3), 10)
    band = (0.06**2 / 3.0) * 1.1**2  # a bias the mean does not take out; the noise's mean
    assert e.zero_N == pytest.approx(0.3)
    assert e.zero_var_N2 == pytest.approx(band + e.settings.gauge_noise_N**2 / 10)
    assert e.zero_updates == 1
    assert e.update(meas(0.6, 0.3, ts=1.0)).zero_age_s == pytest.approx(0.5)
    e.tare_begin(0.6)
    assert e.tare_end(0.7)[1] == 0  # no reading: nothing changes
    assert (e.zero_N, e.zero_updates) == (pytest.approx(0.3), 1)
    e.tare_begin(0.7)
    e.update(meas(0.75, 0.25, ts=1.0))
    assert e.tare_end(0.8) == (pytest.approx(0.25), 1) and e.zero_updates == 2


def test_the_sheath_direction_reads_the_cables_motion_over_its_window():
    """Through a sheath with friction the jaw-side force is on the band's edge the cable
    slides towards: moving proximally (d_u rising) the low edge, sliding +1; distally the
    high edge, -1; still, it keeps its force inside the band, 0. Sliding lasts exactly while
    the move is inside the window of slide_window_s (0.1 s: 10 periods, 11 samples)."""
    from traction.model.transmission import jaw_band

    c = _calibration(sheath_mu_theta=0.2, sheath_coulomb_N=0.05, gauge_gain=1.0)
    e = make_estimator("transmission", ModelParams(), calibration=c)
    Fd = 0.4
    lo, hi = jaw_band(Fd, 0.2, e.Fc_seal_N)
    seen = []
    du = 0.0
    for k in range(30):  # (a run whose clock starts at 5 s: the period is a difference)
        if k == 5:
            du += 0.002  # one step of the driver, then still
        e.update(meas(5.0 + 0.01 * k, Fd, ts=0.3, du=du))
        seen.append((e.sliding, e.Fj_N))
    assert seen[0][0] == 0 and seen[0][1] == pytest.approx(0.5 * (lo + hi))  # the middle first
    assert all(s == 1 and f == pytest.approx(lo) for s, f in seen[5:15]), seen[4:16]
    assert all(s == 0 and f == pytest.approx(lo) for s, f in seen[15:]), seen[14:17]  # stuck there
    assert e.band_N == (pytest.approx(lo), pytest.approx(hi))
    for k in range(30, 45):  # back: the driver returns, the cable slides distally
        e.update(meas(5.0 + 0.01 * k, Fd, ts=0.3, du=du - 0.001 * (k - 29)))
    assert e.sliding == -1 and e.Fj_N == pytest.approx(jaw_band(Fd, 0.2, e.Fc_seal_N)[1])


def test_the_seal_and_the_guide_share_the_friction_as_calibrated():
    """A calibration resolves the two frictions' sum; the spring guide gets its own
    calibrated hysteresis where there is one, else guide_share of the sum."""
    both = _calibration(sheath_coulomb_N=0.05, spring_hyst_N=0.02)
    e = make_estimator("transmission", ModelParams(), calibration=both)
    assert (e.H_guide_N, e.Fc_seal_N) == (pytest.approx(0.02), pytest.approx(0.05))
    e = make_estimator(
        "transmission", ModelParams(), calibration=_calibration(sheath_coulomb_N=0.05)
    )
    share = e.settings.guide_share
    assert (e.H_guide_N, e.Fc_seal_N) == (
        pytest.approx(share * 0.05),
        pytest.approx((1 - share) * 0.05),
    )


CLEAN = {f"u_{n}": 0.0 for n in ("G", "ks_N_per_mm", "spring_n_per_mm", "sheath_mu_theta",
                                 "sheath_coulomb_N", "gauge_zero_N", "gauge_drift_N_per_s",
                                 "gauge_gain", "camera_offset_mm")}  # fmt: skip


def _bound_after(**values):
    """The last estimate of 20 periods (F_d 0.5 N, t_s 0.3 mm, no friction, gain 1.25) and
    its estimator, with only the uncertainties given non-zero."""
    c = _calibration(gauge_gain=1.25, **{**CLEAN, **values})
    e = make_estimator("transmission", ModelParams(), calibration=c)
    for k in range(20):
        est = e.update(meas(0.01 * k, 0.5, ts=0.3))
    return est, e


@pytest.mark.parametrize(
    "u, Fg_part, Fp_var",  # each uncertainty alone: its F_g bound, its F_p bound's added variance
    [
        ({"u_G": 0.01}, lambda Fj, t, ks, G: 0.01 * Fj, lambda Fj, t, ks, G: 0.0),
        ({"u_gauge_gain": 0.04}, lambda Fj, t, ks, G: G * 0.04 * Fj / 1.25,
         lambda Fj, t, ks, G: (0.02 * Fj / 1.25) ** 2),
        ({"u_gauge_zero_N": 0.02}, lambda Fj, t, ks, G: G * 2 * 0.01 / 1.25,
         lambda Fj, t, ks, G: (0.01 / 1.25) ** 2),
        ({"u_sheath_coulomb_N": 0.02}, lambda Fj, t, ks, G: G * 0.02,
         lambda Fj, t, ks, G: 0.01**2),
        ({"u_sheath_mu_theta": 0.1}, lambda Fj, t, ks, G: G * 0.1 * Fj,
         lambda Fj, t, ks, G: (0.05 * Fj) ** 2),
        ({"u_ks_N_per_mm": 0.2}, lambda Fj, t, ks, G: 0.0, lambda Fj, t, ks, G: (0.1 * t) ** 2),
        ({"u_spring_n_per_mm": 0.1}, lambda Fj, t, ks, G: 0.0,
         lambda Fj, t, ks, G: (0.05 * ks * abs(t * t - 0.75 * SPRING_FIT_RANGE_MM * t)) ** 2),
        ({"u_camera_offset_mm": 0.01}, lambda Fj, t, ks, G: 0.0,
         lambda Fj, t, ks, G: (ks * 0.005) ** 2),
    ],
)  # fmt: skip
def test_each_calibrated_uncertainty_adds_twice_its_sigma_to_the_bound(u, Fg_part, Fp_var):
    """The stated bound (the module's docstring): on F_g, G (band + 2 sd(F_j)) + u_G |F_j|;
    on F_p, the band, the guide's share and the last innovation's miss, plus 2 sd of
    F_j and F_s together; every uncertainty a 95 % half-width (1 sd = half of it). With no
    friction the band is empty; each uncertainty alone adds its own part."""
    base, e0 = _bound_after()
    est, e = _bound_after(**u)
    ks, G = e.calibration["ks_N_per_mm"], e.calibration["G"]
    Fj, t = e.Fj_N, est.ts_mm
    assert Fj == pytest.approx(0.5 / 1.25) and base.Fg_bound_N == pytest.approx(0.0, abs=1e-12)
    assert est.Fg_bound_N == pytest.approx(Fg_part(Fj, t, ks, G), rel=1e-9, abs=1e-12)
    hard = ks * abs(e.innovation_mm)  # the guide has no friction here: its share is 0
    assert hard == pytest.approx(ks * abs(e0.innovation_mm))
    half = lambda b: ((b - hard) / 2.0) ** 2  # noqa: E731
    assert half(est.Fp_bound_N) - half(base.Fp_bound_N) == pytest.approx(
        Fp_var(Fj, t, ks, G), rel=1e-6, abs=1e-12
    )


def test_a_first_estimate_has_no_guide_memory_no_miss_and_no_jump():
    """Before any camera frame: F_s is the calibrated spring's elastic force alone (the
    guide's stop starts relaxed), the F_p bound has no innovation part (2 sd only, as the
    clean instrument's), nothing jumped, nothing is stale, the zero is the calibration's."""
    from traction.model.transmission import spring_elastic

    c = _calibration(gauge_zero_N=0.03, **CLEAN)
    e = make_estimator("transmission", ModelParams(), calibration=c)
    bad = e.update(Measurement(0.0, 0, math.nan, 0.3, -1, math.nan, 0.0, 0.0))
    assert not bad.healthy and (e.sliding, e.jumps, e.stale) == (0, 0, False)
    est = e.update(Measurement(0.01, 1, 0.5, 0.3, -1, math.nan, 0.0, 0.0))  # no frame yet
    assert est.healthy and e.zero_N == 0.03 and e.innovation_mm == 0.0
    assert est.Fs_N == spring_elastic(est.ts_mm, c["ks_N_per_mm"], c["spring_n_per_mm"])
    h = np.array([1.0, e.Fj_N])
    sd_t = math.sqrt(float(h @ e.P @ h) + e.settings.r_mm2)
    assert est.Fp_bound_N == pytest.approx(2.0 * c["ks_N_per_mm"] * sd_t, rel=1e-12)


def test_the_upper_driver_moves_the_cable_through_its_play():
    """A play operator of the calibrated width b: the output follows the driver at b/2
    behind it, and holds when the driver turns until the driver has crossed the whole play."""
    e = make_estimator(
        "transmission", ModelParams(), calibration=_calibration(backlash_upper_mm=0.04)
    )
    outs = []
    for k, du in enumerate([0.0, 0.5, 1.0, 0.97, 0.96, 0.95, 0.9]):
        e.update(meas(0.01 * k, 0.3, ts=0.3, du=du))
        outs.append(e.u_out)
    assert outs == pytest.approx([0.0, 0.48, 0.98, 0.98, 0.98, 0.97, 0.92])


def test_the_spring_guides_stop_saturates_at_its_share_of_the_friction():
    """The guide's hysteresis (its stiffness 20 N/mm, its friction the calibrated 0.02 N):
    compressing the spring by more than 0.02 / 20 mm puts F_s at the elastic force + 0.02 N;
    releasing it by twice that, at - 0.02 N."""
    from traction.model.transmission import spring_elastic

    c = _calibration(spring_hyst_N=0.02, spring_hyst_k_N_per_mm=20.0, sheath_coulomb_N=0.0)
    e = make_estimator("transmission", ModelParams(), calibration=c)
    ks, n = c["ks_N_per_mm"], c["spring_n_per_mm"]
    for k in range(40):  # the driver pushes: the spring compresses 0.01 mm a period
        est = e.update(meas(0.01 * k, 0.3, ts=0.3, du=0.01 * k, frame=-1))
    assert est.Fs_N - spring_elastic(est.ts_mm, ks, n) == pytest.approx(0.02, abs=1e-12)
    for k in range(40, 60):  # and releases
        est = e.update(meas(0.01 * k, 0.3, ts=0.3, du=0.39 - 0.01 * (k - 39), frame=-1))
    assert est.Fs_N - spring_elastic(est.ts_mm, ks, n) == pytest.approx(-0.02, abs=1e-12)


def test_a_frame_at_rest_is_read_less_the_camera_offset_and_near_the_start_only():
    """The zero is measured by frames with |t - offset| below rest_mm (0.01 mm, strictly)
    and the driver within max(play, 5 um) + 1 um of where it started."""

    def updates(ts, du, offset=0.008, start=0.2):
        c = _calibration(camera_offset_mm=offset)
        e = make_estimator("transmission", ModelParams(), calibration=c)
        e.update(meas(0.0, 0.3, ts=1.0, du=start))  # the driver's start: 0.2 mm
        e.update(meas(0.01, 0.3, ts=ts, du=du))
        return e.zero_updates

    assert updates(0.008, 0.2) == 1  # t = the offset: at rest
    assert updates(0.01, 0.2, offset=0.0) == 0  # exactly rest_mm: not below
    assert updates(0.008 + 0.02, 0.2) == 0  # 0.02 mm from the offset: the spring compressed
    assert updates(0.0, 0.2, offset=0.0) == 1
    assert updates(0.008, 0.2 + 0.0055) == 1  # within 6 um of the start
    assert updates(0.008, 0.2 + 0.0065) == 0


def test_a_tare_is_taken_only_between_begin_and_end():
    """The Tare itself (what the paper, observer and compensated estimators hold): its zero
    is the mean of the readings between begin and end, whatever it is (1 N exactly included);
    readings after the end change nothing, even when end is called again; an end with no
    begin is no tare (no zero, no age)."""
    from traction.estimation.tare import Tare

    tare = Tare()
    assert tare.end(5.0) == (0.0, 0) and math.isnan(tare.age(6.0))  # no begin: no tare
    tare = Tare()
    for v in (0.5, 0.5):
        tare.apply(meas(0.0, v))  # before the begin: not part of it
    assert tare.end(5.0) == (0.0, 0) and math.isnan(tare.age(6.0))
    tare.begin()
    for v in (0.75, 1.25):
        tare.apply(meas(0.0, v))
    assert tare.end(1.0) == (1.0, 2) and tare.age(3.0) == 2.0
    assert tare.apply(meas(2.0, 3.0)).Fd_N == 2.0  # a zero of exactly 1 N is taken off
    for v in (9.0, 9.0):
        tare.apply(meas(2.0, v))  # after the end: not part of it
    assert tare.end(4.0)[0] == 1.0
    tare.reset()
    assert tare.end(5.0) == (0.0, 0) and math.isnan(tare.age(6.0))
