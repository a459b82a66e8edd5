"""The viscoelastic identifier's regressor against its definition (the module docstring)
computed by another implementation (scipy's lfilter), its clock, its state at a start and
after a release, the residual variance it scales its confidence by, and when it is confident."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.signal import lfilter

from tests.estimation.test_tissue_id import KV, T, _drive, _rows_seen, est, pull
from traction.estimation.tissue_id import TissueID, TissueIDSettings


def _stream(times, contact=None):
    """A pull sampled at ``times``: d_p a slow ramp with a wobble, F_p a stiffening law of
    it; the jaws hold (F_g 0.2 N) unless ``contact`` says otherwise for a sample."""
    out = []
    for k, t in enumerate(times):
        tt = k * 0.02
        dp = 0.5 + 0.4 * tt + 0.05 * math.sin(2 * math.pi * 1.3 * tt)
        e = est(t, 0.1 * dp + 0.04 * dp * dp, dp)
        if contact is not None and not contact[k]:
            e = dataclasses.replace(e, Fg_N=0.0)
        out.append(e)
    return out


def _first_order(x, a, x0):
    """y_n = y_{n-1} + a (x_n - y_{n-1}), y_{-1} = x0: lfilter's b = [a], a = [1, a - 1]."""
    return lfilter([a], [1.0, a - 1.0], x, zi=[(1.0 - a) * x0])[0]


def test_the_regressor_is_the_prefiltered_displacement_its_rate_and_relaxation_state():
    """At 50 Hz, while ``period_s`` says 100 Hz: the step is the estimates' own (h = 20 ms).
    F_p and d_p through two first-order low-passes (a = h / (prefilter_s + h)), each
    starting at the first sample; v the difference quotient through one more
    (h / (velocity_tau_s + h)), from 0; z' = v - z / tau_r, exact for a piecewise-constant
    rate (z_n = e^{-h / tau_r} z_{n-1} + the step of d), from 0; and a 1 for the offset."""
    s = TissueIDSettings()
    assert s.period_s == 0.01
    h, n = 0.02, 60
    tid = TissueID(s)
    rows = _rows_seen(tid)
    stream = _stream([k * h for k in range(n)])
    for e in stream:
        tid.update(e, 0.4)
    phi = np.array([r[0] for r in rows])
    F = np.array([r[1] for r in rows])
    a = h / (s.prefilter_s + h)
    Fp, dp = np.array([e.Fp_N for e in stream]), np.array([e.dp_mm for e in stream])
    F_ref = _first_order(_first_order(Fp, a, Fp[0]), a, Fp[0])
    d_ref = _first_order(_first_order(dp, a, dp[0]), a, dp[0])
    step = np.diff(d_ref, prepend=d_ref[0])
    v_ref = _first_order(step / h, h / (s.velocity_tau_s + h), 0.0)
    z_ref = lfilter([1.0], [1.0, -math.exp(-h / s.relax_tau_s)], step)
    assert F == pytest.approx(F_ref, rel=1e-12, abs=1e-15)
    assert phi[:, 0] == pytest.approx(d_ref, rel=1e-12)
    assert phi[:, 1] == pytest.approx(d_ref**2, rel=1e-12)
    assert phi[:, 2] == pytest.approx(v_ref, rel=1e-9, abs=1e-12)
    assert phi[:, 3] == pytest.approx(z_ref, rel=1e-9, abs=1e-12)
    assert (phi[:, 4] == 1.0).all()
    assert tid.d == pytest.approx(d_ref[-1], rel=1e-12)


def test_without_a_prefilter_the_regressor_takes_the_estimates_as_they_are():
    tid = TissueID(TissueIDSettings(prefilter_s=0.0))
    rows = _rows_seen(tid)
    stream = _stream([k * T for k in range(20)])
    for e in stream:
        tid.update(e, 0.4)
    assert [r[1] for r in rows] == [e.Fp_N for e in stream]
    assert [r[0][0] for r in rows] == [e.dp_mm for e in stream]


@pytest.mark.parametrize("odd", [0.02, math.nan, -1.0], ids=["repeated", "nan", "backwards"])
def test_a_step_that_is_no_time_forward_counts_as_one_period(odd):
    """A repeated, missing or backward time stamp: the regressor steps one ``period_s``
    (and the next step, from a stamp that is no time, too), as on a regular clock."""
    regular = [k * T for k in range(8)]
    if odd == 0.02:  # the third stamp again, then the clock goes on from it
        times = regular[:3] + [regular[2]] + [t - T for t in regular[4:]]
    else:
        times = regular[:3] + [odd] + regular[4:]
    seen = []
    for ts in (times, regular):
        tid = TissueID()
        rows = _rows_seen(tid)
        for e in _stream(ts):
            tid.update(e, 0.4)
        seen.append(np.array([r[0] for r in rows]))
    if odd == -1.0:  # backwards: h < 0 -> one period; the next from -1 is 1.04 s
        assert seen[0][:4] == pytest.approx(seen[1][:4], rel=1e-12)
        assert np.isfinite(seen[0]).all()
    else:
        assert seen[0] == pytest.approx(seen[1], rel=1e-12, abs=1e-15)


def test_the_rate_and_relaxation_start_from_rest_at_the_start_and_after_a_release():
    contact = [True] * 10 + [False] * 3 + [True] * 10
    tid = TissueID()
    rows = _rows_seen(tid)
    stream = _stream([k * T for k in range(len(contact))], contact)
    for e in stream:
        tid.update(e, 0.4)
    assert len(rows) == 20
    for first in (rows[0][0], rows[10][0]):  # the grasp's first sample, and the re-grasp's
        assert first[2] == 0.0 and first[3] == 0.0
    assert rows[10][0][0] == stream[13].dp_mm  # the prefilter restarts at the new grasp
    assert rows[9][0][2] != 0.0 and rows[9][0][3] != 0.0


def test_a_fresh_identifier_reads_its_prior():
    """Before any update: the tangent is kt_init, its standard deviation the prior's
    (2 kt_init) scaled by the residual's starting 0.01 N; no residual, no displacement."""
    for tid in (TissueID(), TissueID()):
        k = tid.settings.kt_init
        assert tid.kt == k and tid.d == 0.0 and tid.residual == 0.0
        assert tid.kt_std == pytest.approx(2 * k * 0.01, rel=1e-12)
        assert tid.noise_var == pytest.approx(1e-4, rel=1e-12)
        tid.update(_stream([0.0])[0], 0.4)
        tid.reset()  # and a reset one reads it again


def test_the_residual_variance_is_the_noises():
    """On a Kelvin-Voigt tissue with 10 mN of white noise on F_p: the running residual
    variance that scales the confidence settles at the noise's (the a-priori residual's
    variance is the noise's times 1 + phi' P phi, a few % more over a 2 s memory)."""
    tid = pull(0.3, 0.02, -0.1, n=3000, noise=0.01, seed=3)
    assert tid.noise_var == pytest.approx(1e-4, rel=0.3)
    assert tid.updates == 3000


def test_confident_from_the_51st_update_on_a_clean_pull():
    """``updates > 50``: the 50th update is not yet confident, the 51st is (noise-free data
    the model fits exactly, so the tangent's standard deviation is far below 5 %)."""
    s = dataclasses.replace(KV, p0=1e2)
    assert pull(0.3, 0.02, -0.1, n=50, settings=s).confident is False
    tid = pull(0.3, 0.02, -0.1, n=51, settings=s)
    assert tid.updates == 51 and tid.confident is True


def test_an_estimate_it_cannot_use_leaves_it_untouched():
    """Not healthy, or a non-finite F_p or d_p: no update, no state moved."""
    good = _stream([k * T for k in range(30)])
    for bad in (
        dict(healthy=False),
        dict(Fp_N=math.nan),
        dict(dp_mm=math.inf),
        dict(healthy=False, Fp_N=math.nan),
    ):
        for model in ("viscoelastic", "kelvin_voigt"):
            tid = TissueID(TissueIDSettings(model=model))
            for e in good:
                tid.update(dataclasses.replace(e, **bad), 0.4)
            assert tid.updates == 0 and np.isfinite(tid.theta).all(), (bad, model)
            assert tid.kt == tid.settings.kt_init and tid._hist == type(tid._hist)()


def test_the_jaws_hold_from_contact_fg_and_kelvin_voigt_moves_from_min_motion():
    s = TissueIDSettings()
    at = [dataclasses.replace(e, Fg_N=s.contact_Fg_N) for e in _stream([0.0, T, 2 * T])]
    tid = TissueID(s)
    for e in at:
        tid.update(e, 0.4)
    assert tid.updates == 3  # F_g at contact_Fg_N: held
    tid = TissueID(s)
    for e in at:
        tid.update(dataclasses.replace(e, Fg_N=math.nextafter(s.contact_Fg_N, 0.0)), 0.4)
    assert tid.updates == 0
    for v, n in ((KV.min_motion_mm_s, 3), (math.nextafter(KV.min_motion_mm_s, 0.0), 0)):
        tid = TissueID(KV)
        for e in at:
            tid.update(e, v)
        assert tid.updates == n, v


def _pull(k2=0.02, n=700, offset=None, speed=0.4, step=T, settings=None, du=None):
    """A pull at ``speed`` of F = 0.1 d + k2 d^2 sampled every ``step``; ``offset(t, F,
    threshold)`` what the force loses at t (the cut threshold, max(cut_N, cut_rel F), passed
    for scale); ``du(t)`` the upper encoder's reading. Returns the identifier."""
    s = settings or TissueIDSettings(kt_init=0.15, ct_init=0.0)
    tid = TissueID(s)
    d = 0.0
    for k in range(n):
        t = k * step
        d += speed * step
        F = 0.1 * d + k2 * d * d
        if offset is not None:
            F -= offset(t, F, max(s.cut_N, s.cut_rel * F))
        e = est(t, F, d)
        if du is not None:
            e = dataclasses.replace(e, du_mm=du(t))
        tid.update(e, speed)
    return tid


def _cut(at):
    """From ``at`` on the force is 0.7 times the law's (a 30 % cut)."""
    return lambda t, F, thr: 0.3 * F if t >= at else 0.0


def _stick(t0, t1):
    """From ``t0`` to ``t1`` the force stays where it was at ``t0`` (the sheath sticking)."""
    held = {}
    return lambda t, F, thr: F - held.setdefault("F", F) if t0 <= t < t1 else 0.0


def test_a_cut_is_seen_at_once_and_a_force_that_only_stops_rising_is_no_cut():
    """A cut's drop is judged on the unfiltered force and displacement: found on its
    ``cut_samples``-th (5th) period. A force that stays put for 0.4 s while the jaws move on
    (the proximal sheath sticking: its residual falls as far) did not fall: no cut."""
    assert _pull(n=900, offset=_cut(6.0)).cuts == [pytest.approx(6.0 + 4 * T)]
    assert _pull(n=900, offset=_stick(6.0, 6.4)).cuts == []
    assert _pull(n=900).cuts == []


def test_a_cut_needs_50_updates_before_its_fifth_period():
    """``updates > 50`` when the 5th period below is judged. On a Kelvin-Voigt tissue the
    recursion fits exactly within a few samples: a 30 % drop from sample 46 on (its 5th
    period the 51st sample, with 50 updates before it) is not a cut; from sample 47 on it
    is, on its 5th period."""

    def cuts(drop):
        tid = TissueID(dataclasses.replace(KV, p0=1e2))
        for k in range(80):
            t = k * T
            d, v = 4.0 + 0.4 * t + 0.2 * t * t, 0.4 + 0.4 * t
            F = (0.25 * d + 0.02 * v + 0.1) * (0.7 if k >= drop else 1.0)
            tid.update(est(t, F, d), v)
        return tid.cuts

    assert cuts(46) == []
    assert cuts(47) == [pytest.approx(51 * T)]


def test_a_cut_from_the_end_of_a_turns_hold_counts_from_its_first_period():
    """The hold after the upper cable turns ends at turn + reversal_hold_s: a cut from that
    instant counts it as its first period (``t < hold_until`` is held). On a clock of 1/64 s
    (exact in binary) the hold's end is a sample."""
    h = 1.0 / 64.0
    s = TissueIDSettings(kt_init=0.15, ct_init=0.0, period_s=h)

    def du(t):
        return 1.0 + (0.2 * t if t < 4.0 else 0.8 - 0.2 * (t - 4.0))

    turned = _pull(n=400, step=h, settings=s, du=du)
    end = turned._hold_until
    assert end != -math.inf and (end / h) == round(end / h)  # a sample's time
    cut = _pull(n=500, step=h, settings=s, du=du, offset=_cut(end))
    assert cut.cuts == [pytest.approx(end + 4 * h)]


def _turns(dus):
    """Where the hold after a turn of the upper cable ends, fed ``dus`` (-inf: no turn)."""
    tid = TissueID()
    _drive(tid, dus)
    return tid._hold_until


def test_an_upper_cable_that_stops_or_starts_after_a_rest_has_not_turned():
    rest = [0.0] * 40
    assert _turns(rest + [-0.01 * k for k in range(50)]) == -math.inf
    assert _turns(rest + [0.01 * k for k in range(50)]) == -math.inf
    rise = [0.01 * k for k in range(100)]
    assert _turns(rise + [rise[-1]] * 100) == -math.inf  # it stopped
    fall = [-0.01 * k for k in range(100)]
    assert _turns(fall + [fall[-1]] * 100) == -math.inf
    assert _turns(fall + [fall[-1] + 0.01 * k for k in range(1, 50)]) > 0  # it turned


def test_a_drop_past_the_cut_threshold_is_a_cut_and_one_short_of_it_is_not():
    """The cut's residual is the unfiltered force against the model at the unfiltered
    displacement (d_p, d_p^2): a drop 10 % past the threshold is found on its 5th period, on
    a mildly and on a strongly stiffening tissue; one 10 % short of it is no cut."""
    for k2 in (0.02, 0.1):
        past = _pull(k2, offset=lambda t, F, thr: 1.1 * thr if t >= 6.0 else 0.0)
        assert past.cuts == [pytest.approx(6.04)], k2
    short = _pull(0.1, offset=lambda t, F, thr: 0.9 * thr if t >= 6.0 else 0.0)
    assert short.cuts == []


def test_a_cut_is_a_fall_of_half_the_threshold_over_cut_samples_periods():
    """From 6 s the force falls at a steady rate for 0.3 s, then stays (threshold 0.05 N
    here, so half of it is 25 mN): 4.6 mN a period is 23 mN over the 5 periods, no cut; 6 mN
    a period (30 mN) is a cut."""

    def falling(rate):
        held = {}

        def offset(t, F, thr):
            if t < 6.0:
                return 0.0
            F0 = held.setdefault("F0", F)
            held.setdefault("k0", t)
            return F - (F0 - rate * round((min(t, 6.3) - held["k0"]) / T))

        return _pull(0.02, n=800, offset=offset).cuts

    assert falling(0.0046) == []
    assert falling(0.006) != []


def test_a_force_that_stops_rising_while_the_jaws_pull_fast_is_no_cut():
    """At 2 mm/s the force held for 0.5 s falls far below the model (the sheath sticking):
    it did not fall, so no cut."""

    assert _pull(0.02, offset=_stick(6.0, 6.5), speed=2.0).cuts == []


def _frozen(settings, samples):
    """A Kelvin-Voigt identifier that cannot learn (p0 1e-300: its gain vanishes in
    rounding, so theta stays its prior exactly), fed (d, v, F) samples; its cuts."""
    tid = TissueID(dataclasses.replace(settings, model="kelvin_voigt", p0=1e-300))
    for k, (d, v, F) in enumerate(samples):
        tid.update(est(k * T, F, d), v)
    assert tid.theta[0] == settings.kt_init
    return tid.cuts


def test_cut_samples_periods_below_from_the_very_start_is_a_cut_on_the_last():
    """A tissue at 30 % of the prior from the first sample: with cut_samples 60 the run
    below the threshold is a cut on its 60th period (t = 0.59 s), not before."""
    s = TissueIDSettings(cut_samples=60)
    d = [4.0 + 0.004 * k for k in range(80)]
    cuts = _frozen(s, [(x, 0.4, 0.3 * s.kt_init * x) for x in d])
    assert cuts == [pytest.approx(0.59)]


def test_a_residual_exactly_at_the_threshold_is_not_below_it():
    """Exact binary numbers: the prior predicts 0.25 * 4 = 1 N; 51 samples at 1 N, then
    0.9375 N, a residual of exactly -0.0625 N against a threshold of 0.0625 N: not below."""
    s = TissueIDSettings(kt_init=0.25, ct_init=0.0, cut_N=0.0625, cut_rel=0.0)
    on = [(4.0, 0.0625, 1.0)] * 51
    assert _frozen(s, on + [(4.0, 0.0625, 0.9375)] * 10) == []
    assert _frozen(s, on + [(4.0, 0.0625, math.nextafter(0.9375, 0.0))] * 10) != []


def test_a_fall_of_exactly_half_the_threshold_is_not_a_fall():
    """A viscoelastic identifier that has held 1 N at 4 mm for 0.6 s; then the jaws are 1 mm
    further (the model expects far more) and the force reads 0.96875 N: a fall of exactly
    half the 0.0625 N threshold, so no cut; a hair more is one."""
    s = TissueIDSettings(cut_N=0.0625, cut_rel=0.0)

    def cuts(F_after):
        tid = TissueID(s)
        for k in range(70):
            after = k >= 60
            tid.update(est(k * T, F_after if after else 1.0, 5.0 if after else 4.0), 0.0)
        return tid.cuts

    assert cuts(0.96875) == []
    assert cuts(math.nextafter(0.96875, 0.0)) != []


def test_a_rate_exactly_at_min_motion_is_no_motion():
    """On a clock of 1/64 s with velocity_tau_s 3/64 (a gain of exactly 1/4) and
    min_motion_mm_s 0.25: a first step of 1 mm/s makes the filtered rate exactly 0.25, which
    is not motion; so a move back the other way is no turn. A hair faster is motion, and the
    same move back is a turn."""
    h = 1.0 / 64.0
    s = TissueIDSettings(period_s=h, velocity_tau_s=3 * h, min_motion_mm_s=0.25)

    def hold_until(first_step):
        tid = TissueID(s)
        dus = [0.0, first_step] + [first_step - 0.02 * k for k in range(1, 40)]
        for k, du in enumerate(dus):
            tid.update(dataclasses.replace(est(k * h, 0.2, 1.0), du_mm=du), 0.0)
        return tid._hold_until

    assert hold_until(h) == -math.inf
    assert hold_until(math.nextafter(h, 1.0) * 1.001) > 0
    for sign in (1.0, -1.0):  # and either way
        tid = TissueID(s)
        for k, du in enumerate([0.0, -sign * h] + [-sign * h + sign * 0.02 * k for k in range(40)]):
            tid.update(dataclasses.replace(est(k * h, 0.2, 1.0), du_mm=du), 0.0)
        assert tid._hold_until == -math.inf
