"""The transmission model: the paper's model is its special case, and its band inverts."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from traction.model.params import ModelParams
from traction.model.transmission import (
    TransmissionParams,
    jaw_band,
    proximal_band,
    transmission_functions,
)


def test_nominal_reduces_to_the_paper_exactly():
    """With the drawings' values the outputs are eqs. 1-4: F_d = F_s + F_p, F_s = k_s t_s,
    F_g = G F_d, whatever the sliding direction, at any time (no drift)."""
    forceps = ModelParams()
    p = TransmissionParams.nominal(forceps, 30.0)
    f = transmission_functions()
    from traction.model.geometry import grasp_ratio

    G = grasp_ratio(forceps, 30.0)
    rng = np.random.default_rng(0)
    for _ in range(50):
        t, Fp, sigma, time = (
            rng.uniform(-1, 3),
            rng.uniform(-1, 3),
            rng.choice([-1, 0, 1]),
            rng.uniform(0, 100),
        )
        Fd, Fg, Fs = (
            float(v) for v in np.asarray(f["outputs"](t, Fp, sigma, 0.0, time, p.vector())).ravel()
        )
        assert Fs == forceps.ks_N_per_mm * t
        assert Fd == Fs + Fp
        assert Fg == G * Fd
        lo, hi = p.band(Fd)
        assert lo == hi == Fd  # no friction: one jaw-side force per gauge reading


@settings(max_examples=200, deadline=None)
@given(
    Fp=st.floats(-5, 5),
    mu=st.floats(0, 0.5),
    Fc=st.floats(0, 0.2),
)
def test_jaw_band_inverts_the_proximal_band(Fp, mu, Fc):
    """Each edge of the jaw-side band maps back onto the gauge's force through the stick
    band's matching edge (a closed-form inverse checked against the forward map)."""
    lo, hi = jaw_band(Fp, mu, Fc)
    assert lo <= hi + 1e-12
    assert math.isclose(proximal_band(lo, mu, Fc)[1], Fp, abs_tol=1e-9)  # sliding proximally
    assert math.isclose(proximal_band(hi, mu, Fc)[0], Fp, abs_tol=1e-9)  # sliding distally
    mid = 0.5 * (lo + hi)
    down, up = proximal_band(mid, mu, Fc)
    assert down - 1e-9 <= Fp <= up + 1e-9  # inside the band: the cable may be stuck there


def test_smooth_form_tends_to_the_hybrid_and_its_jacobian_matches_differences():
    p = TransmissionParams.nominal(ModelParams(), 30.0).replace(
        {"sheath_mu_theta": 0.05, "sheath_coulomb_N": 0.02, "spring_n_per_mm": 0.02}
    )
    f = transmission_functions()
    hyb = np.asarray(f["outputs"](1.2, 0.8, 1, 0.0, 0.0, p.vector())).ravel()
    smooth = np.asarray(f["outputs_smooth"](1.2, 0.8, 1.0, 0.0, 0.0, p.vector(), 1e-6)).ravel()
    assert np.allclose(hyb, smooth, atol=1e-9)
    J = np.asarray(f["jacobian"](1.2, 0.8, 1.0, 0.0, 0.0, p.vector(), 1e-3))
    h = 1e-6
    for j, (dt, dF) in enumerate(((h, 0.0), (0.0, h))):
        a = np.asarray(
            f["outputs_smooth"](1.2 + dt, 0.8 + dF, 1.0, 0.0, 0.0, p.vector(), 1e-3)
        ).ravel()
        b = np.asarray(
            f["outputs_smooth"](1.2 - dt, 0.8 - dF, 1.0, 0.0, 0.0, p.vector(), 1e-3)
        ).ravel()
        assert np.allclose(J[:, j], (a - b) / (2 * h), rtol=1e-5, atol=1e-7)


def test_bad_parameters_are_refused_by_name():
    import pytest

    from traction.settings import SettingsError

    p = TransmissionParams.nominal(ModelParams(), 30.0)
    for bad in ({"G": 1e308}, {"G": 0.0}, {"ks_N_per_mm": -1.0}, {"gauge_gain": math.nan}):
        with pytest.raises(SettingsError, match=next(iter(bad))):
            p.replace(bad)
    with pytest.raises(SettingsError, match="theta_deg"):
        TransmissionParams(p.values, p.uncertainty, math.nan)
    with pytest.raises(SettingsError, match="identified"):
        TransmissionParams(p.values, p.uncertainty, 30.0, ("bogus",))
