"""The multi-rate observer: converges on clean data, flags a stopped camera, exposes itself."""

import dataclasses
import math

import numpy as np
import pytest

from traction.control import ModeSchedule
from traction.estimation import ObserverEstimator, PaperEstimator
from traction.plant import SimulatedPlant, preset
from traction.registry import make_controller
from traction.run.loop import run_closed_loop
from traction.runlog import measurements
from traction.settings import override
from traction.studies import run_study
from traction.studies.pull import pull_reference


def clean_bench():
    """Every departure on (jaw travel, cable compliance, latency), but no sensor noise."""
    return override(
        preset("bench_ideal"),  # the first round's departures, no calibration errors
        {
            "camera": {"noise_mm": 0.0, "drop_prob": 0.0},
            "gauge": {"noise_N": 0.0, "resolution_N": 0.0},
            "encoder": {"resolution_mm": 0.0},
            "reference": {"Fp_noise_N": 0.0},
        },
    )


def pid_log(settings, duration=15.0):
    ctrl = make_controller(
        "pid", settings.forceps, settings.period_s, ModeSchedule([(0.0, "grasp"), (5.0, "pull")])
    )
    return run_closed_loop(
        SimulatedPlant(settings, seed=1),
        PaperEstimator(settings.forceps),
        ctrl,
        pull_reference(0.1, 1.0),
        duration,
        seed=1,
    )


def test_on_noise_free_data_the_observer_converges_to_the_truth():
    s = clean_bench()
    log = pid_log(s)
    obs = ObserverEstimator(s.forceps)
    est = [obs.update(m) for m in measurements(log.columns)]
    late = log["t_s"] > 8.0
    ts_err = np.array([e.ts_mm for e in est]) - log["ts_true_mm"]
    fp_err = np.array([e.Fp_N for e in est]) - log["Fp_true_N"]
    assert np.abs(ts_err[late]).max() < 2e-4  # mm: the latency is compensated, not lagged
    assert np.abs(fp_err[late]).max() < 1e-3
    dep = s.departures
    assert obs.x[0] == pytest.approx(dep.jaw_travel_mm, abs=2e-3)  # the jaw travel c0
    assert obs.x[1] == pytest.approx(1 / dep.cable_k_N_per_mm, rel=0.05)  # the compliance
    # the paper estimator holds the latest frame: on the same data it lags
    paper = PaperEstimator(s.forceps)
    p_err = np.array([paper.update(m).Fp_N for m in measurements(log.columns)]) - log["Fp_true_N"]
    assert np.abs(p_err[late]).max() > 5 * np.abs(fp_err[late]).max()


def test_a_stopped_camera_is_flagged_within_three_frame_periods_and_covariance_grows():
    s = clean_bench()
    log = pid_log(s, duration=8.0)
    ms = measurements(log.columns)
    stop = 6.0  # from here no new frame arrives
    k_stop = int(np.searchsorted(log["t_s"], stop))
    frozen = ms[k_stop - 1]
    ms = ms[:k_stop] + [
        dataclasses.replace(
            m, ts_mm=frozen.ts_mm, cam_frame_id=frozen.cam_frame_id, cam_time_s=frozen.cam_time_s
        )
        for m in ms[k_stop:]
    ]
    obs = ObserverEstimator(s.forceps)
    traces, flagged_at = [], None
    last_arrival = None
    for m in ms:
        e = obs.update(m)
        if m.time_s < stop:
            last_arrival = obs.last_arrival
        traces.append(np.trace(obs.P))
        if flagged_at is None and m.time_s >= stop and "stale" in e.problem:
            flagged_at = m.time_s
    assert flagged_at is not None and flagged_at - last_arrival <= 3 / 30 + 1e-9
    after = np.array(traces[k_stop:])
    assert np.all(np.diff(after) > 0)  # nothing corrects it: the uncertainty only grows
    assert not any("stale" in obs.update(m).problem for m in ms[:1])  # and not before


def test_the_filter_exposes_prior_posterior_gain_and_innovation():
    s = clean_bench()
    obs = ObserverEstimator(s.forceps)
    log = pid_log(s, duration=3.0)
    for m in measurements(log.columns):
        obs.update(m)
    assert obs.K.shape == (2,) and np.isfinite(obs.innovation_mm)
    assert np.trace(obs.P) < np.trace(obs.P_prior)  # a correction shrinks the covariance
    assert math.isfinite(obs.innovation_var_mm2) and obs.innovation_var_mm2 > 0


def test_estimation_study_scores_both_estimators_on_the_same_runs(tmp_path):
    s = run_study(
        "estimation",
        "pid",
        tmp_path,
        workers=1,
        progress=False,
        thetas=(30.0,),
        periods=1.0,
        preset="bench_ideal",  # the latency alone: on the hard bench hysteresis looks like lag
    )
    e = s["estimators"]
    assert set(e) == {"paper", "observer"}
    for n in e:
        assert set(e[n]) == {"Fp", "Fg"} and set(e[n]["Fp"]) == {"rms", "max", "delay_s"}
    assert e["observer"]["Fp"]["rms"] < e["paper"]["Fp"]["rms"]
    assert s["by_run"]["traction_th30"]["paper"]["Fp"]["delay_s"] >= 0.03  # the camera's lag
    assert s["by_run"]["traction_th30"]["observer"]["Fp"]["delay_s"] <= 0.01
    assert (tmp_path / "estimation_Fp.png").exists()


@pytest.mark.parametrize("name", ["paper", "compensated", "observer", "transmission"])
def test_a_nan_time_is_unhealthy_and_does_not_break_the_clock(name):
    """A measurement stamped NaN is refused as unhealthy, naming the time; the estimator goes
    on, and its staleness clock still works (a NaN first time once disabled it for good)."""
    import math

    from traction.contracts import Measurement
    from traction.estimation import make_estimator
    from traction.model.params import ModelParams

    e = make_estimator(name, ModelParams())
    first = e.update(Measurement(math.nan, 0, 0.5, 0.1, 0, 0.0, 0.0, 0.2))
    assert not first.healthy and "time" in first.problem
    est = e.update(Measurement(0.01, 1, 0.5, 0.1, 1, 0.0, 0.0, 0.2))
    assert est.healthy and math.isfinite(est.Fp_N) and math.isfinite(est.Fg_N)
    if name == "observer":  # no new frame for 2 s: the stream is stale
        for k in range(2, 202):
            est = e.update(Measurement(0.01 * k, k, 0.5, 0.1, 1, 0.0, 0.0, 0.2))
        assert "stale" in est.problem
