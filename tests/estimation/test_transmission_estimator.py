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


# measured on the bench (seeds 3 and 4, 12 s of pid+paper, the pull after 8 s), each sheath
# mode with the plant's own truth as its calibration: F_p RMS error 0.027-0.030 (direction),
# 0.078-0.079 (play), 0.036-0.038 (middle) N, against the paper's 0.068-0.090; F_g's
# 0.0022-0.0060 N; every sample inside its bound, whose mean is 0.04-0.05 N on F_g and
# 0.20-0.26 N on F_p. The limits below are those with a margin of about 30 %.
LIMITS = {  # mode: (F_g RMS, F_p RMS, F_g bound's mean, F_p bound's mean), N
    "direction": (0.0035, 0.04, 0.065, 0.35),
    "play": (0.008, 0.105, 0.065, 0.33),
    "middle": (0.0035, 0.05, 0.06, 0.27),
}


@pytest.mark.parametrize("seed", [3, 4])
def test_through_the_benchs_own_transmission_each_sheath_mode_tracks_within_its_bound(seed):
    """The estimator given the bench's truth (traction.calibration.truth.truth_of) as its
    calibration, on a run of the hard bench: the stated bounds hold the true forces, they are
    not vacuous, and the direction mode (the default) beats the paper's F_p error by half."""
    import dataclasses

    from traction.calibration.truth import truth_of
    from traction.model.transmission import TransmissionParams
    from traction.run import RigSpec, assemble

    rig = assemble(RigSpec(plant="bench", controller="pid+paper", seed=seed, duration_s=12.0))
    log = rig.run()
    nominal = TransmissionParams.nominal(rig.model)
    cal = dataclasses.replace(nominal, values={**nominal.values, **truth_of(rig.plant)})
    ms = _replay(log)
    pull = np.asarray(log["t_s"]) > 8.0
    ks = rig.model.ks_N_per_mm
    paper = np.asarray(log["Fd_N"]) - ks * np.asarray(log["ts_mm"]) - np.asarray(log["Fp_true_N"])
    paper_rms = np.sqrt(np.mean(paper[pull] ** 2))
    for mode, limits in LIMITS.items():
        e = make_estimator("transmission", rig.model, settings={"sheath": mode}, calibration=cal)
        ests = [e.update(m) for m in ms]
        got = []
        for f in ("Fg", "Fp"):
            est = np.array([getattr(x, f"{f}_N") for x in ests])[pull]
            bound = np.array([getattr(x, f"{f}_bound_N") for x in ests])[pull]
            err = np.abs(est - np.asarray(log[f"{f}_true_N"])[pull])
            assert np.mean(err <= bound) >= 0.95, (mode, f)
            got.append((np.sqrt(np.mean(err**2)), bound.mean()))
        (g_rms, g_b), (p_rms, p_b) = got
        assert all(math.isfinite(v) for v in (g_rms, p_rms, g_b, p_b))
        lim = dict(zip(("Fg_rms", "Fp_rms", "Fg_bound", "Fp_bound"), limits, strict=True))
        assert g_rms <= lim["Fg_rms"] and p_rms <= lim["Fp_rms"], (mode, g_rms, p_rms)
        assert g_b <= lim["Fg_bound"] and p_b <= lim["Fp_bound"], (mode, g_b, p_b)
        if mode == "direction":
            assert p_rms < 0.5 * paper_rms
        assert all(x.healthy for x in ests[10:])  # (the bench's camera drops frames: stale)


def test_a_camera_that_stops_is_stale_after_its_frames_and_says_for_how_long():
    e = make_estimator("transmission", ModelParams())
    for k in range(10):  # 100 Hz, a frame each period
        assert e.update(Measurement(0.01 * k, k, 0.5, 0.1, k, 0.01 * k, 0.0, 0.2)).problem == ""
    # the frames stop (the last at 0.09 s): stale past 2.5 frame periods at 30 Hz (83 ms)
    est = e.update(Measurement(0.17, 17, 0.5, 0.1, 9, 0.09, 0.0, 0.2))
    assert est.healthy and est.problem == ""  # 80 ms: not yet
    est = e.update(Measurement(0.18, 18, 0.5, 0.1, 9, 0.09, 0.0, 0.2))
    assert est.healthy and est.problem == "camera stream stale: no new frame for 0.090 s"
    est = e.update(Measurement(0.19, 19, 0.5, 0.1, 19, 0.19, 0.0, 0.2))  # a new frame
    assert est.problem == ""
