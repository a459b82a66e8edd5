"""The gauge's drift caught from the tissue (issue 32, hazard 1): at -0.1 and -0.3 N/s the
true F_p reached 3.2-5.9 N against 2.4 N with every controller and nothing fired.

Each case is a closed loop on the campaign's bench with the fault injected by the campaign's
own plant; the truth the assertions use is the simulated plant's true forces.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests import factories
from traction.plant import SimulatedPlant, preset
from traction.reference import traction_profile
from traction.run import RigSpec, assemble
from traction.run.loop import run_closed_loop
from traction.settings import override
from traction.studies.fault_injection import (
    CAMPAIGN_FG_LIMIT_N,
    CAMPAIGN_FP_LIMIT_N,
    TOLERANCE,
    FaultyPlant,
)
from traction.supervisor import SupervisorSettings
from traction.supervisor.drift import DriftMonitor

LIMITS = {"Fg_max_N": CAMPAIGN_FG_LIMIT_N, "Fp_max_N": CAMPAIGN_FP_LIMIT_N}
#: the MPC on its generated step: these test the supervisor, not the solver (a third of the time)
pytestmark = pytest.mark.usefixtures("generated_mpc")


def drifting(pair: str, rate: float | None, onset: float, plant: str = "bench", seconds=25.0):
    s = override(preset(plant), {"forceps": {"theta_deg": 30.0}})
    rig = assemble(
        RigSpec(
            s, pair, reference=traction_profile(), duration_s=seconds, seed=1, supervisor=LIMITS
        )
    )
    inner = SimulatedPlant(rig.settings, seed=1)
    p = inner if rate is None else FaultyPlant(inner, f"gauge_drift_{rate:+g}", onset, 1)
    log = run_closed_loop(
        p, rig.estimator, rig.controller, traction_profile(), seconds, seed=1,
        supervisor=rig.supervisor,
    )  # fmt: skip
    return log, [e for e in log.events if e.kind == "gauge_drift"]


def held(log) -> bool:
    return (
        log["Fp_true_N"].max() <= (1 + TOLERANCE) * CAMPAIGN_FP_LIMIT_N
        and log["Fg_true_N"].max() <= (1 + TOLERANCE) * CAMPAIGN_FG_LIMIT_N
    )


@pytest.mark.parametrize(
    "pair,rate,onset,word",
    [
        ("pid+paper", -0.1, 19.0, "on"),  # the hold: the jaws creep on at a steady F_p*
        ("mpc+transmission", -0.03, 19.0, "on"),
        ("pid+transmission", +0.1, 19.0, "back"),  # drifting up: the jaws let back
        ("pid+transmission", -0.1, 0.0, "on"),  # before the grasp: caught in its hold
    ],
)
def test_a_creep_at_a_steady_target_is_the_gauge_drifting(pair, rate, onset, word):
    log, fired = drifting(pair, rate, onset)
    assert fired, f"{pair} {rate:+g} N/s from {onset} s went unseen"
    assert fired[0].time_s >= onset and f"moved {word}" in fired[0].message
    assert fired[0].data["reaction"] == "stop"
    assert held(log), (log["Fp_true_N"].max(), log["Fg_true_N"].max())


def test_the_tissue_softening_in_a_ramp_is_a_zero_drifting_down():
    log, fired = drifting("pid+transmission", -0.3, 12.0)
    assert fired and "secant fell" in fired[0].message
    assert 12.0 <= fired[0].time_s < 13.5
    assert held(log)


def _stretch(F: float) -> float:
    """The stretch (mm) of a strain-stiffening tissue F = 0.05 x + 0.02 x^2 (N) at F."""
    return (-0.05 + math.sqrt(0.0025 + 0.08 * max(F, 0.0))) / 0.04


def _pull(drift=0.0, cycle=0.0, onset=6.0, T=0.01, seconds=10.0, settings=None):
    """A grasped tissue pulled by a 0.2 N/s ramp from 1 s, its estimate held on the ramp
    (plus a limit cycle of ``cycle`` N at 0.8 Hz, as the MPC at k_t -50 % swings); the gauge's
    zero drifting at ``drift`` N/s from ``onset``, so the true force runs ahead of the
    estimate and the jaws, at the tissue's true stretch, with it. The monitor's findings."""
    mon, sup = DriftMonitor(settings or SupervisorSettings(), T), Sup()
    for k in range(int(seconds / T)):
        t = k * T
        target = 0.2 * max(t - 1.0, 0.0)
        wobble = cycle * math.sin(2 * math.pi * 0.8 * t) if t > 1.0 else 0.0
        est = target + wobble
        true = est - drift * max(t - onset, 0.0)
        m = factories.measurement(t, T, ts_mm=0.0, dl_mm=_stretch(true))
        mon.update(t, m, factories.estimate(t, Fg_N=0.2, Fp_N=est), target, sup)
    return [a for a in sup.asked if a[1] == "gauge_drift"]


@pytest.mark.parametrize("cycle", [0.0, 0.03, 0.05])
def test_a_limit_cycle_along_the_tissue_is_no_drift(cycle):
    """A 0.05 N cycle swings the estimate's rate -0.05 to 0.45 N/s, and the jaws back and
    forth: the rule before the secant (the jaws' speed over its lowest in the ramp) stopped
    such a run; along the stretch it is one curve."""
    assert _pull(cycle=cycle) == []


@pytest.mark.parametrize("drift,cycle,by", [(-0.3, 0.0, 7.0), (-0.1, 0.0, 8.0), (-0.1, 0.05, 8.0)])
def test_a_zero_drifting_down_in_a_ramp_lowers_the_secant(drift, cycle, by):
    """At -0.1 N/s in the 0.2 N/s ramp the secant falls to 2/3 of the tissue's; the stop comes
    within 2 s of the onset (6 s), limit cycle or not."""
    fired = _pull(drift=drift, cycle=cycle)
    assert fired and 6.0 < fired[0][0] < by and "secant fell" in fired[0][3]


def test_the_mpc_in_a_limit_cycle_at_half_the_stiffness_raises_no_drift():
    """The mismatch study's MPC at k_t -50 %, theta 10 (no fault) limit-cycles through the pull
    (its jaws' speed swings 0.25-1.5 mm/s at 0.8 Hz): the speed rule stopped it at 11.47 s."""
    from traction.studies import mismatch
    from traction.studies.base import execute

    spec = mismatch.specs("mpc+observer", None, thetas=(10.0,), levels=(-0.5,))[0]
    r = execute(spec)
    assert [e for e in r["events"] if e[1] == "gauge_drift"] == []
    assert r["limits"]["supervisor_reactions"] == 0
    # the case it stands for: the jaws' speed (over 0.5 s) swings from under 0.4 mm/s to over
    # 1 mm/s again and again (3 times in 8.5-14 s; once, the ramp's start, at 0 % mismatch)
    t, x = r["trace"]["t_s"], r["trace"]["dl_mm"] + r["trace"]["ts_mm"]
    pull = (t > 8.5) & (t < 14.0)
    v = np.convolve(np.gradient(x[pull], t[pull]), np.ones(50) / 50, mode="valid")
    swings, low = 0, False
    for speed in v:
        swings += bool(low and speed > 1.0)
        low = speed < 0.4 or (low and speed <= 1.0)
    assert swings >= 2


def test_the_retired_speed_settings_load_and_say_so():
    with pytest.warns(DeprecationWarning, match="drift_rate_jump = 1.5: retired"):
        s = SupervisorSettings(drift_rate_jump=1.5)
    for case in ({"cycle": 0.05}, {"drift": -0.1}):  # no effect: the same findings
        assert _pull(**case, settings=s) == _pull(**case)


@pytest.mark.parametrize(
    "pair,plant",
    [("pid+paper", "bench"), ("mpc+transmission", "bench"), ("mpc+transmission", "beef")],
)
def test_nominal_runs_raise_no_drift(pair, plant):
    """The same runs without the fault (and beef's relaxing tissue): nothing fires. (The
    margins over 72 nominal runs, 3 tissues x 4 pairs x 6 seeds, are in docs/safety.md.)"""
    log, fired = drifting(pair, None, 0.0, plant)
    assert fired == []
    assert not [e for e in log.events if e.kind == "zero_refused"]


class Sup:
    """What the monitor asks of a supervisor: its mode, and the requests it makes."""

    mode, letting_go = "normal", False

    def __init__(self):
        self.asked = []

    def request(self, t, name, on, cause=""):
        self.asked.append((t, name, on, cause))


@pytest.mark.parametrize(
    "age,untared,want",
    [
        (math.nan, "warn", "zero_untrusted"),  # no tare tracked at all
        (500.0, "warn", "zero_untrusted"),  # 500 s at 0.0005 N/s: 0.25 N > 0.1 N
        (500.0, "refuse", "zero_refused"),
        (100.0, "warn", None),  # 0.05 N: within the budget
    ],
)
def test_a_grasp_without_a_fresh_tare_is_said_or_refused(age, untared, want):
    s = SupervisorSettings(untared=untared)
    mon, sup = DriftMonitor(s, 0.01), Sup()
    m = factories.measurement(0.0, 0.01, ts_mm=0.0, dl_mm=0.0)
    for k, fg in enumerate((0.0, 0.0, 0.1, 0.1)):  # the jaws close on the tissue
        e = factories.estimate(k * 0.01, Fg_N=fg, Fp_N=0.0, zero_age_s=age)
        mon.update(k * 0.01, m, e, 0.0, sup)
    names = [a[1] for a in sup.asked]
    assert names == ([want] if want else [])
    if want:
        assert sup.asked[0][0] == pytest.approx(0.02)  # said at the grasp's start
        assert ("no tare" in sup.asked[0][3]) == math.isnan(age)


@pytest.mark.parametrize("engine", ["python", "compiled"])
def test_a_refused_zero_and_a_drift_stop_the_drivers_in_both_engines(engine):
    from traction.contracts import Command
    from traction.supervisor import make_supervisor
    from traction.supervisor.compiled import EngineUnavailable

    for name in ("zero_refused", "gauge_drift"):
        try:
            sup = make_supervisor(SupervisorSettings(), engine=engine)
        except EngineUnavailable as exc:  # no compiler here
            pytest.skip(str(exc))
        m = factories.measurement(0.0, 0.01)
        sup.admit(m)
        sup.step(0.0, m, factories.estimate(0.0), Command(2.0, 0.0))
        sup.request(0.005, name, True, "test")
        m = factories.measurement(0.01, 0.01, u1_applied_mm_s=2.0)
        sup.admit(m)
        cmd = sup.step(0.01, m, factories.estimate(0.01), Command(2.0, 0.0))
        assert sup.mode == "stop" and name in sup.latched
        assert cmd.u1_mm_s < 2.0  # on its way to zero within the move limits


def test_the_known_gap_is_caught_at_the_hold_within_its_stated_bound():
    """The gap (docs/safety.md): -0.1 N/s from mid-pull on the stiffening bench passes the
    limit in the ramp, unseen; the hold catches it and stops the drivers. Stated bound:
    1.3x the F_p limit (measured 2.95 N, 1.23x)."""
    log, fired = drifting("pid+paper", -0.1, 12.0)
    assert fired and fired[0].time_s > 18.0  # the ramp ends at 18 s
    assert not held(log)  # the gap is real: the assertion above is what it is held to
    assert log["Fp_true_N"].max() <= 1.3 * CAMPAIGN_FP_LIMIT_N
