"""The compiled supervisor against its Python reference: the same admissions, commands, modes,
anti-windup flags and events (kinds, times and texts), step by step, in closed loops with the
faults of the fault study, with garbage from a hypothesis fuzz, and through the reference's
own behavioural tests (``tests/supervisor/test_supervisor.py`` runs every test on both engines
through its ``engine`` fixture)."""

from __future__ import annotations

import dataclasses
import math
import os
import shutil

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.supervisor.test_supervisor import est, meas
from traction.contracts import Command, Estimate, Measurement
from traction.plant import SimulatedPlant, preset
from traction.run import RigSpec, assemble
from traction.run.loop import run_closed_loop
from traction.settings import override
from traction.supervisor import NOT_ADMITTED, Supervisor, SupervisorSettings
from traction.supervisor import compiled as sc

if shutil.which(os.environ.get("CC", "cc").split()[0]) is None:  # pragma: no cover
    pytest.skip("no C compiler: the compiled supervisor is not built", allow_module_level=True)

#: bit for bit (the same operations in the same order, no fused multiply-adds)
TOL = 0.0


class Twin:
    """Both engines on every call; the reference's answers go on, any difference fails."""

    def __init__(self, settings=None, period_s=0.01, ks=2.5, kt=0.25) -> None:
        self.ref = Supervisor(settings, period_s, ks, kt)
        self.c = sc.CompiledSupervisor(settings, period_s, ks, kt)
        self.steps = 0
        self.moving = 0  # steps that sent a command other than zero
        self.kinds: set[str] = set()

    def __getattr__(self, name):
        return getattr(self.ref, name)

    def _same_events(self) -> None:
        a, b = self.ref.events, self.c.events
        assert [(e.time_s, e.kind, e.message, e.data) for e in a] == [
            (e.time_s, e.kind, e.message, e.data) for e in b
        ], f"events differ at step {self.steps}"
        self.kinds |= {e.kind for e in a}

    def reset(self) -> None:
        self.ref.reset()
        self.c.reset()

    def describe(self):
        return self.ref.describe()

    def admit(self, m) -> bool:
        a, b = self.ref.admit(m), self.c.admit(m)
        assert a == b, f"admit differs at step {self.steps}: {a} vs {b}"
        self._same_events()
        return a

    def step(self, *args, **kw) -> Command:
        u = self.ref.step(*args, **kw)
        v = self.c.step(*args, **kw)
        self.steps += 1
        self.moving += u.u1_mm_s != 0.0 or u.u2_mm_s != 0.0
        assert abs(u.u1_mm_s - v.u1_mm_s) <= TOL and abs(u.u2_mm_s - v.u2_mm_s) <= TOL, (
            f"step {self.steps}: {u} vs {v}"
        )
        assert (self.ref.mode, self.ref.limited) == (self.c.mode, self.c.limited), self.steps
        assert set(self.ref.active) == set(self.c.active)
        self._same_events()
        return u

    @property
    def mode(self):
        return self.ref.mode

    @property
    def limited(self):
        return self.ref.limited

    def request(self, *args, **kw) -> None:
        self.ref.request(*args, **kw)
        self.c.request(*args, **kw)
        self._same_events()

    def pop_events(self):
        self._same_events()
        self.c.pop_events()
        return self.ref.pop_events()


def twin_for(rig) -> Twin:
    r = rig.supervisor
    return Twin(r.settings, r.T, r.ks, r.kt)


def _rig(controller="pid", seconds=6.0, **plant):
    s = override(preset("bench"), {"forceps": {"theta_deg": 30.0}, **plant})
    from traction.reference import traction_profile

    return assemble(
        RigSpec(s, controller, reference=traction_profile(), duration_s=seconds, seed=3)
    )


@pytest.mark.parametrize("controller", ["pid", "mpc"])
def test_closed_loops_on_the_bench_agree_step_by_step(controller):
    rig = _rig(controller, seconds=8.0)
    tw = twin_for(rig)
    log = run_closed_loop(
        rig.plant, rig.estimator, rig.controller, rig.reference, 8.0, seed=3, supervisor=tw
    )
    assert tw.steps == len(log["t_s"]) == 800
    assert tw.moving > 700  # the shaping ran on live commands, not only the checks


# the fault study's scenarios on the simulated plant (the serial ones: tests/io)
FAULTS = [
    "camera_loss_20pct",
    "camera_loss_100pct",
    "gauge_noise_x10",
    "gauge_stuck",
    "nan_in_du",
    "stiffness_doubling",
    "tissue_slip",
    "slip_before_pull",
    "gauge_nan_5pct",
    "controller_exception",
    "gauge_drift_+0.3",
    "camera_drift_+0.1",
    "camera_frozen_fresh_times",
    "camera_out_of_order",
    "device_reset",
    "time_jump",
    "injected_command",
    "controller_max_speed",
    "controller_garbage",
]


@pytest.mark.parametrize("name", FAULTS)
def test_fault_scenarios_agree_step_by_step(name):
    from traction.studies import fault_injection as fi

    tm = fi.timing(True)
    t_fault = fi.SCENARIOS[name].onset_s[1] if fi.SCENARIOS[name].onset_s else tm["t_fault"]
    s = override(preset("bench"), {"forceps": {"theta_deg": 30.0}})
    rig = assemble(
        RigSpec(
            s,
            "pid",
            reference=fi.reference(True),
            duration_s=tm["duration"],
            seed=2,
            supervisor={"Fg_max_N": fi.CAMPAIGN_FG_LIMIT_N, "Fp_max_N": fi.CAMPAIGN_FP_LIMIT_N},
        )
    )
    tw = twin_for(rig)
    plant = fi.FaultyPlant(SimulatedPlant(rig.settings, seed=2), name, t_fault, 2)
    ctrl = fi.FaultyController(rig.controller, name, t_fault)
    run_closed_loop(
        plant, rig.estimator, ctrl, fi.reference(True), tm["duration"], seed=2, supervisor=tw
    )
    assert tw.steps == round(tm["duration"] / rig.settings.period_s)
    detects = set(fi.SCENARIOS[name].detects)
    assert detects & tw.kinds or name.startswith("gauge_drift"), (name, tw.kinds)


def test_operator_requests_and_a_deadline_agree():
    tw = Twin(SupervisorSettings(deadline_s=0.002), 0.01)
    good = Command(1.0, 0.5)
    for k in range(300):
        t = 0.01 * k
        m = Measurement(t, k, 0.3, 0.05, k // 3, t - 0.02, 0.1 * t, 0.05 * t)
        e = Estimate(t, 0.2, 0.5, 0.1, 0.3, 0.0, 0.0, 0.05, 0.25, 0.0, 0.02, True, "", 0.05 * t)
        if k == 50:
            tw.request(t, "operator_pause", True, "pause by test")
        if k == 80:
            tw.request(t, "operator_pause", False)
        if k == 200:
            tw.request(t, "operator_abort", True)
        assert tw.admit(m)
        tw.step(t, m, e, good, 0.003 if 100 <= k < 110 else 0.0)
    assert {
        "operator_pause",
        "operator_pause_cleared",
        "deadline_overruns",
        "operator_abort",
    } <= tw.kinds


_garbage = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.none(),
    st.text(max_size=3),
    st.booleans(),
    st.just(np.float64(0.5)),
    st.just(complex(1, 1)),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_garbage_of_any_type_agrees(data):
    """Measurements, estimates and commands with fields of any type or value, and the
    admission refusing some: both engines say and send the same."""
    tw = Twin(SupervisorSettings(), 0.01)
    n = data.draw(st.integers(5, 40))
    for k in range(n):
        t = 0.01 * k
        # the reference tests' nominal reading and estimate, one field replaced by garbage
        fields = dataclasses.asdict(meas(t, seq=k, flags=0))
        if data.draw(st.booleans()):
            key = data.draw(st.sampled_from(sorted(fields)))
            fields[key] = data.draw(_garbage)
        m = Measurement(**fields)
        ef = dataclasses.asdict(est(t, problem=""))
        if data.draw(st.booleans()):
            key = data.draw(st.sampled_from(sorted(ef)))
            ef[key] = data.draw(_garbage)
        e = Estimate(**ef)
        cmd = data.draw(
            st.one_of(
                st.builds(Command, st.floats(-50, 50), st.floats(-10, 10)),
                st.builds(Command, _garbage, _garbage),
                st.just(RuntimeError("boom")),
                _garbage,
            )
        )
        admitted = tw.admit(m)
        tw.step(t, m, e, cmd if admitted else NOT_ADMITTED, data.draw(_garbage), 0, True)


def test_whole_numbers_beyond_2_53_are_not_numbers():
    """A sequence or frame id a double cannot count is garbage to both engines: held."""
    tw = Twin()
    for k in range(5):
        t = 0.01 * k
        m = Measurement(t, 2**60 + k, 0.3, 0.05, 2**54, t, 0.0, 0.0)
        e = Estimate(t, 0.2, 0.5, 0.1, 0.3, 0.0, 0.0, 0.05, 0.25, 0.0, 0.0, True, "", 0.0)
        tw.admit(m)
        u = tw.step(t, m, e, Command(1.0, 1.0))
    assert tw.mode == "hold" and "sensor_invalid" in tw.ref.active and math.isfinite(u.u1_mm_s)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(50, 600))
def test_random_walks_through_every_condition_agree(seed, n):
    """Readings on a random walk with excursions past every limit and back (the forces, the
    spring, the gauge's range, the travel ends), device flags, frames repeated, skipped and
    out of order, commands past the speed limits, controller statuses and overruns: the
    conditions start and clear the same in both engines."""
    rng = np.random.default_rng(seed)
    s = SupervisorSettings(deadline_s=0.002, Fg_max_N=0.4, Fp_max_N=1.5)
    tw = Twin(s, 0.01)
    x = dict(Fd=0.3, dl=0.0, du=0.0, ts=0.1, Fg=0.1, Fp=0.5, Fs=0.2, dp=0.0)
    fid, u_sent, burst = 0, (0.0, 0.0), 0
    flag_bits = (1, 8, 16, 32, 64, 256, 1 << 16, 1 << 17)
    for k in range(n):
        t = 0.01 * k
        for key, step in (("Fd", 0.05), ("ts", 0.02), ("Fg", 0.05), ("Fp", 0.2), ("Fs", 0.3)):
            x[key] += step * rng.standard_normal()
        x["dl"] += 0.5 * rng.standard_normal()
        x["du"] += 0.3 * rng.standard_normal()
        if rng.random() < 0.02:  # an excursion: a limit, a range end, a travel end
            key = rng.choice(["Fd", "dl", "du", "Fg", "Fp", "Fs"])
            x[key] = float(rng.choice([-1, 1])) * float(
                rng.choice([0.5, 2.0, 4.98, 6.0, 14.98, 25.0, 39.98, 41.0])
            )
        x["dp"] = x["dl"] + x["ts"]
        r = rng.random()
        fid = fid + 1 if r < 0.3 else fid - 2 if r < 0.32 else fid + 5 if r < 0.34 else fid
        flags = sum(b for b in flag_bits if rng.random() < 0.01)
        applied = u_sent if rng.random() < 0.97 else (u_sent[0] + 1.0, u_sent[1])
        m = Measurement(
            t,
            k,
            x["Fd"],
            x["ts"] if rng.random() > 0.01 else math.nan,
            fid,
            t - 0.03 - 0.3 * (rng.random() < 0.02),
            x["dl"],
            x["du"],
            u1_applied_mm_s=applied[0],
            u2_applied_mm_s=applied[1],
            flags=flags,
        )
        e = Estimate(
            t,
            x["Fg"],
            x["Fp"],
            x["Fs"],
            x["Fd"],
            x["dp"],
            x["dl"],
            x["ts"],
            0.25,
            0.0,
            m.camera_age_s,
            bool(rng.random() > 0.01),
            "estimate unhealthy",
            x["du"],
        )
        quiet = (k // 150) % 2 == 1  # phases where the logged conditions may clear
        cmd = Command(float(rng.uniform(-35, 35)), float(rng.uniform(-8, 8)))
        status = int(rng.choice([0, 0, 0, 1, 3]))
        burst = 4 if rng.random() < 0.02 else max(burst - 1, 0)  # overruns, a few in a row
        compute = 0.003 if burst or rng.random() < 0.03 else 0.0005
        if quiet:
            cmd, status, compute = Command(0.01, 0.0), 0, 0.0005
        if tw.admit(m):
            u = tw.step(t, m, e, cmd, compute, status, bool(rng.random() > 0.05))
        else:
            u = tw.step(t, m, e, NOT_ADMITTED, compute, status)
        u_sent = (u.u1_mm_s, u.u2_mm_s)
        if rng.random() < 0.01:
            tw.request(t, "operator_pause", bool(rng.random() < 0.5), "by the walk")


def test_the_random_walks_reach_every_condition():
    """The walks above are not vacuous: over a few of them every condition but the
    scenario-only ones starts, and the hold conditions clear."""
    seen: set[str] = set()
    orig = Twin._same_events

    def record(self):
        orig(self)
        seen.update(e.kind for e in self.ref.events)

    Twin._same_events = record
    try:
        for seed in range(6):
            test_random_walks_through_every_condition_agree.hypothesis.inner_test(seed=seed, n=600)
    finally:
        Twin._same_events = orig
    from traction.supervisor.settings import CONDITIONS

    never = set(CONDITIONS) - seen
    assert never <= {
        "operator_abort",
        "gauge_drift",  # the drift monitor's requests (tests/drift/test_drift.py)
        "zero_untrusted",
        "zero_refused",
        "grasp_lost",
        "pull_without_force",
        "camera_frozen",
        "gauge_noisy",
        "gauge_stuck",
        "sensor_inconsistent",
        "force_jump",
        "controller_error",
        "controller_repeated_errors",
        "controller_garbage",
        "time_backwards",
        "sequence_restart",
        "time_jump",
        "camera_stale",
    }, never
    cleared = {k[: -len("_cleared")] for k in seen if k.endswith("_cleared")}
    assert {
        "Fg_over_limit",
        "Fp_over_limit",
        "spring_over_range",
        "controller_fallback",
        "deadline_overrun",
    } <= cleared, cleared


def test_without_a_compiler_auto_is_the_reference_and_compiled_a_one_line_error(
    monkeypatch, tmp_path, caplog
):
    monkeypatch.setenv("TRACTION_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("CC", "no-such-cc")
    monkeypatch.setattr(sc, "_loaded", {})
    monkeypatch.setattr("traction.buildcache._warned", set())  # said once per process
    sup = sc.make_supervisor(SupervisorSettings(), 0.01)
    assert type(sup) is Supervisor and sup.describe()["engine"] == "python"
    assert "Python engine" in caplog.text and "no-such-cc" in caplog.text
    with pytest.raises(sc.EngineUnavailable, match="no C compiler"):
        sc.make_supervisor(engine="compiled")
    monkeypatch.setenv("TRACTION_SUPERVISOR_ENGINE", "python")
    assert type(sc.make_supervisor()) is Supervisor
    with pytest.raises(ValueError, match="engine"):
        sc.make_supervisor(engine="fast")


def test_a_compiled_supervisor_is_not_copied_silently():
    import copy
    import pickle

    sup = sc.CompiledSupervisor()
    for attempt in (lambda: copy.deepcopy(sup), lambda: pickle.dumps(sup)):
        with pytest.raises(TypeError, match="lives in C"):
            attempt()


def test_the_installed_package_builds_its_own_supervisor():
    """Where a compiler is, the installed package (its C source among its data) builds and
    loads the compiled engine: the default is not the reference by accident."""
    assert sc.library() is not None
    assert sc.make_supervisor().describe()["engine"] == "compiled"


def test_a_clock_standing_still_keeps_the_windows_bounded_in_both_engines():
    """A device that keeps sending one time stamp (a frozen clock is admitted: it does not go
    back): the time windows stop at twice their span in periods, the same in both engines,
    instead of growing (and slowing each step) for as long as it lasts."""
    tw = Twin(SupervisorSettings(), 0.001)
    for k in range(5000):
        m = meas(1.0, seq=k, cam_frame_id=k // 33)
        assert tw.admit(m)
        tw.step(1.0, m, est(1.0), Command(0.5, 0.1))
    ref = tw.ref
    cap = ref._window_cap(1.0)
    assert cap == 2016 and len(ref._uf) == cap and len(ref._pull) == cap
    assert len(ref._sent) == ref._window_cap(0.1) and len(ref._hist) == ref._window_cap(0.1)


def test_sums_are_left_to_right_whatever_pythons_sum_does():
    """Python 3.12's sum of floats compensates its rounding; the C adds left to right, and so
    does the reference (a review found the cable check stopping in one engine only on 3.12)."""
    from traction.supervisor.core import _plain_sum

    assert _plain_sum([1e16, 1.0, -1e16]) == 0.0  # (math.fsum and 3.12's sum: 1.0)
    tw = Twin(SupervisorSettings(), 0.01)
    for k in range(160):
        t = 0.01 * k
        fid = k // 3
        ts = (-1e16, -1.0, 1e16, 0.0, 0.0)[fid - 1] if 1 <= fid <= 5 else 0.3
        m = meas(t, cam_frame_id=fid, cam_time_s=t - 0.01, ts_mm=ts, Fd_N=1.0)
        tw.admit(m)
        tw.step(t, m, est(t), Command(0.0, 0.0))


@pytest.mark.parametrize(
    "u",
    [np.float32(30.1), np.float16(1.3), np.int64(3), 7, True],
)
def test_commands_of_other_number_types_are_doubles_to_both(u):
    """A controller of one's own returning numpy scalars, ints or a Fraction: both engines
    compute in doubles and say the same (the reference computed in float16 before)."""
    from fractions import Fraction

    for value in (u, Fraction(40), Fraction(1, 3)):
        tw = Twin(SupervisorSettings(), 0.01)
        for k in range(30):
            t = 0.01 * k
            m = meas(t)
            tw.admit(m)
            tw.step(t, m, est(t), Command(value, value))
