"""The paper's PID: arithmetic by hand, and each mode's behaviour on the simulated bench."""

import dataclasses
import json
import math

import numpy as np
import pytest

from traction.control import ModeSchedule
from traction.estimation import ObserverEstimator, PaperEstimator
from traction.model import gain_schedule
from traction.pid_baseline import PID, PaperPID, PIDSettings
from traction.plant import SimulatedPlant, preset
from traction.reference import PiecewiseLinear, traction_profile
from traction.registry import make_controller
from traction.run.loop import run_closed_loop
from traction.settings import SettingsError


def test_pid_terms_against_a_hand_computed_sequence():
    pid = PID(kp=2.0, ki=0.5, kd=0.1, period_s=0.1, filter_s=0.0)
    # e:        1      2       0      -1
    # I:      0.1    0.3     0.3     0.2        (I += T e)
    # D:        0     10     -20     -10        ((e - e_prev) / T, none at the first step)
    # u = 2e + 0.5 I + 0.1 D
    want = [2.05, 5.15, -1.85, -2.9]
    got = [pid.step(e) for e in (1.0, 2.0, 0.0, -1.0)]
    assert got == pytest.approx(want, abs=1e-12)
    assert pid.terms == pytest.approx((-2.0, 0.1, -1.0))


def test_derivative_filter_by_hand():
    pid = PID(kp=0.0, ki=0.0, kd=1.0, period_s=0.1, filter_s=0.1)  # a = 0.5
    got = [pid.step(e) for e in (1.0, 2.0, 0.0, -1.0)]
    # D = 0.5 D_prev + 0.5 raw with raw = 0, 10, -20, -10
    assert got == pytest.approx([0.0, 5.0, -7.5, -8.75], abs=1e-12)


def test_published_gains_are_the_defaults():
    s = PIDSettings()
    assert (s.kp1, s.ki1, s.kd1) == (20.0, 1.0, 1.0)
    assert (s.kp2, s.ki2, s.kd2) == (10.0, 2.0, 5.0)


def run(schedule, ref, duration, settings=None, plant_settings=None, seed=3):
    s = plant_settings or preset("bench_ideal")  # the PID as published, on a known plant
    ctrl = PaperPID(s.forceps, settings or PIDSettings(period_s=s.period_s), schedule)
    plant = SimulatedPlant(s, seed=seed)
    return run_closed_loop(plant, PaperEstimator(s.forceps), ctrl, ref, duration, seed=seed)


GRASP = PiecewiseLinear((0.0, 1.0, 3.0, 6.0), (0.0, 0.0, 0.3, 0.3), (0.0, 0.0, 0.0, 0.0))


def test_mode_one_gain_scheduling_and_first_command():
    s = preset("bench")
    ctrl = make_controller("pid", s.forceps, s.period_s, ModeSchedule.constant("grasp"))
    assert ctrl.f_theta == pytest.approx(gain_schedule(s.forceps))
    est = PaperEstimator(s.forceps).update(SimulatedPlant(s).read())
    ref = PiecewiseLinear((0.0, 1.0), (0.1, 0.1), (0.0, 0.0))
    cmd = ctrl(0.0, est, ref)
    e = 0.1 - est.Fg_N
    # first step: P + I (T e) and no derivative yet; d_u = 0 < guard, so the ratio is 1
    assert cmd.u2_mm_s == pytest.approx(ctrl.f_theta * (20 * e + 1 * 0.01 * e))
    assert cmd.u1_mm_s == pytest.approx(-cmd.u2_mm_s)


def test_mode_one_keeps_the_jaws_still_while_the_grasp_rises():
    on = run(ModeSchedule.constant("grasp"), GRASP, 6.0)
    off = run(ModeSchedule.constant("grasp"), GRASP, 6.0, PIDSettings(grasp_compensation=False))
    for log in (on, off):
        assert abs(log["Fg_true_N"][-1] - 0.3) < 0.02  # the grasp reaches its target
    dp_on, dp_off = np.abs(on["dp_true_mm"]).max(), np.abs(off["dp_true_mm"]).max()
    # without compensation the jaws move by the whole spring deformation
    assert dp_off == pytest.approx(np.abs(off["ts_true_mm"]).max(), rel=0.05)
    assert dp_on < 0.35 * dp_off


def test_mode_two_never_moves_the_upper_driver():
    ref = PiecewiseLinear((0.0, 2.0, 6.0), (0.2, 0.2, 0.2), (0.0, 1.0, 1.0))
    log = run(ModeSchedule.constant("pull"), ref, 6.0)
    assert np.all(log["u2_mm_s"] == 0.0) and np.all(log["u2_applied_mm_s"] == 0.0)
    assert np.all(log["du_mm"] == log["du_mm"][0])
    assert abs(log["Fp_true_N"][-1] - 1.0) < 0.05


def test_pull_with_upper_locked_lets_the_grasp_drift_and_simultaneous_holds_it():
    ref = traction_profile()
    joint = run(ModeSchedule.constant("joint"), ref, 25.0)
    locked = run(ModeSchedule([(0.0, "joint"), (8.0, "pull")]), ref, 25.0)
    pull = joint["t_s"] >= 8.0
    dev_joint = np.abs(joint["Fg_true_N"][pull] - 0.2).max()
    dev_locked = np.abs(locked["Fg_true_N"][pull] - 0.2).max()
    assert dev_joint < 0.03  # within a 15 % band while F_p ramps to 2 N
    assert dev_locked > 3 * dev_joint  # the coupling F_g = G (F_p + F_s) unchecked
    assert np.abs(joint["Fp_true_N"][joint["t_s"] > 22] - 2.0).max() < 0.06


def test_mode_switch_starts_the_new_loop_clean_and_unhealthy_input_holds():
    s = preset("bench")
    ctrl = PaperPID(s.forceps, schedule=ModeSchedule([(0.0, "grasp"), (1.0, "joint")]))
    est = PaperEstimator(s.forceps).update(SimulatedPlant(s).read())
    ref = PiecewiseLinear((0.0, 2.0), (0.2, 0.2), (0.5, 0.5))
    ctrl(0.0, est, ref)
    ctrl.pid2.integral = 99.0  # would be stale if the pull loop were not reset
    ctrl(1.0, est, ref)
    assert ctrl.mode == "joint" and ctrl.pid2.integral == pytest.approx(0.01 * (0.5 - est.Fp_N))
    bad = dataclasses.replace(est, healthy=False, Fg_N=math.nan)
    cmd = ctrl(1.01, bad, ref)
    assert (cmd.u1_mm_s, cmd.u2_mm_s) == (0.0, 0.0)
    with pytest.raises(ValueError, match="unknown mode"):
        ctrl.set_mode("squeeze")


def test_compensation_ratio_uses_the_encoder_du_whatever_the_estimator():
    """u1 = -(t_s / d_u) u2 with d_u from the encoder: under the observer d_p - d_s = t_s, so
    a ratio formed from the model state would be exactly 1."""
    s = preset("bench")
    seen = []

    class Recording(PaperPID):
        def __call__(self, t, est, ref):
            cmd = super().__call__(t, est, ref)
            seen.append((self.ratio, est.ts_mm, obs.du))
            return cmd

    class Observed(ObserverEstimator):
        def update(self, m):
            self.du = m.du_mm
            return super().update(m)

    obs = Observed(s.forceps)
    ctrl = Recording(s.forceps, PIDSettings(period_s=s.period_s), ModeSchedule.constant("grasp"))
    run_closed_loop(SimulatedPlant(s, seed=3), obs, ctrl, GRASP, 4.0, seed=3)
    guard = ctrl.settings.du_guard_mm
    checked = [(r, ts, du) for r, ts, du in seen if abs(du) >= guard]
    assert len(checked) > 50  # the grasp moved the upper driver past the guard
    for r, ts, du in checked:
        assert r == pytest.approx(min(max(ts / du, 0.0), 1.0), abs=1e-12)
    assert max(abs(r - 1.0) for r, _, _ in checked) > 0.02  # not the degenerate 1


def test_compensation_ratio_follows_du_not_the_model_state():
    s = preset("bench")
    ctrl = PaperPID(s.forceps)
    est = PaperEstimator(s.forceps).update(SimulatedPlant(s).read())
    # d_p - d_s = t_s here (as under the observer), but the encoder says d_u = 0.4 mm
    e = dataclasses.replace(est, dp_mm=1.3, ds_mm=1.0, ts_mm=0.3, du_mm=0.4)
    assert ctrl.compensation_ratio(e) == pytest.approx(0.75)
    assert ctrl.compensation_ratio(dataclasses.replace(e, ts_mm=0.5)) == 1.0  # clipped
    assert ctrl.compensation_ratio(dataclasses.replace(e, du_mm=0.01)) == 1.0  # guard
    assert ctrl.compensation_ratio(dataclasses.replace(e, du_mm=math.nan)) == 1.0  # guard


def test_a_step_the_supervisor_slows_does_not_wind_up_the_integral():
    """Anti-windup (issue 32: ``unwind()`` made a no-op passed every test). A 1 N F_p step
    with the lower driver capped at 1 mm/s: the supervisor scales the PID's commands for most
    of the rise. Conditional integration keeps the true F_p's overshoot at 0.04 N (measured);
    without it the integral winds up over the capped rise and the true F_p overshoots by
    0.55 N."""
    from traction.run import RigSpec, assemble

    ref = PiecewiseLinear(
        (0.0, 1.0, 3.0, 3.01, 12.0), (0.0, 0.2, 0.2, 0.2, 0.2), (0.0, 0.0, 0.0, 1.0, 1.0)
    )
    spec = RigSpec(
        plant="bench", controller="pid", reference=ref, duration_s=12.0,
        supervisor={"v1_max_mm_s": 1.0},
    )  # fmt: skip
    rig = assemble(spec)
    with rig.plant:
        log = rig.run()
    i = np.searchsorted(log["t_s"], 3.0)
    assert "speed_scaled" in {e.kind for e in log.events}  # the cap acted
    assert np.max(log["Fp_true_N"][i:]) - 1.0 < 0.15


# -- what mutation testing (benchmarks/mutation.py) found unguarded -------------------------


def test_a_pid_refuses_a_period_that_is_not_positive():
    with pytest.raises(SettingsError, match="period_s = 0.0 must be > 0"):
        PID(1.0, 1.0, 1.0, period_s=0.0, filter_s=0.1)


def test_unwind_takes_back_exactly_the_last_step_and_only_once():
    """Conditional integration: after ``unwind`` the integral is what it was before the last
    step, and a second ``unwind`` (or one on a fresh or reset PID) takes back nothing."""
    pid = PID(kp=0.0, ki=1.0, kd=0.0, period_s=0.1, filter_s=0.0)
    pid.unwind()
    assert pid.integral == 0.0
    pid.step(1.0)
    pid.step(2.0)
    before = pid.integral
    pid.step(5.0)
    pid.unwind()
    assert pid.integral == pytest.approx(before)
    pid.unwind()
    assert pid.integral == pytest.approx(before)
    pid.reset()
    assert pid.terms == (0.0, 0.0, 0.0)  # a reset PID reports no action
    pid.unwind()
    assert pid.integral == 0.0


def _est():
    s = preset("bench")
    est = PaperEstimator(s.forceps).update(SimulatedPlant(s).read())
    # an F_g and an F_p error both, and a spring ratio t_s / d_u = 0.6 inside the clip
    return s, dataclasses.replace(est, Fg_N=0.05, Fp_N=0.2, ts_mm=0.3, du_mm=0.5)


REF = PiecewiseLinear((0.0, 10.0), (0.2, 0.2), (0.5, 0.5))


def _first(mode, **kw):
    s, est = _est()
    ctrl = PaperPID(s.forceps, PIDSettings(period_s=s.period_s, **kw), ModeSchedule.constant(mode))
    return ctrl(0.0, est, REF)


def test_joint_mode_is_the_sum_of_the_grasp_and_the_pull_modes():
    """Simultaneous mode: Mode I's commands on both drivers plus Mode II's on the lower one."""
    grasp, pull, joint = _first("grasp"), _first("pull"), _first("joint")
    assert joint.u2_mm_s == pytest.approx(grasp.u2_mm_s) and grasp.u2_mm_s != 0.0
    assert joint.u1_mm_s == pytest.approx(grasp.u1_mm_s + pull.u1_mm_s)
    assert grasp.u1_mm_s == pytest.approx(-0.6 * grasp.u2_mm_s)  # the spring compensation


def test_joint_compensation_off_drops_the_compensation_in_joint_mode_only():
    joint = _first("joint", joint_compensation=False)
    assert joint.u1_mm_s == pytest.approx(_first("pull").u1_mm_s)  # Mode II alone
    grasp = _first("grasp", joint_compensation=False)
    assert grasp.u1_mm_s == pytest.approx(-0.6 * grasp.u2_mm_s)  # Mode I keeps it
    off = _first("joint", grasp_compensation=False)
    assert off.u1_mm_s == pytest.approx(_first("pull").u1_mm_s)


def test_without_gain_scheduling_the_grasp_gain_is_the_published_one():
    s, est = _est()
    on = _first("grasp")
    off = _first("grasp", gain_scheduling=False)
    e = 0.2 - est.Fg_N
    assert off.u2_mm_s == pytest.approx(20 * e + 1 * s.period_s * e)  # f(theta) = 1
    assert on.u2_mm_s == pytest.approx(gain_schedule(s.forceps) * off.u2_mm_s)


MODES = ("grasp", "pull", "joint")


@pytest.mark.parametrize("was", MODES)
@pytest.mark.parametrize("now", MODES)
def test_a_loop_active_across_a_switch_keeps_its_state_and_a_new_one_starts_clean(was, now):
    """Modes I (pid1: grasp, joint) and II (pid2: pull, joint): a switch resets a loop that
    becomes active and keeps one that was active already."""
    s, _ = _est()
    ctrl = PaperPID(s.forceps)
    ctrl.set_mode(was)
    ctrl.pid1.integral, ctrl.pid2.integral = 7.0, 9.0  # the loops' history
    ctrl.set_mode(now)
    for pid, modes, old in (
        (ctrl.pid1, ("grasp", "joint"), 7.0),
        (ctrl.pid2, ("pull", "joint"), 9.0),
    ):
        if now in modes:
            assert pid.integral == (old if was in modes else 0.0), (was, now)


def test_a_period_held_without_calling_the_controller_takes_back_nothing():
    """``command_sent(limited=True)`` after a period the supervisor held without calling the
    controller (no step since the last ``command_sent``) leaves the integrals alone."""
    s, est = _est()
    ctrl = PaperPID(s.forceps, PIDSettings(period_s=s.period_s))
    cmd = ctrl(0.0, est, REF)
    ctrl.command_sent(cmd, limited=False)
    i1, i2 = ctrl.pid1.integral, ctrl.pid2.integral
    ctrl.command_sent(cmd, limited=True)
    assert (ctrl.pid1.integral, ctrl.pid2.integral) == (i1, i2)


def test_the_compensation_guard_is_strictly_below_du_guard():
    s, est = _est()
    ctrl = PaperPID(s.forceps)
    g = ctrl.settings.du_guard_mm
    e = dataclasses.replace(est, ts_mm=0.4 * g, du_mm=g)
    assert ctrl.compensation_ratio(e) == pytest.approx(0.4)  # |d_u| = guard: computed
    assert ctrl.compensation_ratio(dataclasses.replace(e, du_mm=0.999 * g)) == 1.0


def test_describe_is_what_meta_json_records_of_the_pid():
    """The keys a run's meta.json carries (a public interface), and values that rebuild the
    same controller: settings that round-trip and f(theta) as the first command shows it."""
    s, est = _est()
    settings = PIDSettings(period_s=s.period_s, kp1=7.0)
    ctrl = PaperPID(s.forceps, settings, ModeSchedule([(0.0, "grasp"), (2.0, "joint")]))
    d = json.loads(json.dumps(ctrl.describe()))
    assert set(d) == {"controller", "settings", "schedule", "f_theta"}
    assert d["controller"] == "pid"
    assert PIDSettings(**d["settings"]) == settings
    assert d["schedule"] == [[0.0, "grasp"], [2.0, "joint"]]
    cmd = ctrl(0.0, est, REF)
    e = 0.2 - est.Fg_N
    assert d["f_theta"] == pytest.approx(cmd.u2_mm_s / (7.0 * e + 1.0 * s.period_s * e))
