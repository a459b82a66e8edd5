"""The closed loop, its run log on disk, and the CLI commands of the foundation."""

import dataclasses
import json
import math

import numpy as np
import pytest

from traction.cli import main
from traction.control import DecoupledP, Feedforward
from traction.control.base import Controller
from traction.estimation import PaperEstimator
from traction.model import grasp_ratio
from traction.pid_baseline import PaperPID
from traction.plant import SimulatedPlant, preset
from traction.reference import PiecewiseLinear, make_profile, step, traction_profile
from traction.registry import make_controller
from traction.run.loop import LoopError, run_closed_loop
from traction.runlog import COLUMNS, RunLog
from traction.supervisor import Supervisor, SupervisorSettings

REQUIRED = (
    "t_s, Fg_target_N, Fp_target_N, Fg_est_N, Fp_est_N, Fg_ref_N, Fp_ref_N, Fg_true_N, "
    "Fp_true_N, Fd_N, ts_mm, dl_mm, du_mm, u1_mm_s, u2_mm_s, u1_applied_mm_s, u2_applied_mm_s"
).split(", ")


def run(settings="bench", controller=None, ref=None, seed=1, duration=None, supervisor=None):
    plant = SimulatedPlant(settings, seed=seed)
    s = plant.settings
    ctrl = controller or DecoupledP(s.forceps)
    return run_closed_loop(
        plant,
        PaperEstimator(s.forceps),
        ctrl,
        ref or traction_profile(),
        duration,
        seed=seed,
        supervisor=supervisor,
    )


def test_log_has_the_public_columns_and_one_row_per_period():
    log = run(duration=3.0)
    assert set(REQUIRED) <= set(log.columns)
    assert len(log) == 300
    np.testing.assert_allclose(np.diff(log["t_s"]), 0.01, atol=1e-12)
    assert log.meta["status"] == "complete" and log.meta["seed"] == 1
    assert log.meta["plant"]["settings"]["preset"] == "bench"


def test_closed_loop_tracks_the_traction_profile_on_the_bench():
    log = run()
    t = log["t_s"]
    hold = t > 22.0  # end of the last hold phase
    assert np.abs(log["Fp_true_N"][hold] - 2.0).max() < 0.05
    assert np.abs(log["Fg_true_N"][hold] - 0.2).max() < 0.03


def test_on_the_papers_model_the_papers_estimator_reads_the_true_forces():
    """The estimator's equations against the simulated plant's mechanics (another code, its
    own state): where the plant is the paper's model, F_g read from the gauge and the camera
    is the true F_g (measured: exact), and F_p within the damper's share and the gauge's
    noise (measured: 0.017 N at most, 0.006 N RMS). (It replaces a test that restated the
    estimator's own identity, issue 32.)"""
    s = preset("bench").paper_model()
    log = run(s, PaperPID(s.forceps), duration=12.0)
    assert np.max(log["Fp_true_N"]) > 0.5  # a pull, not a rest
    np.testing.assert_allclose(log["Fg_est_N"], log["Fg_true_N"], atol=1e-9)
    assert np.max(np.abs(log["Fp_est_N"] - log["Fp_true_N"])) < 0.03


def test_feedforward_is_open_loop_and_exact_on_the_paper_model():
    s = preset("bench").paper_model()
    ref = PiecewiseLinear((0.0, 2.0, 4.0), (0.0, 0.15, 0.15), (0.0, 0.0, 0.5))
    log = run(s, Feedforward(s.forceps, s.period_s), ref, duration=4.0)
    # the nominal model is the truth here: the static inverse holds exactly, plus the damper's
    # force c_t d_p' from the velocity of the period before
    ct, G = s.forceps.ct_N_s_per_mm, grasp_ratio(s.forceps)
    vp = np.concatenate([[0.0], (log["u1_applied_mm_s"] + log["u2_applied_mm_s"])[:-1]])
    assert np.abs(vp).max() > 0.1
    np.testing.assert_allclose(log["Fp_true_N"], log["Fp_target_N"] + ct * vp, atol=1e-9)
    np.testing.assert_allclose(log["Fg_true_N"], log["Fg_target_N"] + G * ct * vp, atol=1e-9)


def test_commands_beyond_the_limits_are_scaled_or_clipped_and_never_hidden():
    s = preset("bench")
    ref = step("Fg", 0.35, at_s=0.1, duration_s=1.0)
    fast = DecoupledP(s.forceps)
    fast.settings = type(fast.settings)(kg_per_s=400.0, kp_per_s=2.0)  # demands > 5 mm/s
    # without the supervisor the plant clips, flags and logs it
    off = Supervisor(SupervisorSettings(enabled=False))
    log = run(s, fast, ref, duration=1.0, supervisor=off)
    clipped = np.abs(log["u2_mm_s"]) > s.upper.v_max_mm_s
    assert clipped.any()
    np.testing.assert_allclose(np.abs(log["u2_applied_mm_s"][clipped]), s.upper.v_max_mm_s)
    assert log.events_of("command_clipped")
    # with it (the default), commands are scaled to the limits and the scaling is logged
    log = run(s, fast, ref, duration=1.0)
    assert np.all(np.abs(log["u2_mm_s"]) <= s.upper.v_max_mm_s + 1e-12)
    assert np.any(np.abs(log["u2_ctrl_mm_s"]) > s.upper.v_max_mm_s)  # the controller's own
    assert log.events_of("speed_scaled") and not log.events_of("command_clipped")
    np.testing.assert_allclose(log["u2_applied_mm_s"], log["u2_mm_s"])


def test_run_log_round_trips_bit_exactly(tmp_path):
    log = run(duration=2.0)
    log.save(tmp_path / "r")
    back = RunLog.load(tmp_path / "r")
    assert list(back.columns) == list(COLUMNS)
    for c in COLUMNS:
        assert np.array_equal(back[c], log[c], equal_nan=True), c
    assert back.meta["seed"] == 1
    assert [e.kind for e in back.events] == [e.kind for e in log.events]


class Exploding(Controller):
    name = "exploding"

    def __call__(self, t, est, ref):
        if t >= 0.5:
            raise RuntimeError("boom")
        return make_controller("hold", preset("bench").forceps, 0.01)(t, est, ref)


def test_a_raising_controller_is_held_then_stopped_by_the_supervisor():
    log = run(controller=Exploding(), duration=2.0)
    assert log.meta["status"] == "complete" and len(log) == 200
    kinds = [e.kind for e in log.events]
    assert "controller_error" in kinds and "controller_repeated_errors" in kinds
    late = log["t_s"] >= 0.53
    assert np.all(log["sup_mode"][late] == 4)  # latched stop
    assert np.all(log["u1_mm_s"][late] == 0.0) and np.all(log["u2_mm_s"][late] == 0.0)


class BrokenPlant(SimulatedPlant):
    def write(self, cmd):
        if self.read().time_s >= 0.5:
            raise OSError("driver board on fire")
        super().write(cmd)


def test_a_failing_plant_keeps_the_partial_log():
    with pytest.raises(LoopError, match="on fire") as info:
        run_closed_loop(
            BrokenPlant("bench"),
            PaperEstimator(preset("bench").forceps),
            make_controller("hold", preset("bench").forceps, 0.01),
            traction_profile(),
            2.0,
        )
    log = info.value.runlog
    assert len(log) == 51 and log.meta["status"].startswith("error")
    assert log.events_of("loop_error")


class GarblingPlant(SimulatedPlant):
    """Readings with fields that are not numbers (a device's garbage decoded as is)."""

    def read(self):
        m = super().read()
        if m.time_s >= 0.2:
            return dataclasses.replace(m, Fd_N="abc", seq=None, cam_time_s=10**400, flags=2.5)
        return m


@pytest.mark.parametrize("stream", [False, True])
def test_readings_that_are_not_numbers_are_logged_as_nan_and_held(tmp_path, stream):
    """The log keeps a row for every period whatever the plant put in it (NaN where it put
    no number), in memory as on disk, and the supervisor holds: never a traceback."""
    plant = GarblingPlant("bench", seed=0)
    log = run_closed_loop(
        plant,
        PaperEstimator(plant.settings.forceps),
        make_controller("pid", plant.settings.forceps, 0.01),
        traction_profile(),
        0.5,
        out_dir=tmp_path / "run" if stream else None,
    )
    assert len(log) == 50 and log.meta["status"] == "complete"
    late = log["t_s"] >= 0.21
    assert np.isnan(log["Fd_N"][late]).all() and np.isnan(log["cam_age_s"][late]).all()
    assert np.all(log["sup_mode"][late] == 1)  # held: sensor_invalid


def test_unhealthy_estimate_holds_still():
    plant = SimulatedPlant("bench", seed=0)
    est = PaperEstimator(plant.settings.forceps).update(
        dataclasses.replace(plant.read(), ts_mm=math.nan)
    )
    assert not est.healthy and "t_s" in est.problem
    cmd = DecoupledP(plant.settings.forceps)(0.0, est, traction_profile())
    assert (cmd.u1_mm_s, cmd.u2_mm_s) == (0.0, 0.0)


def test_cli_model_json_prints_the_named_keys(capsys):
    assert main(["model", "--theta", "30", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"A", "B", "C", "D", "G", "f", "rank_ctrb", "rank_obsv"} <= set(out)
    assert out["rank_ctrb"] == 2 and out["rank_obsv"] == 2
    assert out["B"] == [[1.0, 1.0], [1.0, 0.0]]


def test_cli_simulate_writes_run_and_figure(tmp_path, capsys):
    out = tmp_path / "demo"
    rc = main(
        [
            "simulate",
            "--profile",
            "traction",
            "--theta",
            "30",
            "--seed",
            "1",
            "--duration",
            "3",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    for name in ("run.csv", "events.csv", "meta.json", "run.png"):
        assert (out / name).stat().st_size > 0
    assert (out / "run.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    log = RunLog.load(out)
    assert log.meta["plant"]["settings"]["forceps"]["theta_deg"] == 30.0
    # the run's own summary: printed, and in summary.json, from the log's columns
    printed = capsys.readouterr().out
    assert "F_p: tracking rms/max" in printed and "true rms/max" in printed
    summary = json.loads((out / "summary.json").read_text())
    err = log["Fp_target_N"] - log["Fp_true_N"]
    assert summary["Fp"]["tracking_true"]["max"] == pytest.approx(np.nanmax(np.abs(err)))
    assert summary["Fg_true_max_N"] == pytest.approx(np.nanmax(log["Fg_true_N"]))
    assert (summary["slips"], summary["fallback_steps"]) == (0, 0)


def test_cli_reports_bad_input_clearly(tmp_path, capsys):
    assert main(["model", "--theta", "80", "--json"]) == 2
    assert "theta_deg = 80.0 is outside the jaw's range" in capsys.readouterr().err
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[plant.tissue]\nk0_N_per_mm = -1\n")
    rc = main(["simulate", "--config", str(cfg), "--out", str(tmp_path / "x")])
    assert rc == 2
    assert "plant.tissue: TissueSettings.k0_N_per_mm = -1.0 is out of range" in (
        capsys.readouterr().err
    )


def test_profiles_by_name():
    assert make_profile("traction").at(13.0) == pytest.approx((0.2, 1.0))
    with pytest.raises(ValueError, match="unknown profile"):
        make_profile("wiggle")
