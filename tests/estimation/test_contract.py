"""What every estimator's estimate says of its measurement (the Estimate contract: the
reading's own fields passed on, d_p by the estimator's kinematics, the model's tissue
guesses), each non-finite input named, and the history's interpolation against its closed
form (issue 32, from the mutation run)."""

from __future__ import annotations

import dataclasses
import math
import random

import pytest

from traction.contracts import Measurement
from traction.estimation import ESTIMATORS, make_estimator
from traction.estimation.common import History
from traction.model.params import ModelParams


def stream(n=200, seed=0):
    rng = random.Random(seed)
    out, fid = [], 0
    for k in range(n):
        t = 0.01 * k
        if k % 3 == 0:
            fid += 1  # a camera frame every third period, 20 ms old
        out.append(
            Measurement(
                t,
                k,
                0.4 + 0.2 * rng.random(),
                0.05 + 0.1 * rng.random(),
                fid,
                t - 0.02,
                0.5 * t,
                0.2 + 0.1 * t,
            )  # fmt: skip
        )
    return out


@pytest.mark.parametrize("name", ESTIMATORS)
def test_an_estimate_carries_its_readings_fields_and_dp_by_its_kinematics(name):
    p = ModelParams()
    e = make_estimator(name, p)
    for m in stream():
        est = e.update(m)
        assert est.healthy and est.problem == "", (name, est.problem)
        assert (est.time_s, est.Fd_N, est.ds_mm, est.du_mm) == (m.time_s, m.Fd_N, m.dl_mm, m.du_mm)
        assert est.camera_age_s == pytest.approx(m.camera_age_s)
        # the contract's kinematics: the paper's d_p = d_l + d_u, the others' d_l + t_s
        dp = m.dl_mm + (m.du_mm if name == "paper" else est.ts_mm)
        assert est.dp_mm == pytest.approx(dp, abs=1e-12)
        assert (est.kt_N_per_mm, est.ct_N_s_per_mm) == (p.kt_N_per_mm, p.ct_N_s_per_mm)
        for f in ("Fg_N", "Fp_N", "Fs_N", "ts_mm"):
            assert math.isfinite(getattr(est, f)), (name, f)


@pytest.mark.parametrize("name", ESTIMATORS)
@pytest.mark.parametrize(
    "fields, problem",
    [
        ({"Fd_N": math.nan}, "non-finite F_d"),
        ({"dl_mm": math.inf}, "non-finite d_l"),
        ({"du_mm": -math.inf}, "non-finite d_u"),
        ({"Fd_N": math.nan, "dl_mm": math.nan}, "non-finite F_d, d_l"),
        ({"time_s": math.nan}, "non-finite time"),
    ],
)
def test_each_non_finite_reading_is_named(name, fields, problem):
    e = make_estimator(name, ModelParams())
    ms = stream(20)
    for m in ms[:10]:
        e.update(m)
    m = dataclasses.replace(ms[10], **fields)
    est = e.update(m)
    assert est.healthy is False and est.problem == problem  # (a controller does not act on it)
    if name == "transmission":  # it forms no force from a reading it cannot use
        assert math.isnan(est.Fp_N)
    p = ModelParams()  # and it still says what it was given
    same = lambda a, b: a == b or (math.isnan(a) and math.isnan(b))  # noqa: E731
    pairs = [
        (est.time_s, m.time_s),
        (est.Fd_N, m.Fd_N),
        (est.ds_mm, m.dl_mm),
        (est.du_mm, m.du_mm),
        (est.camera_age_s, m.camera_age_s),
        (est.kt_N_per_mm, p.kt_N_per_mm),
        (est.ct_N_s_per_mm, p.ct_N_s_per_mm),
    ]
    for got, want in pairs:
        assert same(got, want), (got, want)
    assert e.update(ms[11]).healthy  # and the next good reading is estimated again


def test_the_history_interpolates_linearly_holds_its_ends_and_keeps_its_horizon():
    h = History(1.0, "a")
    assert not h
    for k in range(5):  # a(t) = 3 t + 1 at t = 0, 0.5, 1, 1.5, 2
        h.append(0.5 * k, a=1.0 + 1.5 * k)
    assert h and list(h.times) == [1.0, 1.5, 2.0]  # older than 1 s before the last: gone
    assert h.at("a", 0.2) == 4.0 and h.at("a", 1.0) == 4.0  # held at the first
    assert h.at("a", 2.0) == 7.0 and h.at("a", 9.0) == 7.0  # held at the last
    for t in (1.1, 1.25, 1.5, 1.6, 1.99):
        assert h.at("a", t) == pytest.approx(3.0 * t + 1.0)


def test_the_compensated_offset_converges_geometrically_jumps_at_once_and_flags_old_frames():
    """The compensated estimator's offset delta (t_s = d_u + delta) is a scalar filter at
    its steady-state gain g: a constant offset d is approached as d (1 - (1 - g)^n) over n
    frames; an innovation beyond jump_sigma standard deviations is taken whole and counted."""
    from traction.estimation.compensated import CompensatedEstimator

    e = CompensatedEstimator(ModelParams())
    g, sigma, s = e.gain, e.innovation_sigma_mm, e.settings
    du, d = 0.3, 0.5 * s.jump_sigma * sigma  # within the jump threshold
    for n in range(1, 21):  # a frame each period, captured now, the driver still
        est = e.update(Measurement(0.01 * n, n, 0.5, du + d, n, 0.01 * n, 0.1, du))
        assert e.delta_mm == pytest.approx(d * (1.0 - (1.0 - g) ** n), rel=1e-9), n
        assert est.ts_mm == pytest.approx(du + e.delta_mm, rel=1e-12)
    assert e.jumps == 0 and est.problem == ""
    big = d + 2.0 * s.jump_sigma * sigma  # the jaws closed on something: a jump
    e.update(Measurement(0.21, 21, 0.5, du + big, 21, 0.21, 0.1, du))
    assert e.delta_mm == pytest.approx(big, rel=1e-12) and e.jumps == 1
    e.update(Measurement(0.22, 22, 0.5, du + 5.0, 21, 0.21, 0.1, du))  # the same frame
    assert e.delta_mm == pytest.approx(big, rel=1e-12)  # nothing new: unchanged
    assert s.stale_after_s == 0.2 and 0.5 - 0.3 == 0.2  # (exact in binary)
    edge = Measurement(0.5, 30, 0.5, du + big, 21, 0.3, 0.1, du)
    assert e.update(edge).problem == ""  # exactly stale_after_s old: not yet
    old = Measurement(0.55, 31, 0.5, du + big, 21, 0.3, 0.1, du)
    assert e.update(old).problem == "camera frame 0.250 s old"


def test_the_observers_filter_with_no_process_noise_is_the_batch_posterior():
    """With no random walk (q = 0) the observer's Kalman filter on theta = [c0, c1] in
    t = d_u - c0 - c1 F_d is the batch Bayesian estimate of a static theta: information
    P^-1 = P0^-1 + sum h h' / r, mean P (sum h (t - d_u) / r) from a zero prior, h = -[1, F_d]
    (solved with numpy's solve). A frame beyond jump_sigma re-opens the covariance to P0
    (re-learning from it) and is counted."""
    import numpy as np

    from traction.estimation.observer import ObserverEstimator, ObserverSettings

    s = ObserverSettings(q0_mm2=0.0, q1_mm2_N2=0.0, jump_sigma=math.inf)
    e = ObserverEstimator(ModelParams(), s)
    rng = np.random.default_rng(5)
    info = np.diag([1.0 / s.p0_mm2, 1.0 / s.p1_mm2_N2])
    b = np.zeros(2)
    for k in range(1, 41):
        t, Fd, du = 0.01 * k, 0.2 + 0.3 * math.sin(0.4 * k), 0.5 + 0.01 * k
        ts = du - 0.1 - 0.02 * Fd + 0.003 * rng.standard_normal()
        est = e.update(Measurement(t, k, Fd, ts, k, t, 0.0, du))  # captured now
        h = -np.array([1.0, Fd])
        info += np.outer(h, h) / s.r_mm2
        b += h * (ts - du) / s.r_mm2
        assert e.x == pytest.approx(np.linalg.solve(info, b), rel=1e-6, abs=1e-9), k
        assert e.P == pytest.approx(np.linalg.inv(info), rel=1e-6, abs=1e-15), k
        assert est.ts_mm == pytest.approx(du - e.x[0] - e.x[1] * Fd, abs=1e-12)
    assert e.jumps == 0
    j = ObserverEstimator(ModelParams(), dataclasses.replace(s, jump_sigma=5.0))
    for k in range(1, 21):
        j.update(Measurement(0.01 * k, k, 0.3, 0.5 - 0.1 - 0.006, k, 0.01 * k, 0.0, 0.5))
    j.update(Measurement(0.21, 21, 0.3, 0.5 - 1.1, 21, 0.21, 0.0, 0.5))  # the jaws closed
    assert j.jumps == 1 and j.x[0] + 0.3 * j.x[1] == pytest.approx(1.106, rel=0.01)
    j.update(Measurement(0.22, 22, 0.3, 0.5 - 0.1, 22, 0.22, 0.0, 0.5))  # and opened
    assert j.jumps == 2


def test_an_estimators_own_settings_are_the_ones_it_uses():
    from traction.estimation.compensated import CompensatedEstimator, CompensatedSettings
    from traction.estimation.transmission import TransmissionEstimator, TransmissionSettings

    e = CompensatedEstimator(ModelParams(), CompensatedSettings(stale_after_s=0.5))
    old = Measurement(0.3, 0, 0.5, 0.4, 0, 0.0, 0.1, 0.3)  # a frame 0.3 s old
    est = e.update(old)
    assert est.problem == ""  # within its 0.5 s
    assert est.ts_mm == pytest.approx(0.3 + e.delta_mm)
    fresh = CompensatedEstimator(ModelParams())
    first = fresh.update(Measurement(0.0, 0, 0.5, math.nan, -1, math.nan, 0.1, 0.3))
    assert first.ts_mm == 0.3  # before any frame no offset is known: t_s = d_u
    t = TransmissionEstimator(ModelParams(), TransmissionSettings(sheath="middle"))
    for k in range(15):  # the driver moving: "direction" would call it sliding
        t.update(Measurement(0.01 * k, k, 0.4, 0.3, k, 0.01 * k, 0.0, 0.01 * k))
        assert t.sliding == 0


@pytest.mark.parametrize("name", ["observer", "transmission"])
def test_a_fresh_filter_exposes_no_gain_no_miss_no_jump_and_frame_zero_is_a_frame(name):
    """The filters' exposed state (filterpy style) before any frame: a zero gain and
    innovation, no jump, not stale; camera frame 0 is the first frame, not "no frame"."""
    import numpy as np

    e = make_estimator(name, ModelParams())
    assert list(e.K) == [0.0, 0.0] and e.innovation_mm == 0.0
    assert (e.jumps, e.stale, e.frame_id) == (0, False, None)
    if name == "observer":
        assert e.innovation_var_mm2 == 0.0 and e.last_frame_time == -math.inf
    e.update(Measurement(0.0, 0, 0.5, 0.3, 0, 0.0, 0.0, 0.4))  # frame 0
    assert e.frame_id == 0 and np.any(e.K != 0.0)
    if name == "observer":
        assert e.last_frame_time == 0.0


@pytest.mark.parametrize("name", ["observer", "transmission"])
def test_a_camera_that_never_sends_a_frame_is_stale_after_its_first_frames_worth(name):
    e = make_estimator(name, ModelParams())
    problems = [
        e.update(Measurement(0.01 * k, k, 0.5, math.nan, -1, math.nan, 0.0, 0.4)).problem
        for k in range(12)
    ]
    # 2.5 frame periods at 30 Hz (83 ms) from the first reading: stale from 0.09 s
    assert problems[:9] == [""] * 9
    assert problems[9] == "camera stream stale: no new frame for 0.090 s"


def test_the_papers_estimator_names_a_non_finite_spring_reading():
    e = make_estimator("paper", ModelParams())
    est = e.update(Measurement(0.0, 0, 0.5, math.nan, 0, 0.0, 0.1, 0.3))
    assert est.healthy is False and est.problem == "non-finite t_s"


def test_the_observers_t_s_variance_is_that_of_c0_plus_c1_f_d():
    """var(c0 + c1 F) = P00 + 2 F P01 + F^2 P11, for the covariance it holds."""
    from traction.estimation.observer import ObserverEstimator

    e = ObserverEstimator(ModelParams())
    for m in stream(30):
        e.update(m)
    P = e.P
    for F in (0.0, 0.3, -1.2):
        want = P[0, 0] + 2 * F * P[0, 1] + F * F * P[1, 1]
        assert e.ts_variance(F) == pytest.approx(want, rel=1e-12)


def test_bad_settings_say_what_is_known():
    from traction.estimation.tissue_id import TissueIDSettings
    from traction.estimation.transmission import TransmissionSettings
    from traction.settings import SettingsError

    with pytest.raises(SettingsError) as exc:
        TransmissionSettings(sheath="wobbly")
    assert str(exc.value) == (
        "TransmissionSettings.sheath = 'wobbly': expected one of ('direction', 'play', 'middle')"
    )
    with pytest.raises(SettingsError) as exc:
        TissueIDSettings(model="spring")
    assert str(exc.value).startswith("TissueIDSettings.model = 'spring'; known: ")
