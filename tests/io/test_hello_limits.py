"""A device's HELLO can narrow the supervisor's limits, never widen them."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.factories import hello
from traction.plant.serial import protocol as P
from traction.supervisor import SupervisorSettings

SPEEDS = ("v1_max_mm_s", "v2_max_mm_s", "a1_max_mm_s2", "a2_max_mm_s2", "gauge_range_N")
f32 = st.floats(width=32)  # NaN, inf, negatives, 3.4e38 included


CONFIGURED = st.fixed_dictionaries(
    {},
    optional={
        "v1_max_mm_s": st.floats(0.1, 100),
        "a2_max_mm_s2": st.floats(1, 1e4),
        "dl_min_mm": st.floats(-100, -1),
        "du_max_mm": st.floats(1, 100),
        "gauge_range_N": st.floats(1, 100),
    },
)


@settings(max_examples=300, deadline=None)
@given(
    st.fixed_dictionaries(
        {k: f32 for k in (*SPEEDS, "dl_min_mm", "dl_max_mm", "du_min_mm", "du_max_mm")}
    ),
    CONFIGURED,
)
def test_limits_are_never_wider_than_the_device_or_the_configuration(device, configured):
    h = hello(**device)
    cfg = SupervisorSettings(**configured)
    coherent = (
        all(math.isfinite(device[k]) and device[k] > 0 for k in SPEEDS)
        and all(math.isfinite(device[f"{d}_{e}_mm"]) for d in ("dl", "du") for e in ("min", "max"))
        and device["dl_min_mm"] < device["dl_max_mm"]
        and device["du_min_mm"] < device["du_max_mm"]
    )
    overlap = coherent and all(
        max(device[f"{d}_min_mm"], getattr(cfg, f"{d}_min_mm"))
        < min(device[f"{d}_max_mm"], getattr(cfg, f"{d}_max_mm"))
        for d in ("dl", "du")
    )
    if not overlap:
        with pytest.raises(ValueError, match="HELLO"):
            SupervisorSettings.from_hello(h, **configured)
        assert bool(P.hello_problems(h)) == (not coherent)
        return
    assert P.hello_problems(h) == []
    s = SupervisorSettings.from_hello(h, **configured)
    for k in SPEEDS:
        assert 0 < getattr(s, k) <= getattr(cfg, k) and getattr(s, k) <= device[k], k
    for d in ("dl", "du"):
        lo, hi = getattr(s, f"{d}_min_mm"), getattr(s, f"{d}_max_mm")
        assert lo < hi
        assert lo >= device[f"{d}_min_mm"] and lo >= getattr(cfg, f"{d}_min_mm")
        assert hi <= device[f"{d}_max_mm"] and hi <= getattr(cfg, f"{d}_max_mm")
    assert s.Fg_max_N == cfg.Fg_max_N  # what a HELLO does not carry stays configured


def test_a_narrower_device_narrows_the_limits():
    s = SupervisorSettings.from_hello(hello(v1_max_mm_s=2.0, du_min_mm=-1.0, du_max_mm=100.0))
    assert s.v1_max_mm_s == 2.0 and (s.du_min_mm, s.du_max_mm) == (-1.0, 15.0)


@pytest.mark.parametrize(
    "changes,field",
    [
        ({"dl_min_mm": 40.0, "dl_max_mm": -40.0}, "dl_min_mm"),
        ({"v1_max_mm_s": 0.0}, "v1_max_mm_s"),
        ({"a1_max_mm_s2": math.nan}, "a1_max_mm_s2"),
        ({"du_min_mm": 20.0, "du_max_mm": 30.0}, "du_min_mm"),  # no overlap with -5..15
    ],
)
def test_an_incoherent_hello_is_a_clear_error(changes, field):
    with pytest.raises(ValueError, match=field):
        SupervisorSettings.from_hello(hello(**changes))
