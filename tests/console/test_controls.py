"""The operator's controls carried out by the loop: pause, resume, abort, new targets, the
resection's answers; every action an event with its source; refusals logged."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from traction.console import Action, Controls, Feed, Operated
from traction.run import RigSpec, assemble
from traction.runlog import COLUMNS, RunLog


class Script:
    """A tap that submits actions when the loop's time passes given marks (the tap runs in
    the loop's thread, like the console's feed: the actions reach the next cycle)."""

    def __init__(self, controls: Controls, plan: list[tuple[float, Action]]) -> None:
        self.controls, self.plan = controls, sorted(plan, key=lambda p: p[0])

    def row(self, values):
        while self.plan and values[0] >= self.plan[0][0]:
            self.controls.submit(self.plan.pop(0)[1])

    def events(self, events):
        pass


def run(spec: RigSpec, plan, plant=None, **kw) -> tuple[RunLog, object]:
    controls = Controls()
    rig = assemble(spec, plant=plant, controls=controls)
    with rig.plant:
        log = rig.run(taps=[Script(controls, plan)], **kw)
    return log, rig


def operator_events(log: RunLog) -> list:
    return [e for e in log.events if e.source == "operator"]


def at(log: RunLog, t: float) -> int:
    return int(np.searchsorted(log["t_s"], t))


def test_pause_holds_still_then_resume_goes_on_and_targets_move_within_limits():
    spec = RigSpec(plant="bench", controller="pid", duration_s=6.0)
    log, rig = run(
        spec,
        [
            (1.0, Action("set_targets", "test", {"Fg_N": 0.15})),
            (2.0, Action("pause", "test")),
            (2.5, Action("pause", "test")),  # already paused: refused
            (3.5, Action("resume", "test")),
            (4.0, Action("set_targets", "test", {"Fp_N": 99.0})),  # beyond F_p max
            (4.1, Action("set_targets", "test", {"Fg_N": math.nan})),
            (4.2, Action("set_targets", "test", {"Fq_N": 0.1})),
            (4.3, Action("cut_done", "test")),  # no resection in this run
            (4.4, Action("launch", "test")),
        ],
    )
    assert isinstance(rig.controller, Operated)
    kinds = [(e.kind, e.data["by"]) for e in operator_events(log)]
    assert kinds == [
        ("operator_set_targets", "test"),
        ("operator_pause", "test"),
        ("operator_refused", "test"),
        ("operator_resume", "test"),
        *[("operator_refused", "test")] * 5,
    ]
    refusals = [e.message for e in operator_events(log) if e.kind == "operator_refused"]
    assert "already paused" in refusals[0]
    assert "outside [0, 3] N" in refusals[1] and "not a number" in refusals[2]
    assert "Fg_N and/or Fp_N" in refusals[3] and "no resection" in refusals[4]
    assert "unknown action" in refusals[5]
    # the new F_g* is the logged target from 1 s on; the profile's F_p* is kept
    i = at(log, 1.05)
    assert np.all(log["Fg_target_N"][i:] == 0.15)
    # paused: the supervisor holds (mode 1) and the drivers come to rest within the move
    # limits; the distances do not change while paused
    p0, p1 = at(log, 2.1), at(log, 3.5)
    assert np.all(log["sup_mode"][p0:p1] == 1)
    assert np.all(log["u1_mm_s"][p0:p1] == 0) and np.all(log["u2_mm_s"][p0:p1] == 0)
    assert np.ptp(log["dl_mm"][p0:p1]) < 1e-9 and np.ptp(log["du_mm"][p0:p1]) < 1e-9
    # resumed: the controller drives again
    assert np.any(log["u2_mm_s"][at(log, 3.6) :] != 0)
    assert log.meta["status"] == "complete"


@pytest.fixture(scope="module")
def aborted():
    """The PID on chicken, aborted at 9 s in the pull (F_p rising)."""
    spec = RigSpec(plant="chicken", controller="pid", duration_s=30.0)
    return run(spec, [(9.0, Action("abort", "test"))])


def test_abort_releases_then_moves_out_and_ends_the_run(aborted):
    log, rig = aborted
    assert log.meta["status"] == "aborted"
    ours = [e for e in log.events if e.source in ("operator", "supervisor")]
    first = {e.kind: e for e in reversed(ours)}  # each kind's first
    t_abort = first["operator_abort"].time_s
    assert 9.0 <= t_abort < 9.05
    released = [e for e in ours if e.kind == "abort_released"][-1]  # the last try's
    done = first["abort_done"]
    assert t_abort < released.time_s < done.time_s <= log["t_s"][-1] + 1e-9
    assert "moved out" in done.message and done.data["moved_mm"] >= 5.0 - 1e-9
    # the release is the supervisor's (mode 3): jaws opened, pull held
    r0, r1 = at(log, t_abort + 0.02), at(log, first["abort_released"].time_s)
    assert np.all(log["sup_mode"][r0:r1] == 3)
    assert np.all(log["u1_mm_s"][r0:r1] == 0) and np.all(log["u2_mm_s"][r0:r1] <= 0)
    # the move out (the last try's): the lower driver backwards by the distance asked
    i_done, r1 = at(log, done.time_s), at(log, released.time_s)
    assert log["dl_mm"][i_done] - log["dl_mm"][r1] == pytest.approx(5.0, abs=0.3)
    # the true forces stayed inside their limits all the way
    k = at(log, t_abort)
    assert np.nanmax(log["Fg_true_N"][k:]) <= rig.limits.Fg_max_N
    assert np.nanmax(log["Fp_true_N"][k:]) <= rig.limits.Fp_max_N
    assert log["Fg_true_N"][-1] < log["Fg_true_N"][k]


def test_actions_during_an_abort_are_refused(aborted):
    log, _ = aborted
    spec = RigSpec(plant="chicken", controller="pid", duration_s=30.0)
    log2, _ = run(
        spec,
        [(9.0, Action("abort", "a")), (9.2, Action("resume", "b")), (9.3, Action("abort", "c"))],
    )
    refused = [e for e in operator_events(log2) if e.kind == "operator_refused"]
    assert [e.data["by"] for e in refused] == ["b", "c"]
    assert all("aborting" in e.message for e in refused)


def test_refusals_decided_outside_the_loop_are_logged_with_their_source():
    controls = Controls()
    rig = assemble(RigSpec(plant="bench", controller="pid", duration_s=0.5), controls=controls)
    controls.refused(Action("pause", "console:2"), "control is held by console:1")
    with rig.plant:
        log = rig.run()
    (e,) = operator_events(log)
    assert e.kind == "operator_refused" and e.data == {"by": "console:2", "action": "pause"}
    assert "held by console:1" in e.message


def test_a_resection_driven_by_the_operator_completes_and_logs_each_answer():
    """The console's path on the simulated bridge: "cut done" makes the plant's cut; the
    resection runs until the procedure ends (no duration)."""
    controls = Controls()
    rig = assemble(RigSpec(plant="chicken", resection="pid-decoupled", seed=1), controls=controls)
    assert rig.duration_s == math.inf

    class Surgeon:  # answers like a person at the page: a cut at each hold, yes at the check
        def row(self, values):
            m = rig.controller.machine
            if m.state == "hold" and not rig.controller.operator.busy:
                controls.submit(Action("cut_done", "console:1"))
                controls.submit(Action("cut_done", "console:1"))  # twice: one is refused
            elif m.state == "check":
                controls.submit(Action("cut_off", "console:1", True))

        def events(self, events):
            pass

    with rig.plant:
        log = rig.run(taps=[Surgeon()])
    states = [e.kind for e in log.events if e.source == "resection"]
    assert states[-2:] == ["move_out", "done"], states
    ops = operator_events(log)
    cuts = [e for e in ops if e.kind == "operator_cut_done"]
    assert len(cuts) == rig.controller.machine.cuts >= 2  # each press, one cut
    assert any(e.kind == "operator_cut_off" and e.data["value"] is True for e in ops)
    assert any("still being made" in e.message for e in ops if e.kind == "operator_refused")
    assert all(e.data["by"] == "console:1" for e in ops)


def test_a_resection_on_a_device_runs_until_aborted_from_the_terminal():
    """A plant that cannot cut (a device): the person at the terminal operates; no duration
    limits the run; 'a' typed at the terminal aborts it."""
    from traction.plant.sim.simulated import SimulatedPlant

    spec = RigSpec(plant="chicken", resection="mpc", seed=0)
    plant = SimulatedPlant(spec.plant_settings(), seed=0)  # no begin_cut: as a device
    rig = assemble(spec, plant=plant)
    assert rig.duration_s == math.inf
    (terminal,) = rig.controller.controls.sources
    r, w = os.pipe()
    with os.fdopen(r) as rf, os.fdopen(w, "w") as wf:
        terminal.stream = rf
        import io

        terminal.out = io.StringIO()
        terminal.line.out, terminal.line.tty = terminal.out, False

        class Typist:
            def row(self, values):
                if values[0] >= 3.0 and not wf.closed:
                    wf.write("bogus\nfg 0.25\na\n")
                    wf.close()

            def events(self, events):
                pass

        with rig.plant:
            log = rig.run(taps=[Typist()])
    assert log.meta["status"] == "aborted"
    ops = [(e.kind, e.data.get("by")) for e in operator_events(log)]
    assert ops[:2] == [("operator_set_targets", "terminal"), ("operator_abort", "terminal")]
    said = terminal.out.getvalue()
    assert "? 'bogus'" in said  # and each operator event is told on the terminal:
    assert "operator_set_targets" in said and "operator_abort" in said and "abort_released" in said
    assert log["t_s"][-1] > 3.0


def test_feed_writes_decimated_rows_with_status_and_all_events_to_its_pipe():
    import os

    from traction.console import LIVE_COLUMNS
    from traction.console.feed import unframe
    from traction.contracts import Event

    r, w = os.pipe()
    feed = Feed(period_s=0.001, rate_hz=50.0, fd=w, status=lambda: {"mode": "normal"})
    assert feed.every == 20 and feed.rate_hz == pytest.approx(50.0)
    row = [0.0] * len(COLUMNS)
    for k in range(100):
        v = list(row)
        v[0] = k * 0.001
        v[COLUMNS.index("Fg_true_N")] = math.nan
        v[COLUMNS.index("t_unix_ns")] = 1_700_000_000_123_456_789 + k
        feed.row(v)
    feed.events([Event(0.05, "operator", "operator_pause", "p" * 1000)])
    feed.close()
    buf = bytearray()
    while chunk := os.read(r, 65536):
        buf.extend(chunk)
    os.close(r)
    frames = unframe(buf)
    rows = [f for f in frames if f[0] == "row"]
    # every 20th, and the last at the end (the final state)
    assert [f[1][0] for f in rows] == pytest.approx([0.0, 0.02, 0.04, 0.06, 0.08, 0.099])
    assert all(f[2] == {"mode": "normal"} for f in rows)
    assert math.isnan(rows[1][1][LIVE_COLUMNS.index("Fg_true_N")])
    assert rows[1][1][LIVE_COLUMNS.index("t_unix_ns")] == 1_700_000_000_123_456_789 + 20
    (ev,) = [f for f in frames if f[0] == "events"]
    assert ev[1] == [(0.05, "operator", "operator_pause", "p" * 300)]  # messages kept short
    assert feed.dropped == 0 and feed.sent == 7
    with pytest.raises(ValueError, match="positive"):
        Feed(0.001, rate_hz=0.0)


def test_a_console_that_stalls_loses_rows_never_the_loops_time():
    """A full pipe (a console process that stopped reading): each write returns at once,
    the rows are counted as dropped; a console gone: the run goes on."""
    import os

    r, w = os.pipe()
    feed = Feed(period_s=0.01, rate_hz=100.0, fd=w)
    row = [0.0] * len(COLUMNS)
    for _ in range(5000):  # ~0.5 MB: far beyond a pipe's 64 kB
        feed.row(row)
    assert feed.dropped > 0 and feed.sent + feed.dropped == 5000
    os.close(r)
    feed.row(row)  # the reader is gone: EPIPE, noted, no exception
    assert feed.closed


def test_the_loop_hands_the_feed_complete_rows_and_logs_the_wall_clock(tmp_path):
    import os

    from traction.console import LIVE_COLUMNS
    from traction.console.feed import unframe
    from traction.run import simulate

    r, w = os.pipe()
    feed = Feed(0.01, rate_hz=10.0, fd=w)
    spec = RigSpec(plant="bench", controller="pid", duration_s=1.0)
    rig = assemble(spec)
    with rig.plant:
        log = rig.run(out_dir=tmp_path, taps=[feed])
    feed.close()
    buf = bytearray()
    while chunk := os.read(r, 65536):
        buf.extend(chunk)
    os.close(r)
    rows = [f[1] for f in unframe(buf) if f[0] == "row"]
    # the first complete row, every 10th after it, and the last (the run's final state)
    assert [round(r[0] / 0.01) for r in rows] == [*range(0, 100, 10), 99]
    j = LIVE_COLUMNS.index("t_unix_ns")
    # exact integers in memory, on disk and in the feed; increasing; near now
    ns = log["t_unix_ns"]
    assert ns.dtype == np.int64 and np.all(np.diff(ns) > 0)
    assert rows[3][j] == int(ns[round(rows[3][0] / 0.01)])
    assert RunLog.load(tmp_path)["t_unix_ns"].tolist() == ns.tolist()
    mem = simulate(spec)["t_unix_ns"]
    assert mem.dtype == np.int64 and len(mem) == 100


def test_a_run_without_a_duration_needs_a_stop():
    from traction.run.loop import run_closed_loop

    rig = assemble(RigSpec(plant="bench", controller="pid"))
    with pytest.raises(ValueError, match="needs a stop condition"):
        run_closed_loop(rig.plant, rig.estimator, rig.controller, rig.reference, math.inf)
    n = iter(range(250))
    log = run_closed_loop(
        rig.plant,
        rig.estimator,
        rig.controller,
        rig.reference,
        math.inf,
        stop=lambda: next(n) == 249 and "done",
    )
    assert len(log) == 250 and log.meta["status"] == "done"
    assert log.meta["duration_s"] is None


def test_an_abort_while_paused_releases_and_moves_out():
    """The abort overrides the pause (found in review: the pause's hold kept the move out
    from moving)."""
    spec = RigSpec(plant="chicken", controller="pid", duration_s=30.0)
    log, _ = run(spec, [(8.0, Action("pause", "a")), (9.0, Action("abort", "a"))])
    assert log.meta["status"] == "aborted"
    (done,) = [e for e in log.events if e.kind == "abort_done"]
    assert done.data["moved_mm"] >= 5.0 - 1e-9
    assert any(e.kind == "operator_pause_cleared" for e in log.events)


def test_a_target_no_float_can_hold_is_refused_and_the_step_goes_on():
    spec = RigSpec(plant="bench", controller="pid", duration_s=2.0)
    log, _ = run(
        spec,
        [
            (0.5, Action("set_targets", "a", {"Fg_N": 10**400})),
            (0.5, Action("pause", "a")),  # the same batch: still taken
        ],
    )
    kinds = [e.kind for e in operator_events(log)]
    assert kinds == ["operator_refused", "operator_pause"]
    assert not [e for e in log.events if e.kind == "controller_error"]


def test_no_zero_grasp_target_in_a_resection():
    controls = Controls()
    rig = assemble(
        RigSpec(plant="chicken", resection="pid-decoupled", seed=1, duration_s=3.0),
        controls=controls,
    )
    controls.submit(Action("set_targets", "a", {"Fg_N": 0.0}))
    with rig.plant:
        log = rig.run()
    (e,) = operator_events(log)
    assert e.kind == "operator_refused" and "drop the tissue" in e.message


@pytest.mark.usefixtures("generated_mpc")  # the abort, not the solver
@pytest.mark.parametrize(
    "controller,t_abort,operator",
    [("pid", 12.0, {}), ("mpc", 12.0, {}), ("pid", 3.0, {"retries": 0})],
)
def test_an_abort_on_a_sample_that_cannot_slip_eases_the_pull_and_ends_held(
    controller, t_abort, operator
):
    """Issue 32, hazard 2: on the bench (the sample cannot slip) the move out pulled the
    released jaws' sample up to the F_p limit (3.02 N from 0.82 N at the abort; 0.52 N from
    0.001 N before the pull) and ended "moved out only 3.74 of 5.0 mm". The move out now
    watches F_p and F_g all the way: the jaws did not let go, so it eases the pull, opens
    further while the spring has room, and ends held still, eased, saying so."""
    spec = RigSpec(plant="bench", controller=controller, duration_s=60.0, operator=operator)
    log, rig = run(spec, [(t_abort, Action("abort", "test"))])
    assert rig.controller.settings.retries == operator.get("retries", 2)  # [operator] reached it
    assert log.meta["status"] == "aborted"
    k = at(log, t_abort)
    fp_true = log["Fp_true_N"]
    # the pull never rises above what it was at the abort (plus the estimator's error)
    assert np.nanmax(fp_true[k:]) <= max(fp_true[k], 0.0) + 0.2
    kinds = [e.kind for e in operator_events(log)]
    assert "abort_not_let_go" in kinds and kinds[-1] == "abort_held"
    assert "abort_done" not in kinds
    (held,) = [e for e in log.events if e.kind == "abort_held"]
    assert "free the tissue by hand" in held.message
    # the retries opened the jaws further and never past the spring's sensing range
    assert held.data["tries"] == rig.controller.settings.retries
    # held still at the end, eased: the drivers at rest, the pull near zero
    assert np.all(log["u1_mm_s"][at(log, held.time_s + 0.05) :] == 0)
    assert fp_true[-1] <= 0.2
    assert np.nanmax(log["Fg_true_N"][at(log, held.time_s) :]) < 0.05
