"""Metric functions against hand-computed values."""

import math

import numpy as np
import pytest

from traction.metrics import error_stats, rise_time, run_metrics, worst_case


def test_error_stats_by_hand():
    s = error_stats(np.array([3.0, -4.0, 0.0, 1.0]))
    assert s["mean"] == pytest.approx(2.0)  # (3 + 4 + 0 + 1) / 4
    assert s["rms"] == pytest.approx(math.sqrt(26 / 4))  # (9 + 16 + 0 + 1) / 4
    assert s["max"] == 4.0
    assert error_stats(np.array([np.nan, np.nan])) == {"mean": None, "rms": None, "max": None}
    assert error_stats(np.array([np.nan, 2.0]))["mean"] == 2.0  # NaN samples are skipped


def cols(t, tg, est, ref, tp=None, ep=None, rp=None):
    z = np.zeros_like(t)
    return {
        "t_s": t,
        "Fg_target_N": tg,
        "Fg_est_N": est,
        "Fg_ref_N": ref,
        "Fp_target_N": z if tp is None else tp,
        "Fp_est_N": z if ep is None else ep,
        "Fp_ref_N": np.full_like(t, np.nan) if rp is None else rp,
    }


def test_run_metrics_window_and_signs():
    t = np.arange(6.0)
    c = cols(
        t,
        np.array([1.0, 1, 1, 1, 1, 1]),
        np.array([0.0, 0.5, 1.5, 1, 1, 3]),
        np.array([0.0, 0.5, 1.0, 1, 1, 2]),
    )
    m = run_metrics(c, t_from=1.0, t_to=4.0)  # samples 1..4
    # tracking errors 0.5, -0.5, 0, 0; estimation errors 0, 0.5, 0, 0
    assert m["Fg"]["tracking"] == pytest.approx({"mean": 0.25, "rms": math.sqrt(0.125), "max": 0.5})
    assert m["Fg"]["estimation"] == pytest.approx(
        {"mean": 0.125, "rms": math.sqrt(0.0625), "max": 0.5}
    )
    assert m["Fp"]["estimation"]["rms"] is None  # no reference sensor
    assert "tracking_true" not in m["Fg"]  # no truth in these columns
    c["Fg_true_N"] = np.array([1.0, 1.25, 1.0, 1.0, 0.0, 0.0])
    assert m["Fg"]["tracking"] == run_metrics(c, 1.0, 4.0)["Fg"]["tracking"]
    assert run_metrics(c, 1.0, 4.0)["Fg"]["tracking_true"] == pytest.approx(
        {"mean": 0.3125, "rms": math.sqrt((0.0625 + 1.0) / 4), "max": 1.0}
    )  # -0.25, 0, 0, 1


def test_worst_case_takes_each_statistic_from_its_own_worst_run():
    a = {
        "Fg": {
            "tracking": {"mean": 0.1, "rms": 0.5, "max": 0.6},
            "estimation": {"mean": None, "rms": None, "max": None},
        },
        "Fp": {
            "tracking": {"mean": 1.0, "rms": 1.0, "max": 1.0},
            "estimation": {"mean": 0.2, "rms": 0.2, "max": 0.2},
        },
    }
    b = {
        "Fg": {
            "tracking": {"mean": 0.3, "rms": 0.4, "max": 0.9},
            "estimation": {"mean": 0.05, "rms": None, "max": 0.07},
        },
        "Fp": {
            "tracking": {"mean": 0.5, "rms": 2.0, "max": 0.5},
            "estimation": {"mean": 0.1, "rms": 0.3, "max": 0.1},
        },
    }
    w = worst_case([a, b])
    assert w["Fg"]["tracking"] == {"mean": 0.3, "rms": 0.5, "max": 0.9}
    assert w["Fg"]["estimation"] == {"mean": 0.05, "rms": None, "max": 0.07}
    assert w["Fp"]["tracking"] == {"mean": 1.0, "rms": 2.0, "max": 1.0}
    assert w["Fp"]["estimation"] == {"mean": 0.2, "rms": 0.3, "max": 0.2}


def test_rise_time_of_a_ramp_and_of_a_first_order_step():
    t = np.linspace(0, 10, 10001)
    ramp = np.clip(t - 2.0, 0, 4) / 4  # 0 -> 1 between 2 and 6 s
    assert rise_time(t, ramp, 2.0, 1.0) == pytest.approx(3.2, abs=2e-3)  # 0.8 of 4 s
    tau = 0.5
    y = np.where(t < 1, 0.0, 1 - np.exp(-(t - 1) / tau))
    assert rise_time(t, y, 1.0, 1.0) == pytest.approx(tau * math.log(9), abs=2e-3)
    assert rise_time(t, 0.5 * y, 1.0, 1.0) is None  # never reaches 90 %
