"""What every estimator's estimate says of its measurement (the Estimate contract: the
reading's own fields passed on, d_p by the estimator's kinematics, the model's tissue
guesses), each non-finite input named, and the history's interpolation against its closed
form (issue 32, from the mutation run)."""

from __future__ import annotations

import dataclasses
import math
import random

import pytest

from traction.contracts import Measurement
from traction.estimation import ESTIMATORS, make_estimator
from traction.estimation.common import History
from traction.model.params import ModelParams


def stream(n=200, seed=0):
    rng = random.Random(seed)
    out, fid = [], 0
    for k in range(n):
        t = 0.01 * k
        if k % 3 == 0:
            fid += 1  # a camera frame every third period, 20 ms old
        out.append(
            Measurement(
                t,
                k,
                0.4 + 0.2 * rng.random(),
                0.05 + 0.1 * rng.random(),
                fid,
                t - 0.02,
                0.5 * t,
                0.2 + 0.1 * t,
            )  # fmt: skip
        )
    return out


@pytest.mark.parametrize("name", ESTIMATORS)
def test_an_estimate_carries_its_readings_fields_and_dp_by_its_kinematics(name):
    p = ModelParams()
    e = make_estimator(name, p)
    for m in stream():
        est = e.update(m)
        assert est.healthy, (name, est.problem)
        assert (est.time_s, est.Fd_N, est.ds_mm, est.du_mm) == (m.time_s, m.Fd_N, m.dl_mm, m.du_mm)
        assert est.camera_age_s == pytest.approx(m.camera_age_s)
        # the contract's kinematics: the paper's d_p = d_l + d_u, the others' d_l + t_s
        dp = m.dl_mm + (m.du_mm if name == "paper" else est.ts_mm)
        assert est.dp_mm == pytest.approx(dp, abs=1e-12)
        assert (est.kt_N_per_mm, est.ct_N_s_per_mm) == (p.kt_N_per_mm, p.ct_N_s_per_mm)
        for f in ("Fg_N", "Fp_N", "Fs_N", "ts_mm"):
            assert math.isfinite(getattr(est, f)), (name, f)


@pytest.mark.parametrize("name", ESTIMATORS)
@pytest.mark.parametrize(
    "fields, problem",
    [
        ({"Fd_N": math.nan}, "non-finite F_d"),
        ({"dl_mm": math.inf}, "non-finite d_l"),
        ({"du_mm": -math.inf}, "non-finite d_u"),
        ({"Fd_N": math.nan, "dl_mm": math.nan}, "non-finite F_d, d_l"),
    ],
)
def test_each_non_finite_reading_is_named(name, fields, problem):
    e = make_estimator(name, ModelParams())
    ms = stream(20)
    for m in ms[:10]:
        e.update(m)
    est = e.update(dataclasses.replace(ms[10], **fields))
    assert not est.healthy and est.problem == problem  # (a controller does not act on it)
    assert e.update(ms[11]).healthy  # and the next good reading is estimated again


def test_the_history_interpolates_linearly_holds_its_ends_and_keeps_its_horizon():
    h = History(1.0, "a")
    assert not h
    for k in range(5):  # a(t) = 3 t + 1 at t = 0, 0.5, 1, 1.5, 2
        h.append(0.5 * k, a=1.0 + 1.5 * k)
    assert h and list(h.times) == [1.0, 1.5, 2.0]  # older than 1 s before the last: gone
    assert h.at("a", 0.2) == 4.0 and h.at("a", 1.0) == 4.0  # held at the first
    assert h.at("a", 2.0) == 7.0 and h.at("a", 9.0) == 7.0  # held at the last
    for t in (1.1, 1.25, 1.5, 1.6, 1.99):
        assert h.at("a", t) == pytest.approx(3.0 * t + 1.0)
