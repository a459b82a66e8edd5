"""The backlash inverse: the output moves at once after a reversal, limits always kept."""

import dataclasses
import math

import numpy as np
import pytest

from traction.control.backlash import BacklashInverse
from traction.control.base import Controller
from traction.estimation import PaperEstimator
from traction.plant import Command, SimulatedPlant, preset
from traction.reference import PiecewiseLinear

REF = PiecewiseLinear((0.0, 1.0), (0.0, 0.0), (0.0, 0.0))


class Script(Controller):
    def __init__(self, cmds):
        self.cmds, self.k = list(cmds), 0

    def __call__(self, t, est, ref):
        c = self.cmds[min(self.k, len(self.cmds) - 1)]
        self.k += 1
        return Command(*c)


def plant_with_play(b):
    s = preset("bench_ideal")
    dep = dataclasses.replace(
        s.departures,
        backlash=True,
        backlash_lower_mm=b,
        backlash_upper_mm=b,
        backlash_spread=0.0,
        driver_lag=False,
        sensor_imperfections=False,
    )
    return SimulatedPlant(dataclasses.replace(s, departures=dep), seed=0)


def run(ctrl, plant, n):
    est = PaperEstimator(plant.settings.forceps)
    out, cmds = [], []
    for _ in range(n):
        m = plant.read()
        cmd = ctrl(m.time_s, est.update(m), REF)
        plant.write(cmd)
        cmds.append((cmd.u1_mm_s, cmd.u2_mm_s))
        out.append(plant.truth().du_mm)
    return np.array(out), np.array(cmds)


@pytest.mark.parametrize("with_inverse", [True, False])
def test_after_a_reversal_the_output_moves_at_once_only_with_the_inverse(with_inverse):
    b, v = 0.1, 1.0
    script = Script([(0.0, v)] * 30 + [(0.0, -v)] * 30)
    ctrl = (
        BacklashInverse(script, (b, b), 0.01, (25.0, 5.0), (4.0, 4.0)) if with_inverse else script
    )
    out, _ = run(ctrl, plant_with_play(b), 60)
    moved = np.flatnonzero(np.diff(out[29:]) < -1e-9)  # periods after the reversal
    first = int(moved[0]) if moved.size else None
    if with_inverse:
        assert first is not None and first <= 3  # the move limit spreads the catch-up
    else:  # the motor crosses b at v: b / (v T) periods of no output motion
        assert first is not None and first >= round(b / (v * 0.01)) - 1


def test_move_and_speed_limits_hold_whatever_the_inner_controller_asks():
    inner = Script([(2.0, 2.0), (4.0, 4.0), (0.0, 0.0), (-5.0, 5.0), (30.0, -9.0), (0.01, 0.0)])
    ctrl = BacklashInverse(inner, (0.05, 0.05), 0.01, (25.0, 5.0), (4.0, 4.0))
    _, cmds = run(ctrl, plant_with_play(0.05), 12)
    moves = np.abs(np.diff(np.vstack([[0.0, 0.0], cmds]), axis=0))
    assert np.all(moves <= 4.0 + 1e-12)
    assert np.all(np.abs(cmds[:, 0]) <= 25.0) and np.all(np.abs(cmds[:, 1]) <= 5.0)
    assert all(type(x) is float for x in cmds.ravel().tolist())


def test_garbage_passes_through_for_the_supervisor_and_zero_play_is_the_identity():
    est = PaperEstimator(preset("bench_ideal").forceps).update(SimulatedPlant("bench_ideal").read())
    bad = BacklashInverse(Script([(math.nan, 1.0)]), (0.05, 0.05), 0.01, (25, 5), (4, 4))
    assert math.isnan(bad(0.0, est, REF).u1_mm_s)
    for garbage in (10**400, "5", True):  # not a float at all: untouched, and no exception
        worse = BacklashInverse(Script([(garbage, 1.0)]), (0.05, 0.05), 0.01, (25, 5), (4, 4))
        assert worse(0.0, est, REF).u1_mm_s is garbage
    nan_enc = dataclasses.replace(est, du_mm=math.nan)
    ok = BacklashInverse(Script([(1.0, 1.0)]), (0.05, 0.05), 0.01, (25, 5), (4, 4))
    assert ok(0.0, nan_enc, REF) == Command(1.0, 1.0)
    same = BacklashInverse(Script([(1.0, -2.0), (-3.0, 2.0)]), (0.0, 0.0), 0.01, (25, 5), (9, 9))
    assert [same(0.0, est, REF) for _ in range(2)] == [Command(1.0, -2.0), Command(-3.0, 2.0)]
    with pytest.raises(ValueError, match="backlash"):
        BacklashInverse(Script([]), (-1.0, 0.0), 0.01, (25, 5), (4, 4))


def test_attributes_go_through_to_the_inner_controller():
    """The resection sets the MPC's dp_origins through whatever wraps it."""
    inner = Script([(0.0, 0.0)])
    inner.dp_origins = (0.0, 0.0)
    w = BacklashInverse(inner, (0.02, 0.02), 0.01, (25, 5), (4, 4))
    w.dp_origins = (3.0, 1.0)
    assert inner.dp_origins == (3.0, 1.0) and w.dp_origins == (3.0, 1.0)
    assert w.b == (0.02, 0.02) and not hasattr(inner, "b")
