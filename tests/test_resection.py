"""Algorithm 1: the state machine on scripted force traces (each threshold's edge), the
bridge tissue, the outcomes the paper saw, and the same summary from a process pool and Dask."""

import math

import numpy as np
import pytest

from tests import factories
from traction.contracts import Command
from traction.control.base import Controller
from traction.plant.sim.bridge import BridgePlant, BridgeSettings
from traction.resection import (
    STRATEGIES,
    LiveReference,
    LiveSchedule,
    Resection,
    ResectionSettings,
)
from traction.settings import SettingsError
from traction.studies import resection as study
from traction.studies.base import run_specs


def est(Fg=0.0, Fp=0.0, dp=0.0, healthy=True):
    return factories.estimate(Fg_N=Fg, Fp_N=Fp, dp_mm=dp, du_mm=dp, healthy=healthy)


class Probe(Controller):
    """Records the mode and targets it was asked for; commands (1, 2) mm/s."""

    name = "probe"

    def __init__(self, live):
        self.live, self.calls = live, []

    def __call__(self, t, e, ref):
        self.calls.append((self.live.mode, ref.Fg_N, ref.Fp_N))
        return Command(1.0, 2.0)

    def reset(self):
        self.calls = []


class ScriptedOperator:
    """Says 'cut made' when asked to, and 'cut off' per a script."""

    def __init__(self):
        self.cut_ready = False
        self.off = None

    def cut(self, t, machine):
        if self.cut_ready:
            self.cut_ready = False
            return True
        return False

    def is_cut_off(self, t, machine):
        return self.off


def machine(strategy="pid-decoupled", **kw):
    kw.setdefault("tare_s", 0.0)  # the tare has its own tests
    live, ref = LiveSchedule(), LiveReference()
    probe = Probe(live)
    op = ScriptedOperator()
    m = Resection(probe, live, ref, STRATEGIES[strategy], op, ResectionSettings(**kw))
    return m, probe, op


def test_transitions_at_each_threshold_edge():
    s = ResectionSettings()
    m, probe, op = machine()
    # approach: forward while F_p >= the touch threshold, exactly at it still approaching
    assert m(0.0, est(Fp=s.touch_Fp_N), None) == Command(-s.approach_mm_s, 0.0)
    assert m.state == "approach"
    m(0.01, est(Fp=s.touch_Fp_N - 1e-6), None)
    assert m.state == "grasp" and probe.calls[-1] == ("grasp", s.Fg_target_N, 0.0)
    # grasp until F_g reaches F_g* (within reach_tol): just below stays, at it moves on
    edge = (1 - s.reach_tol) * s.Fg_target_N
    m(0.02, est(Fg=edge - 1e-6), None)
    assert m.state == "grasp"
    m(0.03, est(Fg=edge, dp=1.0), None)
    assert m.state == "pull" and probe.calls[-1] == ("joint", s.Fg_target_N, s.Fp0_N)
    # pull until F_p reaches F_p*(0)
    m(0.04, est(Fg=0.3, Fp=(1 - s.reach_tol) * s.Fp0_N - 1e-6, dp=2.0), None)
    assert m.state == "pull"
    m(0.05, est(Fg=0.3, Fp=(1 - s.reach_tol) * s.Fp0_N, dp=2.0), None)
    assert m.state == "hold" and probe.calls[-1][0] == "grasp"  # decoupled: Mode I holds F_g
    # a cut: target times rho, F_p still above the cutoff -> pull again
    op.cut_ready = True
    m(0.06, est(Fg=0.3, Fp=s.cutoff_Fp_N, dp=2.0), None)
    assert m.state == "pull" and m.cuts == 1
    assert math.isclose(m.target_Fp, s.rho * s.Fp0_N)
    assert probe.calls[-1] == ("joint", s.Fg_target_N, s.rho * s.Fp0_N)
    # the incremental limit stops a pull: just below it pulls on, at it holds
    # (a limit is reached within limit_tol_mm: the MPC stops just short of its own)
    m(0.07, est(Fg=0.3, Fp=0.0, dp=2.0 + s.dp_inc_max_mm - s.limit_tol_mm - 1e-6), None)
    assert m.state == "pull"
    m(0.08, est(Fg=0.3, Fp=0.0, dp=2.0 + s.dp_inc_max_mm - s.limit_tol_mm), None)
    assert m.state == "hold" and m.limit_hit == "incremental"
    # a cut with F_p just below the cutoff -> check
    op.cut_ready = True
    m(0.09, est(Fg=0.3, Fp=s.cutoff_Fp_N - 1e-6, dp=22.0), None)
    assert m.state == "check" and m.cuts == 2
    # the operator is still deciding (None), then says "not yet": one more cut
    m(0.10, est(Fg=0.3, Fp=0.0, dp=22.0), None)
    assert m.state == "check"
    op.off = False
    m(0.11, est(Fg=0.3, Fp=0.0, dp=22.0), None)
    assert m.state == "hold" and m.extra_cuts == 1
    op.cut_ready, op.off = True, True
    m(0.12, est(Fg=0.3, Fp=0.0, dp=22.0), None)
    assert m.state == "check"
    m(0.13, est(Fg=0.3, Fp=0.0, dp=22.0), None)
    assert m.state == "move_out"
    cmd = m(0.14, est(Fg=0.3, Fp=0.0, dp=22.0 + s.move_out_mm - 1e-6), None)
    assert cmd.u1_mm_s == s.move_out_mm_s and cmd.u2_mm_s == 2.0  # Mode I keeps F_g
    m(0.15, est(Fg=0.3, Fp=0.0, dp=22.0 + s.move_out_mm), None)
    assert m.state == "done" and m(0.16, est(), None) == Command(0.0, 0.0)
    events = m.pop_events()
    assert [e.kind for e in events] == [
        "grasp", "pull", "hold", "pull", "hold", "check", "hold", "check", "move_out", "done",
    ]  # fmt: skip
    # each at the period it was decided in, with its reason
    assert [e.time_s for e in events] == [
        0.01,
        0.03,
        0.05,
        0.06,
        0.08,
        0.09,
        0.11,
        0.12,
        0.13,
        0.15,
    ]
    # each with the reason the log shows, numbers as read
    assert [e.message for e in events] == [
        "approach -> grasp: touch: F_p -0.050 N < -0.05 N",
        "grasp -> pull: F_g 0.285 N reached 0.3 N",
        "pull -> hold: F_p 0.237 N reached 0.250 N",
        "hold -> pull: cut 1 made",
        "pull -> hold: incremental pull limit (19.9 / 20.9 mm)",
        "hold -> check: F_p 0.050 N < cutoff 0.05 N",
        "check -> hold: not cut off yet: one more cut",
        "hold -> check: F_p 0.000 N < cutoff 0.05 N",
        "check -> move_out: the operator sees the piece cut off",
        "move_out -> done: moved out 5.0 mm",
    ]


def test_total_limit_extra_cut_limit_and_bad_estimates():
    m, probe, op = machine(dp_inc_max_mm=20.0, dp_tot_max_mm=25.0, max_extra_cuts=0)
    m(0.0, est(Fp=-0.1), None)
    m(0.01, est(Fg=0.3, dp=0.0), None)  # pull from dp = 0
    m(0.02, est(Fg=0.3, Fp=0.3, dp=15.0), None)  # reached at 15 mm
    op.cut_ready = True
    m(0.03, est(Fg=0.3, Fp=0.1, dp=15.0), None)  # pull(1) from 15 mm
    m(0.04, est(Fg=0.3, Fp=0.0, dp=25.0), None)  # 10 mm incremental, 25 total
    assert m.state == "hold" and m.limit_hit == "total"
    # an unhealthy estimate changes nothing
    op.cut_ready = True
    m(0.05, est(Fp=-1.0, healthy=False), None)
    assert m.state == "hold"
    m(0.06, est(Fg=0.3, Fp=0.0, dp=25.0), None)
    assert m.state == "check"
    op.off = False
    m(0.07, est(Fg=0.3, Fp=0.0, dp=25.0), None)
    assert m.state == "failed"
    last = m.pop_events()[-1]
    assert (last.time_s, last.message) == (0.07, "check -> failed: not cut off after 0 extra cuts")
    # failed: still, and the inner controller is not asked (its hold would command (1, 2))
    calls = len(probe.calls)
    assert m(0.08, est(Fg=0.3), None) == Command(0.0, 0.0) and len(probe.calls) == calls
    with pytest.raises(SettingsError, match="cutoff_Fp_N"):
        ResectionSettings(cutoff_Fp_N=0.3)
    with pytest.raises(SettingsError, match="rho"):
        ResectionSettings(rho=1.0)
    assert ResectionSettings.beef().Fg_target_N == 0.35


def test_locked_strategy_holds_still_and_distance_pulls_by_distance():
    s = ResectionSettings()
    m, probe, op = machine("pid-locked")
    m(0.0, est(Fp=-0.1), None)
    m(0.01, est(Fg=0.3), None)
    assert probe.calls[-1][0] == "pull"  # Mode II, upper locked
    m(0.02, est(Fg=0.3, Fp=0.25), None)
    assert m.state == "hold" and m(0.03, est(Fg=0.3, Fp=0.25), None) == Command(0.0, 0.0)
    m, probe, op = machine("distance")
    m(0.0, est(Fp=-0.1), None)
    m(0.01, est(Fg=0.3, dp=1.0), None)
    cmd = m(0.02, est(Fg=0.3, Fp=5.0, dp=1.0), None)  # F_p ignored: pulls by distance
    assert m.state == "pull" and cmd == Command(s.distance_mm_s, 2.0)
    m(0.03, est(Fg=0.3, Fp=5.0, dp=1.0 + s.distance_per_cut_mm), None)
    assert m.state == "hold"


def test_bridge_cut_thins_and_collapses():
    plant = BridgePlant("chicken", BridgeSettings(depth_min=0.5, depth_max=0.5), seed=3)
    assert plant.w == 1.0 and not plant.cut_off
    plant.held = True
    steps = round(plant.bridge.cut_duration_s / plant.period_s)
    plant.begin_cut()
    with pytest.raises(RuntimeError, match="in progress"):
        plant.begin_cut()
    for _ in range(steps + 1):
        plant.write(Command(0.0, 0.0))
    assert math.isclose(plant.w, 0.5, abs_tol=1e-9) and not plant.cutting
    limits = plant._grip_limits()
    full = plant.settings.tissue.split_Fp_N * plant.strength_factor
    assert math.isclose(limits.split_Fp_N, full * 0.5**0.5)
    plant.begin_cut()
    for _ in range(steps + 1):
        plant.write(Command(0.0, 0.0))
    assert plant.cut_off and plant.truth().tissue_state == "cut_off"
    assert plant.truth().Fp_N == 0.0
    kinds = [e.kind for e in plant.pop_events()]
    assert kinds.count("cut_start") == 2 and "cut_off" in kinds
    with pytest.raises(RuntimeError, match="cut off"):
        plant.begin_cut()


def test_tissue_varies_by_seed_and_repeats_with_it():
    a, b, c = (BridgePlant("beef", seed=s) for s in (1, 1, 2))
    assert a.stiffness_factor == b.stiffness_factor != c.stiffness_factor
    assert np.array_equal(a._depths, b._depths)


def test_distance_only_slips_or_splits_and_decoupled_does_not():
    """The paper's observation, as an outcome over seeds on chicken."""
    specs = [
        study.ResectionSpec("chicken", strat, seed)
        for strat in ("distance", "pid-decoupled")
        for seed in range(3)
    ]
    results = run_specs(specs, workers=2, progress=False)
    by = {s: [r for r in results if r["strategy"] == s] for s in ("distance", "pid-decoupled")}
    assert all(r["outcome"] in ("slip", "split") for r in by["distance"])
    assert all(r["outcome"] == "success" for r in by["pid-decoupled"])
    assert all(r["cuts"] >= 3 for r in by["pid-decoupled"])
    assert all(r["limits"]["input_limit_violations"] == 0 for r in results)


def test_same_seeds_same_summary_process_pool_and_dask(tmp_path):
    distributed = pytest.importorskip("distributed")
    specs = study.specs(1, tissues=("chicken",), strategies=("pid-locked", "distance"))
    local = study.summarize(run_specs(specs, workers=2, progress=False))
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        remote = study.summarize(run_specs(specs, progress=False, executor=client.get_executor()))
    assert remote == local
    assert set(local["outcomes"]["chicken"]) == {"pid-locked", "distance"}


def test_terminal_operator_polls_without_blocking():
    import io
    import os

    from traction.resection import TerminalOperator

    r, w = os.pipe()
    with os.fdopen(r) as rf, os.fdopen(w, "w") as wf:
        out = io.StringIO()
        op = TerminalOperator(rf, out)
        m, _, _ = machine()
        assert op.cut(1.0, m) is False  # nothing typed: returns at once
        assert "press Enter" in out.getvalue()
        wf.write("\n")
        wf.flush()
        assert op.cut(1.1, m) is True
        assert op.is_cut_off(2.0, m) is None
        wf.write("y\n")
        wf.flush()
        assert op.is_cut_off(2.1, m) is True


def test_cli_run_resection_on_the_bridge(tmp_path, capsys):
    from traction.cli import main

    rc = main(["run", "--resection", "distance", "--preset", "chicken", "--out", str(tmp_path)])
    assert rc == 0
    events = (tmp_path / "events.csv").read_text()
    assert "approach -> grasp" in events and ",slip," in events


def test_cli_study_resection_rejects_bad_seeds(tmp_path, capsys):
    from traction.cli import main

    assert main(["study", "resection", "--seeds", "0", "--out", str(tmp_path)]) == 2
    assert "seeds = 0 must be >= 1" in capsys.readouterr().err


def test_a_cut_that_ends_at_the_collapse_counts_once():
    plant = BridgePlant("chicken", BridgeSettings(depth_min=0.92, depth_max=0.92), seed=1)
    plant.held = True
    plant.begin_cut()
    for _ in range(round(plant.bridge.cut_duration_s / plant.period_s) + 2):
        plant.write(Command(0.0, 0.0))
    assert plant.cut_off and plant.cuts == 1


def test_a_piece_cut_free_mid_pull_is_not_taken_for_a_lost_grasp():
    """Beef, locked upper driver, seed 0: the bridge is cut through during a pull, F_p falls
    to ~0 while the pull goes on until the machine stops it (found in review: the
    supervisor's pull-without-force check stopped this resection at 22 s; it succeeds)."""
    from traction.studies.resection import ResectionSpec, execute

    r = execute(ResectionSpec("beef", "pid-locked", 0))
    assert r["outcome"] == "success" and r["final_state"] == "done", r["outcome"]
    assert not [e for e in r.get("events", []) if "pull_without_force" in str(e)]


def test_a_cut_is_no_sensor_disagreement():
    """Chicken, decoupled PID, seed 6: a cut's scissors close the jaws 0.03 mm and the grasp
    loop follows, moving the cable relation 0.061 mm in 2 s; a 0.06 mm threshold stopped this
    nominal resection (found running the README's compare from a fresh clone)."""
    from traction.studies.resection import ResectionSpec, execute

    r = execute(ResectionSpec("chicken", "pid-decoupled", 6))
    assert r["outcome"] == "success", r["outcome"]
    assert not [e for e in r.get("events", []) if "sensor_inconsistent" in str(e)]


def test_a_next_target_below_the_cutoff_goes_to_the_check_whatever_the_estimate_says():
    """Algorithm 1's loop ends when F_p falls below the cutoff after a cut; an F_p estimate
    biased above the cutoff (the hard bench's reads ~0.1 N off) must not keep it cutting on
    air: once the next pull's target F_p* rho^k is itself below the cutoff, the cut goes to
    the check (issue 32: that branch disabled passed every test)."""
    s = ResectionSettings(Fp0_N=0.3, rho=0.5, cutoff_Fp_N=0.05)
    m, _, op = machine(Fp0_N=0.3, rho=0.5, cutoff_Fp_N=0.05)
    m(0.0, est(Fp=-0.1), None)
    m(0.01, est(Fg=0.3, dp=0.0), None)  # the grasp reached: pull to 0.3 N
    t, biased = 0.02, s.cutoff_Fp_N + 0.1  # the estimate stays above the cutoff throughout
    targets = []
    while m.state != "check" and t < 1.0:
        if m.state == "pull":
            m(t, est(Fg=0.3, Fp=m.target_Fp, dp=2.0), None)  # the target reached: hold
        else:
            op.cut_ready = True
            m(t, est(Fg=0.3, Fp=biased, dp=2.0), None)
            targets.append(m.target_Fp)
        t += 0.01
    # 0.3 -> 0.15 -> 0.075 -> 0.0375 (< 0.05): three cuts, then the check
    assert m.state == "check" and m.cuts == 3
    assert targets[-1] < s.cutoff_Fp_N <= targets[-2]
    last = m.pop_events()[-1]
    assert (round(last.time_s, 9), last.message) == (
        round(t - 0.01, 9),
        "hold -> check: next F_p* 0.037 N < cutoff 0.05 N",
    )


def test_the_total_limit_counts_from_the_first_pulls_start_to_its_edge():
    # limits chosen so the edge (dp_tot_max_mm - limit_tol_mm = 25.0) is exact in binary
    m, _, op = machine(dp_inc_max_mm=20.0, dp_tot_max_mm=25.25, limit_tol_mm=0.25)
    m(0.0, est(Fp=-0.1), None)
    m(0.01, est(Fg=0.3, dp=2.0), None)  # the first pull from dp = 2 mm
    m(0.02, est(Fg=0.3, Fp=0.3, dp=17.0), None)  # reached at 17 mm (15 pulled)
    op.cut_ready = True
    m(0.03, est(Fg=0.3, Fp=0.1, dp=17.0), None)  # pull(1) from 17 mm
    m(0.04, est(Fg=0.3, Fp=0.0, dp=27.0 - 1e-6), None)  # 25 mm total less 1 nm: pulling
    assert m.state == "pull"
    m(0.05, est(Fg=0.3, Fp=0.0, dp=27.0), None)  # 10 mm incremental, exactly 25 total
    assert (m.state, m.limit_hit) == ("hold", "total")
    last = m.pop_events()[-1]
    assert (last.time_s, last.message) == (0.05, "pull -> hold: total pull limit (10.0 / 25.0 mm)")


# -- the tare before the approach (issue 32) ------------------------------------------------


class Tarer:
    def __init__(self):
        self.calls = []

    def tare_begin(self, t):
        self.calls.append(("begin", t))

    def tare_end(self, t):
        self.calls.append(("end", t))
        return 0.123, 50


def test_the_tare_holds_still_for_tare_s_then_approaches():
    m, probe, _ = machine(tare_s=0.5)
    m.tarer = tarer = Tarer()
    for k in range(50):  # 0.00 .. 0.49 s: still
        assert m(0.01 * k, est(Fp=-1.0), None) == Command(0.0, 0.0)  # a touch is not looked at
    assert m.state == "tare" and tarer.calls == [("begin", 0.0)] and probe.calls == []
    s = ResectionSettings()
    assert m(0.50, est(), None) == Command(-s.approach_mm_s, 0.0)
    assert m.state == "approach" and tarer.calls[-1] == ("end", 0.50)
    (ev,) = m.pop_events()
    assert ev.kind == "approach" and "+0.1230 N, the mean of 50 readings" in ev.message
    assert (ev.time_s, ev.data["zero_N"], ev.data["readings"]) == (0.5, 0.123, 50)


def test_the_tare_counts_from_its_first_period_and_ends_within_a_rounding_of_tare_s():
    m, _, _ = machine(tare_s=0.5)
    m.tarer = tarer = Tarer()
    m(2.0, est(), None)  # a run whose clock starts at 2 s: the tare begins there
    m(2.49, est(), None)
    assert m.state == "tare"
    m(2.5, est(), None)
    assert m.state == "approach" and tarer.calls == [("begin", 2.0), ("end", 2.5)]
    m, _, _ = machine(tare_s=0.5)
    m(0.0, est(), None)
    m(0.5 - 1e-9, est(), None)  # tare_s less a rounding (1 ns): done
    assert m.state == "approach"


def test_a_tare_without_an_estimator_that_takes_one_is_a_still_wait():
    m, _, _ = machine(tare_s=0.2)
    m(0.0, est(), None)
    m(0.2, est(), None)
    assert m.state == "approach"
    (ev,) = m.pop_events()
    assert (ev.time_s, ev.message) == (
        0.2,
        "tare -> approach: still 0.2 s (the estimator takes no tare)",
    )


class GaugeOffset:
    """The plant's gauge reads ``offset`` N more than the calibration says: its zero moved
    since (a drift between the rig and the run)."""

    def __init__(self, plant, offset):
        self.plant, self.offset = plant, offset

    def __getattr__(self, name):
        return getattr(self.plant, name)

    def __enter__(self):
        self.plant.__enter__()
        return self

    def __exit__(self, *exc):
        return self.plant.__exit__(*exc)

    def _off(self, m):
        import dataclasses

        return dataclasses.replace(m, Fd_N=m.Fd_N + self.offset)

    def reset(self, seed=None):
        return self._off(self.plant.reset(seed))

    def read(self):
        return self._off(self.plant.read())


@pytest.mark.parametrize("estimator", ["transmission", "paper"])
def test_a_tare_before_the_approach_takes_a_moved_zero_off_the_gauge(estimator):
    """A gauge 0.2 N off its calibrated zero reads a push as 0.2 N less: the approach stopped
    on the tissue only at a true F_p of -0.22 N (the transmission estimator's frames at rest
    weigh the calibration's zero, and moved it by 0.05 N). With the tare the touch is found
    at the threshold, -0.05 N, plus the approach's 10 ms of travel: -0.075 N measured."""
    from traction.run import RigSpec, assemble, open_plant

    touch = {}
    for tare in (0.5, 0.0):
        spec = RigSpec(
            plant="bench", resection="pid-decoupled", estimator=estimator, seed=0,
            duration_s=3.0, resection_settings={"tare_s": tare},
        )  # fmt: skip
        rig = assemble(spec, plant=GaugeOffset(open_plant(spec), 0.2))
        with rig.plant:
            log = rig.run()
        at = [e.time_s for e in log.events if e.kind == "grasp"]
        # the true F_p at the touch (or the deepest push, where none was seen in 3 s)
        i = np.searchsorted(log["t_s"], at[0]) if at else np.argmin(log["Fp_true_N"])
        touch[tare] = log["Fp_true_N"][i]
    assert touch[0.5] > -0.1, touch
    assert touch[0.0] < -0.15, touch  # without it (transmission -0.22 N; paper: no touch seen)


# -- what mutation testing (benchmarks/mutation.py) found unguarded ------------------------


class Inner(Probe):
    """A Probe that keeps what the machine tells it."""

    def __init__(self, live):
        super().__init__(live)
        self.dp_origins, self.sent = (0.0, 0.0), []

    def command_sent(self, cmd, limited):
        self.sent.append((cmd, limited))


def test_each_pull_tells_the_controller_its_distance_origins_and_the_first_pull_stays():
    """The MPC's pull-distance limits count from the pull's start (incremental) and the first
    pull's (total): the machine hands both over as each pull begins."""
    live, ref = LiveSchedule(), LiveReference()
    inner = Inner(live)
    op = ScriptedOperator()
    m = Resection(inner, live, ref, STRATEGIES["pid-decoupled"], op, ResectionSettings(tare_s=0))
    s = m.settings
    m(0.0, est(Fp=-1.0), None)  # touch
    m(0.01, est(Fg=0.3, dp=1.5), None)  # F_g reached: the first pull
    assert m.state == "pull" and inner.dp_origins == (1.5, 1.5)
    assert m.targets == [s.Fp0_N]
    m(0.02, est(Fg=0.3, Fp=s.Fp0_N, dp=4.0), None)  # hold
    op.cut_ready = True
    m(0.03, est(Fg=0.3, Fp=0.2, dp=4.0), None)  # a cut: the next pull from here
    assert m.state == "pull" and inner.dp_origins == (4.0, 1.5)
    assert m.targets == [s.Fp0_N, s.rho * s.Fp0_N]
    m.command_sent(Command(1.0, 2.0), True)  # the anti-windup reaches the inner controller
    assert inner.sent == [(Command(1.0, 2.0), True)]


class Wrapper(Probe):
    """An adaptive MPC's shape: the MPC that keeps the distance origins is its ``mpc``."""


def test_a_wrapped_mpc_gets_the_origins_and_a_controller_without_them_gets_nothing():
    live, ref = LiveSchedule(), LiveReference()
    outer = Wrapper(live)
    outer.mpc = Inner(live)
    m = Resection(
        outer, live, ref, STRATEGIES["mpc"], ScriptedOperator(), ResectionSettings(tare_s=0)
    )
    m(0.0, est(Fp=-1.0), None)
    m(0.01, est(Fg=0.3, dp=1.5), None)
    assert m.state == "pull" and outer.mpc.dp_origins == (1.5, 1.5)
    plain = Probe(live)  # a PID keeps no origins: none is set on it
    m = Resection(
        plain,
        live,
        ref,
        STRATEGIES["pid-decoupled"],
        ScriptedOperator(),
        ResectionSettings(tare_s=0),
    )
    m(0.0, est(Fp=-1.0), None)
    m(0.01, est(Fg=0.3, dp=1.5), None)
    assert m.state == "pull" and not hasattr(plain, "dp_origins")


def test_describe_is_what_meta_json_records_of_a_resection():
    import json

    m, probe, _ = machine()
    probe.describe = lambda: {"controller": "probe"}
    d = json.loads(json.dumps(m.describe()))
    assert d["controller"] == "resection" and d["inner"] == {"controller": "probe"}
    assert d["strategy"] == {"controller": "pid", "pull_mode": "joint", "hold_mode": "grasp",
                             "by_distance": False}  # fmt: skip
    assert ResectionSettings(**d["settings"]) == m.settings
    assert m.live.describe() == [[0.0, "set by the resection state machine"]]
    assert m.ref.describe() == {"type": "LiveReference", "set_by": "resection"}


def test_build_locks_the_mpcs_lower_driver_in_the_grasp_and_refuses_mpc_settings_for_a_pid():
    from traction.model.params import ModelParams
    from traction.resection import build

    p = ModelParams()
    machine_, ref = build("mpc", p, 0.01, ScriptedOperator())
    assert machine_.inner.settings.grasp_lock_lower is True and machine_.ref is ref
    own, _ = build("mpc", p, 0.01, ScriptedOperator(), mpc={"horizon": 12})
    assert own.inner.settings.grasp_lock_lower is True and own.inner.settings.horizon == 12
    with pytest.raises(ValueError, match=r"MPC settings \['horizon'\] given for the 'pid-locked'"):
        build("pid-locked", p, 0.01, ScriptedOperator(), mpc={"horizon": 12})
    with pytest.raises(ValueError, match=r"unknown resection strategy 'cut'; known: \["):
        build("cut", p, 0.01, ScriptedOperator())


def test_build_hands_the_inner_controller_its_schedule_period_plant_limits_and_pid():
    """The machine's LiveSchedule drives the inner controller's modes; the plant's play
    reaches the MPC's backlash inverse, the run's limits its constraints, a [pid] table the
    PID."""
    import dataclasses

    from traction.model.params import ModelParams
    from traction.plant import preset
    from traction.resection import build
    from traction.supervisor import SupervisorSettings

    p = ModelParams()
    pid, _ = build("pid-decoupled", p, 0.02, ScriptedOperator(), pid={"kp1": 7.0})
    assert pid.inner.settings.kp1 == 7.0 and pid.inner.settings.period_s == 0.02
    assert pid.inner.schedule is pid.live
    bench = preset("bench")
    play = dataclasses.replace(bench.departures, backlash=True)
    lim = SupervisorSettings(Fp_max_N=1.5)
    plant = dataclasses.replace(bench, departures=play)
    mpc, _ = build("mpc", p, 0.01, ScriptedOperator(), plant=plant, limits=lim)
    assert type(mpc.inner).__name__ == "BacklashInverse"  # the plant's play, crossed
    core = mpc.inner.inner
    assert core.schedule is mpc.live and core.settings.Fp_max_N == 1.5
    assert core.settings.backlash_lower_mm == play.backlash_lower_mm


class Timed(Probe):
    def __call__(self, t, e, ref):
        self.calls.append((t, self.live.mode, ref.Fg_N, ref.Fp_N))
        return Command(1.0, 2.0)


def test_every_transition_is_an_event_of_its_time_with_the_estimate_it_was_made_on():
    """The run log's resection events: source, kind, time, the state left, the cuts so far and
    the forces the decision read; the inner controller is called at the period's time."""
    live, ref = LiveSchedule(), LiveReference()
    assert (live.mode, ref.at(7.0), ref.duration_s) == ("grasp", (0.0, 0.0), math.inf)
    inner = Timed(live)
    op = ScriptedOperator()
    s = ResectionSettings(tare_s=0, Fp0_N=0.1, rho=0.5, cutoff_Fp_N=0.05)
    m = Resection(inner, live, ref, STRATEGIES["mpc"], op, s)
    steps = [
        (0.0, est(Fp=-0.2, dp=0.0)),  # touch
        (0.5, est(Fg=0.3, Fp=0.0, dp=-1.0)),  # grasped: pull
        (1.0, est(Fg=0.3, Fp=0.1, dp=0.0)),  # reached: hold (follow)
    ]
    for t, e in steps:
        m(t, e, None)
    op.cut_ready = True
    m(1.5, est(Fg=0.3, Fp=0.08, dp=0.0), None)  # a cut; the next target 0.05 = the cutoff
    assert m.state == "pull" and m.target_Fp == s.cutoff_Fp_N  # strictly below goes to check
    m(2.0, est(Fg=0.3, Fp=0.05, dp=0.5), None)  # reached: hold
    op.cut_ready = True
    m(2.5, est(Fg=0.3, Fp=0.04, dp=0.5), None)  # F_p below the cutoff: check
    op.off = True
    m(3.0, est(Fg=0.3, Fp=0.0, dp=0.5), None)
    m(3.5, est(Fg=0.3, Fp=0.0, dp=0.5 + s.move_out_mm), None)
    ev = m.pop_events()
    assert all(e.source == "resection" and isinstance(e.message, str) and e.message for e in ev)
    got = [
        (e.time_s, e.kind, e.data["from"], e.data["cuts"], e.data["Fg_N"], e.data["Fp_N"])
        for e in ev
    ]
    assert got == [
        (0.0, "grasp", "approach", 0, 0.0, -0.2),
        (0.5, "pull", "grasp", 0, 0.3, 0.0),
        (1.0, "hold", "pull", 0, 0.3, 0.1),
        (1.5, "pull", "hold", 1, 0.3, 0.08),
        (2.0, "hold", "pull", 1, 0.3, 0.05),
        (2.5, "check", "hold", 2, 0.3, 0.04),
        (3.0, "move_out", "check", 2, 0.3, 0.0),
        (3.5, "done", "move_out", 2, 0.3, 0.0),
    ]
    assert [e.data.get("target_Fp_N") for e in ev if e.kind == "pull"] == [0.1, 0.05]
    # the inner controller, at each period's time: the grasp, the pulls (joint, to F_p*),
    # the holds following the estimate (joint), the move out (grasp, F_p* its estimate)
    assert inner.calls == [
        (0.0, "grasp", 0.3, 0.0),
        (0.5, "joint", 0.3, 0.1),
        (1.0, "joint", 0.3, 0.1),
        (1.5, "joint", 0.3, 0.05),
        (2.0, "joint", 0.3, 0.05),
        (2.5, "joint", 0.3, 0.04),
        (3.0, "grasp", 0.3, 0.0),
    ]
    assert m(4.0, est(), None) == Command(0.0, 0.0)  # done: still


def test_the_approach_counts_its_distance_from_where_it_began():
    m, probe, _ = machine(tare_s=0.1, approach_max_mm=2.0)
    m(0.0, est(dp=5.0), None)
    m(0.1, est(dp=5.0), None)  # the tare ends here: the approach starts at 5 mm
    assert m.state == "approach"
    m(0.2, est(dp=3.0 + 1e-9), None)  # 2 mm less 1 nm: approaching
    assert m.state == "approach"
    m(0.25, est(dp=3.0), None)  # exactly 2 mm: still approaching (more than 2 mm gives up)
    assert m.state == "approach"
    m(0.3, est(dp=2.9), None)
    last = m.pop_events()[-1]
    assert m.state == "failed"
    assert (last.time_s, last.message) == (0.3, "approach -> failed: no touch within 2.0 mm")


def test_with_no_tare_the_approach_counts_from_where_the_first_estimate_finds_the_jaws():
    m, _, _ = machine(tare_s=0.0, approach_max_mm=2.0)
    m(0.0, est(dp=5.0), None)  # the jaws at 5 mm when the run starts
    m(0.1, est(dp=3.5), None)  # 1.5 mm from there (6.5 from 0): approaching
    assert m.state == "approach"
    m(0.2, est(dp=2.9), None)
    assert m.state == "failed"


def test_a_reset_machine_starts_again_with_no_targets_in_grasp_and_no_limit_hit():
    """What the log reads through the tare and the approach (the loop logs the live
    reference's targets and the schedule's mode before the machine is asked)."""
    m, _, op = machine("mpc", dp_inc_max_mm=1.0)  # its hold follows in joint mode
    m(0.0, est(Fp=-1.0), None)
    m(0.01, est(Fg=0.3, dp=0.0), None)
    m(0.02, est(Fg=0.3, Fp=0.1, dp=1.0), None)  # the incremental limit: hold
    assert (m.ref.at(0.02), m.live.at(0.02), m.limit_hit) == ((0.3, 0.1), "joint", "incremental")
    m.reset()
    assert (m.state, m.ref.at(0.0), m.live.at(0.0), m.limit_hit) == (
        "approach",
        (0.0, 0.0),
        "grasp",
        None,
    )
    assert (m.cuts, m.extra_cuts, m.targets, m.cut_times, m.dp_first_pull) == (0, 0, [], [], None)
    assert m.pop_events() == []


class Asked(ScriptedOperator):
    """Records what the machine asks it with."""

    def __init__(self):
        super().__init__()
        self.asked = []

    def cut(self, t, machine):
        self.asked.append(("cut", t, machine))
        return super().cut(t, machine)

    def is_cut_off(self, t, machine):
        self.asked.append(("is_cut_off", t, machine))
        return super().is_cut_off(t, machine)


def test_the_operator_is_asked_with_the_periods_time_and_the_machine_and_extra_cuts_add_up():
    live, ref = LiveSchedule(), LiveReference()
    op = Asked()
    s = ResectionSettings(tare_s=0.0, max_extra_cuts=2)
    m = Resection(Probe(live), live, ref, STRATEGIES["pid-decoupled"], op, s)
    m(0.0, est(Fp=-1.0), None)
    m(0.1, est(Fg=0.3), None)
    m(0.2, est(Fg=0.3, Fp=0.25), None)  # hold
    op.cut_ready = True
    m(0.3, est(Fg=0.3, Fp=0.0), None)  # a cut, F_p below the cutoff: check
    op.off = False
    t = 0.4
    for _ in range(2):  # not cut off: one more cut, twice
        m(t, est(Fg=0.3, Fp=0.0), None)
        assert m.state == "hold"
        op.cut_ready = True
        m(t + 0.05, est(Fg=0.3, Fp=0.0), None)
        assert m.state == "check"
        t += 0.1
    assert m.extra_cuts == 2
    m(t, est(Fg=0.3, Fp=0.0), None)  # a third "not yet": the two extra cuts are spent
    assert m.state == "failed"
    assert m.pop_events()[-1].message == "check -> failed: not cut off after 2 extra cuts"
    assert op.asked[0] == ("cut", 0.3, m)  # from the period after the hold began
    assert ("is_cut_off", 0.4, m) in op.asked and op.asked[-1] == ("is_cut_off", t, m)


def test_the_distance_strategy_pulls_by_distance_with_no_force_target():
    m, probe, op = machine("distance")
    s = m.settings
    m(0.0, est(Fp=-1.0), None)
    m(0.1, est(Fg=0.3), None)
    cmd = m(0.2, est(Fg=0.3, dp=1.0), None)
    assert m.state == "pull" and probe.calls[-1] == ("grasp", s.Fg_target_N, 0.0)
    assert cmd == Command(s.distance_mm_s, 2.0)
    m(0.3, est(Fg=0.3, dp=s.distance_per_cut_mm), None)  # the pull began at 0 mm
    last = m.pop_events()[-1]
    assert (m.state, last.time_s, last.message) == ("hold", 0.3, "pull -> hold: pulled 10.0 mm")
