"""The derived state space against the paper's closed forms (eqs. 5-9)."""

import math

import numpy as np
import pytest
import scipy.signal
from hypothesis import given, settings
from hypothesis import strategies as st

from traction.model import ModelParams, TractionModel, paper_state_space
from traction.model.tissue import StrainStiffening

pos = st.floats(0.01, 50.0, allow_nan=False)


@st.composite
def model_params(draw):
    return ModelParams(
        l1_mm=draw(pos),
        l2_mm=draw(pos),
        l3_mm=draw(pos),
        alpha0_deg=draw(st.floats(1.0, 29.0)),
        theta_deg=draw(st.floats(0.0, 60.0)),
        ks_N_per_mm=draw(pos),
        kt_N_per_mm=draw(pos),
        ct_N_s_per_mm=draw(st.floats(1e-4, 5.0)),
    )


def paper_closed_form(p: ModelParams):
    alpha = math.radians(p.alpha0_deg + p.theta_deg)
    G = p.l2_mm * math.sin(alpha) / (2 * p.l3_mm)
    kt, ct, ks = p.kt_N_per_mm, p.ct_N_s_per_mm, p.ks_N_per_mm
    A = np.zeros((2, 2))
    B = np.array([[1.0, 1.0], [1.0, 0.0]])
    C = np.array([[G * (kt + ks), -G * ks], [kt, 0.0]])
    D = np.array([[G * ct, G * ct], [ct, ct]])
    return A, B, C, D


@settings(max_examples=200, deadline=None)
@given(model_params())
def test_derived_matrices_equal_paper_closed_forms(p):
    lin = paper_state_space(p)
    for got, want in zip((lin.A, lin.B, lin.C, lin.D), paper_closed_form(p), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("theta", np.linspace(10, 50, 9))
@pytest.mark.parametrize("ks,kt", [(0.1, 0.01), (3.0, 0.25), (20.0, 5.0)])
def test_controllable_and_observable_over_grid(theta, ks, kt):
    lin = paper_state_space(ModelParams(ks_N_per_mm=ks, kt_N_per_mm=kt), theta_deg=theta)
    assert lin.rank_ctrb() == 2
    assert lin.rank_obsv() == 2
    d = lin.discretize(0.01)
    assert d.rank_ctrb() == 2 and d.rank_obsv() == 2


def test_discretization_matches_scipy_zoh():
    lin = paper_state_space(ModelParams())
    for dt in (0.001, 0.01, 0.1):
        Ad, Bd, Cd, Dd, _ = scipy.signal.cont2discrete((lin.A, lin.B, lin.C, lin.D), dt, "zoh")
        d = lin.discretize(dt)
        np.testing.assert_allclose(d.A, Ad, atol=1e-14)
        np.testing.assert_allclose(d.B, Bd, atol=1e-14)
        np.testing.assert_allclose(d.C, Cd)
        np.testing.assert_allclose(d.D, Dd)
    with pytest.raises(ValueError, match="dt_s"):
        lin.discretize(-1.0)
    with pytest.raises(ValueError, match="already discrete"):
        lin.discretize(0.01).discretize(0.01)


def test_nonlinear_law_linearizes_to_its_tangent():
    m = TractionModel(StrainStiffening())
    p = ModelParams()
    k0, b, c = 0.1, 0.2, 0.03
    for dp in (0.0, 2.0, 8.0):
        lin = m.linearize(p, (k0, b, c), x0=(dp, 0.5))
        kt = k0 * math.exp(b * dp)  # tangent stiffness of the exponential law
        ref = paper_state_space(p.with_(kt_N_per_mm=kt, ct_N_s_per_mm=c))
        np.testing.assert_allclose(lin.C, ref.C, rtol=1e-12)
        np.testing.assert_allclose(lin.D, ref.D, rtol=1e-12)
    with pytest.raises(ValueError, match="required"):
        m.linearize(p)
