"""Online tissue identification: both regressions against known parameters (closed-form
tissue laws, and the simulated plant's own), cut and cut-off detection."""

import dataclasses
import math

import numpy as np
import pytest

from tests import factories
from traction.estimation.paper import Estimate
from traction.estimation.tissue_id import TissueID, TissueIDSettings

T = 0.01
KV = TissueIDSettings(model="kelvin_voigt")


def est(t, Fp, dp):
    """The pull's estimate: F_p at dp of pull on a 0.25 N/mm tissue, F_g 0.2 N held."""
    return factories.estimate(
        t, Fg_N=0.2, Fp_N=Fp, Fs_N=1.0, Fd_N=Fp + 1.0, dp_mm=dp, ts_mm=1.0, du_mm=dp,
        kt_N_per_mm=0.25, ct_N_s_per_mm=0.005, camera_age_s=0.05,
    )  # fmt: skip


def pull(kt, ct, f0, n=600, noise=0.0, seed=0, kt_after=None, at=None, settings=KV):
    """A pull with a varying speed (so stiffness and damping are both excited)."""
    rng = np.random.default_rng(seed)
    tid = TissueID(settings)
    dp = 0.0
    for k in range(n):
        t = k * T
        v = 1.0 + 0.6 * np.sin(2 * np.pi * 0.7 * t)
        dp += v * T
        k_now = kt_after if (at is not None and t >= at) else kt
        Fp = k_now * dp + ct * v + f0 + noise * rng.standard_normal()
        tid.update(est(t, Fp, dp), v)
    return tid


def test_noise_free_data_gives_the_parameters_exactly():
    # with an uninformative prior RLS is batch least squares: exact on noise-free data
    tid = pull(0.3, 0.02, -0.1, settings=TissueIDSettings(model="kelvin_voigt", p0=1e8))
    assert tid.kt == pytest.approx(0.3, rel=1e-7)
    assert tid.ct == pytest.approx(0.02, rel=1e-5)
    assert tid.theta[2] == pytest.approx(-0.1, abs=1e-7)
    assert tid.cuts == [] and not tid.cut_off


@pytest.mark.parametrize("seed", range(5))
def test_noisy_data_within_a_stated_bound(seed):
    # gauge-level noise (5 mN): k_t within 3 % and confident; c_t within 0.01 N s/mm
    tid = pull(0.3, 0.02, 0.0, noise=0.005, seed=seed)
    assert abs(tid.kt - 0.3) < 0.03 * 0.3
    assert abs(tid.ct - 0.02) < 0.01
    assert tid.confident and tid.kt_std < 0.05 * tid.kt


def test_forgetting_follows_a_step_change():
    tid = pull(0.3, 0.02, 0.0, n=900, kt_after=0.45, at=3.0)
    assert tid.kt == pytest.approx(0.45, rel=0.05)
    no_forgetting = TissueID(TissueIDSettings(model="kelvin_voigt", lam=1.0))
    dp = 0.0
    for k in range(900):
        t, v = k * T, 1.0 + 0.6 * np.sin(2 * np.pi * 0.7 * k * T)
        dp += v * T
        no_forgetting.update(est(t, (0.45 if t >= 3.0 else 0.3) * dp + 0.02 * v, dp), v)
    assert abs(no_forgetting.kt - 0.45) > abs(tid.kt - 0.45)


@pytest.mark.parametrize("seed", range(10))
def test_a_30_percent_drop_is_detected_and_noise_alone_is_not_a_cut(seed):
    cut = pull(0.3, 0.02, 0.0, n=800, noise=0.005, seed=seed, kt_after=0.21, at=4.0)
    assert cut.cuts and 4.0 <= cut.cuts[0] < 4.5
    clean = pull(0.3, 0.02, 0.0, n=800, noise=0.005, seed=seed)
    assert clean.cuts == []


@pytest.mark.parametrize("model", ["kelvin_voigt", "viscoelastic"])
def test_cut_off_when_the_tissue_no_longer_resists(model):
    tid = TissueID(TissueIDSettings(model=model))
    dp = 0.0
    for k in range(400):
        t = k * T
        dp += 1.0 * T
        Fp = 0.3 * dp if t < 2.0 else 0.0  # cut off at 2 s: nothing pulls back any more
        tid.update(est(t, Fp, dp), 1.0)
    assert tid.cut_off and 2.0 <= tid.cut_off_at <= 3.0
    held = TissueID(TissueIDSettings(model=model))
    for k in range(400):  # holding still with a small force is not a cut-off
        held.update(est(k * T, 0.01, 1.0), 0.0)
    assert not held.cut_off


def viscoelastic_pull(
    n=1200, noise=0.0, seed=0, drop_at=None, k0=0.08, b=0.08, kr=0.03, model=None
):
    """A pull at a varying speed of a strain-stiffening tissue with a Maxwell branch
    (chicken's law, F = k0 (e^{b d} - 1) / b + c v + F_r, F_r' = k_r v - F_r / tau), its
    relaxation integrated exactly for piecewise-constant speed; the truth tangent k0 e^{b d}
    (times 0.7 after ``drop_at``). Returns the identifier and (time, tangent, true) series."""
    rng = np.random.default_rng(seed)
    # the prior: chicken's nominal off by +50 % (the identifier must find the tissue)
    tid = TissueID(TissueIDSettings(model=model or "viscoelastic", kt_init=0.12, ct_init=0.03))
    c, tau, d, Fr, out = 0.02, 2.0, 0.0, 0.0, []
    for k in range(n):
        t = k * T
        v = 0.4 + 0.3 * np.sin(2 * np.pi * 0.5 * t)
        d += v * T
        Fr = Fr * math.exp(-T / tau) + kr * v * tau * (1 - math.exp(-T / tau))
        scale = 0.7 if drop_at is not None and t >= drop_at else 1.0
        F = scale * (k0 * math.expm1(b * d) / b + Fr) + c * v + noise * rng.standard_normal()
        tid.update(est(t, F, d), v)
        out.append((t, tid.kt, scale * k0 * math.exp(b * d)))
    return tid, np.array(out)


def _converged_s(series, tol=0.1):
    """The time from which k_t stays within ``tol`` of the truth (None: never)."""
    ok = np.abs(series[:, 1] - series[:, 2]) / series[:, 2] < tol
    return next((float(series[i, 0]) for i in range(len(ok)) if ok[i:].all()), None)


def test_the_viscoelastic_regression_follows_the_elastic_tangent_of_a_relaxing_tissue():
    """From a prior 50 % off, on a relaxing, stiffening tissue: within 10 % of the elastic
    tangent from under 4 s of pulling on, and to 3 % at the end; the Kelvin-Voigt regression,
    on the same data, fits the relaxation branch into its spring and ends farther off."""
    _, s = viscoelastic_pull()
    rel = np.abs(s[:, 1] - s[:, 2]) / s[:, 2]
    conv = _converged_s(s)
    assert conv is not None and conv < 4.0, conv
    assert rel[-1] < 0.03, rel[-1]
    # (k_r alone is poorly determined: over a pull its regressor is nearly a combination of
    # d and d^2; the tangent, the figure the controller uses, is not)
    _, kv = viscoelastic_pull(model="kelvin_voigt")
    rel_kv = np.abs(kv[:, 1] - kv[:, 2]) / kv[:, 2]
    assert rel_kv[-1] > 2 * rel[-1], (rel_kv[-1], rel[-1])


@pytest.mark.parametrize("seed", range(5))
def test_viscoelastic_cut_detected_and_noise_alone_is_not_a_cut(seed):
    cut, _ = viscoelastic_pull(noise=0.003, seed=seed, drop_at=8.0)
    assert cut.cuts and 8.0 <= cut.cuts[0] < 8.5
    clean, _ = viscoelastic_pull(noise=0.003, seed=seed)
    assert clean.cuts == []


def test_no_identification_while_the_jaws_hold_nothing():
    tid = TissueID()
    for k in range(300):
        e = est(k * T, 0.3 * k * T, k * T)
        tid.update(Estimate(**{**e.__dict__, "Fg_N": 0.0}), 1.0)
    assert tid.updates == 0 and tid.kt == tid.settings.kt_init


def test_on_the_plants_true_signals_the_viscoelastic_regression_finds_chickens_tangent():
    """A closed-loop chicken pull (the identification study's run, PID in the loop): fed the
    plant's true F_p and d_p, the viscoelastic regression follows the elastic tangent
    k0 e^{b d} to a few % over the pull; the Kelvin-Voigt one, on the same signals, does not
    (it fits the relaxation branch into its spring)."""
    from traction.studies import identification as ident
    from traction.studies.base import run_specs

    spec = next(s for s in ident.specs("pid") if s.label == "chicken_nocut")
    (run,) = run_specs([spec], 1, False)
    err = {}
    for method in ("viscoelastic", "kelvin_voigt"):
        kt, tid = ident.identify(run, method, "truth")
        err[method] = ident.figures(run, kt, tid)["kt_rel_err"]
    assert err["viscoelastic"] < 0.06 and err["kelvin_voigt"] > 0.1, err


def _friction_turn(hold_s: float) -> TissueID:
    """A steady pull (F = 0.1 d) whose upper cable turns at 4 s, after which the estimate's
    offset drops by 0.1 N within 30 ms (the sheath's friction turning with the cable)."""
    tid = TissueID(TissueIDSettings(kt_init=0.15, ct_init=0.0, reversal_hold_s=hold_s))
    d = 0.0
    for k in range(800):
        t = k * T
        d += 0.4 * T
        du = 1.0 + (0.2 * t if t < 4.0 else 0.8 - 0.2 * (t - 4.0))
        offset = -0.1 * min(max((t - 4.1) / 0.03, 0.0), 1.0)
        e = est(t, 0.1 * d + offset, d)
        tid.update(Estimate(**{**e.__dict__, "du_mm": du}), 0.4)
    return tid


def test_a_force_drop_as_the_upper_cable_turns_is_not_a_cut():
    assert _friction_turn(1.0).cuts == []
    assert _friction_turn(0.0).cuts  # without the hold the same drop reads as a cut


def test_the_recursion_is_the_batch_least_squares_with_a_two_second_memory():
    """The identifier's memory is its design (``lam``: 2 s at 100 Hz, 1 / (1 - lam)
    samples): with an uninformative prior its recursion equals weighted least squares solved
    in one batch (numpy's lstsq, another algorithm) with the weights 0.995^age, across a step
    in the stiffness (issue 32: the forgetting factor made 0.99 passed every test)."""
    n, at = 500, 3.0
    settings = dataclasses.replace(KV, p0=1e8)
    tid = pull(0.3, 0.02, -0.1, n=n, kt_after=0.45, at=at, settings=settings)
    rows, F, dp = [], [], 0.0
    for k in range(n):  # the same data as pull()'s
        t = k * T
        v = 1.0 + 0.6 * np.sin(2 * np.pi * 0.7 * t)
        dp += v * T
        rows.append((dp, v, 1.0))
        F.append((0.45 if t >= at else 0.3) * dp + 0.02 * v - 0.1)

    def batch(memory_s):
        w = np.sqrt((1.0 - T / memory_s) ** np.arange(n - 1, -1, -1))
        return np.linalg.lstsq(np.array(rows) * w[:, None], np.array(F) * w, rcond=None)[0]

    theta = batch(2.0)
    assert tid.kt == pytest.approx(theta[0], rel=1e-6)
    assert tid.ct == pytest.approx(theta[1], rel=1e-4)
    assert abs(batch(1.0)[0] - theta[0]) > 100 * 1e-6 * theta[0]  # a 1 s memory is told apart


def _rows_seen(tid: TissueID):
    """Record each (regressor, force) the identifier's recursion is given."""
    rows = []
    step = tid._step

    def recording(t, phi, F, cut):
        rows.append((np.array(phi, float), float(F)))
        step(t, phi, F, cut)

    tid._step = recording
    return rows


# the priors (a design choice: of the nominal tissue's order), as standard deviations
PRIORS = {
    # Kelvin-Voigt [k_t, c_t, f0]: p0 scales variances 1, 1e-2, 10
    "kelvin_voigt": lambda s: (
        np.array([s.kt_init, s.ct_init, 0.0]),
        np.array([s.p0, s.p0 * 1e-2, s.p0 * 10.0]),
    ),
    # viscoelastic [k, k2, c, k_r, f0]: 2 kt_init, kt_init, 2 ct_init (+ 0.01), 2 kt_init, 1 N
    "viscoelastic": lambda s: (
        np.array([s.kt_init, 0.0, s.ct_init, 0.0, 0.0]),
        np.array(
            [
                (2 * s.kt_init) ** 2,
                s.kt_init**2,
                (2 * s.ct_init) ** 2 + 1e-4,
                (2 * s.kt_init) ** 2,
                1.0,
            ]
        ),
    ),  # fmt: skip
}


@pytest.mark.parametrize("model", ["kelvin_voigt", "viscoelastic"])
def test_from_its_first_sample_the_recursion_is_the_batch_estimate_with_its_prior(model):
    """Recursive least squares with forgetting is, exactly, the batch solution of
    min sum lam^age (F - phi theta)^2 + lam^n (theta - theta0)' P0^-1 (theta - theta0): the
    prior's pull fades as lam^n. Solved here in one batch (numpy's solve, another algorithm)
    after 60 samples, while the prior still matters."""
    s = TissueIDSettings(model=model, prefilter_s=0.0)
    tid = TissueID(s)
    rows = _rows_seen(tid)
    dp = 0.0
    for k in range(80):
        t = k * T
        v = 1.0 + 0.6 * np.sin(2 * np.pi * 0.7 * t)
        dp += v * T
        tid.update(est(t, 0.3 * dp + 0.02 * v - 0.1 + 0.05 * dp * dp, dp), v)
    n = len(rows)
    assert n >= 60 and not tid.cuts
    theta0, var0 = PRIORS[model](s)
    lam = s.lam
    A = np.diag(lam**n / var0)
    b = A @ theta0
    for age, (phi, F) in zip(range(n - 1, -1, -1), rows, strict=True):
        A += lam**age * np.outer(phi, phi)
        b += lam**age * phi * F
    theta = np.linalg.solve(A, b)
    assert tid.theta == pytest.approx(theta, rel=1e-6, abs=1e-9)
    if model == "kelvin_voigt":  # (the viscoelastic k_t is the tangent at the present d_p)
        assert tid.kt == pytest.approx(theta[0], rel=1e-6)


@pytest.mark.parametrize(
    "moved, now, before, off",
    [
        (0.6, 0.04, 0.1, True),
        (0.5, 0.04, 0.1, False),  # moved exactly cutoff_mm: not more
        (0.6, 0.05, 0.1, False),  # F_p exactly at cutoff_N: not below
        (0.6, 0.04, 0.05, False),  # never above cutoff_N in the last second: nothing resisted
    ],
)
def test_cut_off_needs_more_than_its_distance_below_its_force_after_resistance(
    moved, now, before, off
):
    """Cut off: within the last second the jaws moved more than cutoff_mm (0.5), F_p now
    below cutoff_N (0.05 N) and above it at some time in that second; each edge strict."""
    s = TissueIDSettings(model="kelvin_voigt")
    assert (s.cutoff_mm, s.cutoff_N) == (0.5, 0.05)
    tid = TissueID(s)
    tid.update(est(0.0, before, 1.0), 0.0)
    tid.update(est(0.5, now, 1.0 + moved), 0.0)
    assert tid.cut_off is off and tid.cut_off_at == (0.5 if off else None)


def test_cut_off_looks_back_one_second_only():
    tid = TissueID(TissueIDSettings(model="kelvin_voigt"))
    tid.update(est(0.0, 0.1, 1.0), 0.0)  # resisting at 0 s, at 1 mm
    tid.update(est(0.5, 0.04, 1.2), 0.0)
    tid.update(est(1.2, 0.04, 1.6), 0.0)  # 0.6 mm from 0 s's 1 mm, but 0 s is over 1 s ago
    assert not tid.cut_off
    tid = TissueID(TissueIDSettings(model="kelvin_voigt"))
    tid.update(est(0.0, 0.1, 1.0), 0.0)
    tid.update(est(1.0, 0.04, 1.6), 0.0)  # exactly 1 s later: still in the window
    assert tid.cut_off and tid.cut_off_at == 1.0


def _drive(tid, dus, t0=0.0):
    for k, du in enumerate(dus):
        e = dataclasses.replace(est(t0 + k * T, 0.2, 1.0), du_mm=du)
        tid.update(e, 0.0)


def test_the_upper_cables_turn_is_seen_when_its_filtered_rate_crosses_the_motion_threshold():
    """The encoder's rate through a first-order low-pass (velocity_tau_s = 0.1 s; at 100 Hz
    a gain of 1/11 per period): after a long rise at 1 mm/s, a fall at 1 mm/s takes the rate
    below -min_motion_mm_s (0.05) in the 8th period ((10/11)^n < 0.475 first at n = 8). Cut
    detection is then held for reversal_hold_s (1 s). A start from rest in either
    direction is no turn."""
    s = TissueIDSettings()
    assert (s.velocity_tau_s, s.min_motion_mm_s, s.reversal_hold_s) == (0.1, 0.05, 1.0)
    tid = TissueID(s)
    rise = [0.01 * k for k in range(200)]
    fall = [rise[-1] - 0.01 * k for k in range(1, 30)]
    _drive(tid, rise + fall)
    turned = (len(rise) - 1 + 8) * T  # the 8th falling period
    assert tid._hold_until == pytest.approx(turned + 1.0)
    for dus in ([-0.01 * k for k in range(50)], [0.01 * k for k in range(50)]):
        still = TissueID(s)
        _drive(still, dus)
        assert still._hold_until == -math.inf
