"""Linkage geometry and tissue laws: symbolic definitions against independent forms."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from traction.model import ModelParams, gain_schedule, grasp_ratio, linkage_span
from traction.model.tissue import KelvinVoigt, StrainStiffening, get_law


def test_G_increases_with_theta_over_the_jaw_range():
    p = ModelParams()
    thetas = np.linspace(p.theta_min_deg, p.theta_max_deg, 61)
    G = np.array([grasp_ratio(p, t) for t in thetas])
    assert np.all(np.diff(G) > 0)


def test_gain_schedule_is_the_papers_formula():
    p = ModelParams(alpha0_deg=17.0)
    for th in (10.0, 30.0, 50.0):
        a0 = math.radians(17.0)
        assert gain_schedule(p, th) == pytest.approx(
            math.sin(a0) / math.sin(math.radians(th) / 2 + a0), rel=1e-14
        )
    assert gain_schedule(p, 0.0) == pytest.approx(1.0)


@settings(max_examples=100, deadline=None)
@given(st.floats(0.5, 5), st.floats(0.5, 5), st.floats(0, 60), st.floats(5, 25))
def test_linkage_span_is_the_distance_between_link_ends(l1, l2, theta, alpha0):
    # independent: place the links as vectors and measure the distance
    p = ModelParams(l1_mm=l1, l2_mm=l2, alpha0_deg=alpha0, theta_deg=theta)
    a = math.radians(alpha0 + theta)
    end1 = np.array([l1, 0.0])
    end2 = l2 * np.array([math.cos(a), math.sin(a)])
    assert linkage_span(p) == pytest.approx(np.linalg.norm(end1 - end2), rel=1e-12, abs=1e-12)


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from([KelvinVoigt(), StrainStiffening()]),
    st.floats(-20, 40),
    st.floats(-20, 20),
    st.floats(0.01, 2),
    st.floats(0.001, 0.3),
    st.floats(0, 0.2),
)
def test_numeric_twin_equals_the_symbolic_law(law, d, v, k, b, c):
    p = [k, c] if isinstance(law, KelvinVoigt) else [k, b, c]
    F, dFd, dFv = (float(x) for x in law.function(d, v, p))
    nF, ndFd, ndFv = law.numeric(d, v, p)
    assert nF == pytest.approx(F, rel=1e-12, abs=1e-12)
    assert ndFd == pytest.approx(dFd, rel=1e-12, abs=1e-12)
    assert ndFv == pytest.approx(dFv, rel=1e-12, abs=1e-12)


def test_strain_stiffening_is_kelvin_voigt_for_small_strain_and_stiffens():
    law = StrainStiffening()
    k0, b, c = 0.1, 0.1, 0.02
    F_small, k_small, _ = law.numeric(1e-6, 0.0, [k0, b, c])
    assert k_small == pytest.approx(k0, rel=1e-6)
    assert F_small == pytest.approx(k0 * 1e-6, rel=1e-5)
    ks = [law.numeric(d, 0.0, [k0, b, c])[1] for d in (0.0, 5.0, 10.0, 20.0)]
    assert all(b2 > b1 for b1, b2 in zip(ks, ks[1:], strict=False))
    with pytest.raises(ValueError, match="unknown tissue law"):
        get_law("rubber")
