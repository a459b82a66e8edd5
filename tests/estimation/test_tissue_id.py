"""Online tissue identification: RLS against known parameters; cut and cut-off detection."""

import numpy as np
import pytest

from traction.estimation.paper import Estimate
from traction.estimation.tissue_id import TissueID, TissueIDSettings

T = 0.01


def est(t, Fp, dp):
    return Estimate(
        time_s=t,
        Fg_N=0.2,
        Fp_N=Fp,
        Fs_N=1.0,
        Fd_N=Fp + 1.0,
        dp_mm=dp,
        ds_mm=0.0,
        ts_mm=1.0,
        kt_N_per_mm=0.25,
        ct_N_s_per_mm=0.005,
        camera_age_s=0.05,
        healthy=True,
        du_mm=dp,
    )


def pull(kt, ct, f0, n=600, noise=0.0, seed=0, kt_after=None, at=None, settings=None):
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
    tid = pull(0.3, 0.02, -0.1, settings=TissueIDSettings(p0=1e8))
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
    no_forgetting = TissueID(TissueIDSettings(lam=1.0))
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


def test_cut_off_when_the_tissue_no_longer_resists():
    tid = TissueID()
    dp = 0.0
    for k in range(400):
        t = k * T
        dp += 1.0 * T
        Fp = 0.3 * dp if t < 2.0 else 0.0  # cut off at 2 s: nothing pulls back any more
        tid.update(est(t, Fp, dp), 1.0)
    assert tid.cut_off and 2.0 <= tid.cut_off_at <= 3.0
    held = TissueID()
    for k in range(400):  # holding still with a small force is not a cut-off
        held.update(est(k * T, 0.01, 1.0), 0.0)
    assert not held.cut_off
