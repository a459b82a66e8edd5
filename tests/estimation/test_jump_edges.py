"""The camera observers' jump test at its edge: an innovation of exactly ``jump_sigma``
standard deviations is no jump, the next double above it is; and jumps are counted, not
flagged. The threshold is built from the estimator's own settings in the same operations it
uses, and each test holds both sides of the edge, so a threshold off by a rounding fails."""

from __future__ import annotations

import math

import numpy as np

from traction.contracts import Measurement
from traction.estimation.compensated import CompensatedEstimator
from traction.estimation.observer import ObserverEstimator
from traction.model.params import ModelParams


def _frame(t, ts, fid, Fd=0.5):
    """A frame captured now, the drivers at 0 (so the innovation is t_s less the offset)."""
    return Measurement(t, fid, Fd, ts, fid, t, 0.0, 0.0)


def test_the_compensated_filter_jumps_past_jump_sigma_not_at_it_and_counts_each():
    for above, jumps in ((False, 0), (True, 1)):
        e = CompensatedEstimator(ModelParams())
        edge = e.settings.jump_sigma * e.innovation_sigma_mm
        e.update(_frame(0.01, math.nextafter(edge, math.inf) if above else edge, 1))
        assert e.jumps == jumps, above
    e = CompensatedEstimator(ModelParams())
    big = 4 * e.settings.jump_sigma * e.innovation_sigma_mm
    for k, ts in enumerate((big, -big, big), start=1):  # three frames, three jumps
        e.update(_frame(0.01 * k, ts, k))
    assert e.jumps == 3


def test_the_observer_jumps_past_jump_sigma_not_at_it():
    for above, jumps in ((False, 0), (True, 1)):
        e = ObserverEstimator(ModelParams())
        s, Fd = e.settings, 0.5
        P = e.P + e.Q  # the time update before the frame's correction
        h = np.array([-1.0, -Fd])
        edge = s.jump_sigma * math.sqrt(float(h @ P @ h) + s.r_mm2)
        e.update(_frame(0.01, math.nextafter(edge, math.inf) if above else edge, 1, Fd))
        assert e.jumps == jumps, above
