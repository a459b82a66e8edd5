"""A profile's targets at one time (the loop's scalar path) are numpy's interpolation."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from traction.reference import PiecewiseLinear, traction_profile

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


@given(
    knots=st.lists(
        st.tuples(finite, finite, finite), min_size=1, max_size=8, unique_by=lambda k: k[0]
    ),
    xs=st.lists(st.one_of(finite, st.just(float("nan"))), min_size=1, max_size=20),
)
def test_at_is_numpys_interp_bit_for_bit(knots, xs):
    knots = sorted(knots)
    ref = PiecewiseLinear(*map(tuple, zip(*knots, strict=True)))
    xs = xs + list(ref.times_s)  # on every knot too
    want = ref.preview(np.array(xs))
    for x, (fg, fp) in zip(xs, want, strict=True):
        got = ref.at(x)
        np.testing.assert_array_equal(got, (fg, fp), err_msg=f"x = {x!r}")
        assert all(type(v) is float for v in got)


def test_at_on_the_traction_profile_every_millisecond():
    ref = traction_profile()
    t = np.arange(0, 30000) * 1e-3
    np.testing.assert_array_equal(np.array([ref.at(x) for x in t]), ref.preview(t))
