"""reset() is a new supervisor: one that has run through faults and limits, then reset, answers
a walk exactly as a fresh one does, step by step (its commands, mode, overrides and events).
The mutation run found reset's values untested."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from traction.contracts import Command, Estimate, Flags, Measurement
from traction.supervisor import NOT_ADMITTED, SupervisorSettings
from traction.supervisor.core import Supervisor


def walk(sup: Supervisor, seed: int, n: int, t0: float = 0.0) -> list[tuple]:
    """Readings on a random walk past the limits and back, frames repeated and skipped,
    commands past the speed limits, statuses and overruns (as the engines' agreement test)."""
    rng = np.random.default_rng(seed)
    x = dict(Fd=0.3, dl=0.0, du=0.0, ts=0.1, Fg=0.1, Fp=0.5, Fs=0.2)
    fid, u_sent, out = 0, (0.0, 0.0), []
    for k in range(n):
        t = t0 + 0.01 * k
        for key, step in (("Fd", 0.05), ("ts", 0.02), ("Fg", 0.05), ("Fp", 0.2), ("Fs", 0.3)):
            x[key] += step * rng.standard_normal()
        x["dl"] += 0.5 * rng.standard_normal()
        x["du"] += 0.3 * rng.standard_normal()
        if rng.random() < 0.03:
            key = str(rng.choice(["Fd", "dl", "du", "Fg", "Fp", "Fs"]))
            x[key] = float(rng.choice([-1, 1])) * float(rng.choice([0.5, 2.0, 6.0, 25.0, 41.0]))
        r = rng.random()
        fid = fid + 1 if r < 0.3 else fid - 2 if r < 0.32 else fid + 5 if r < 0.34 else fid
        applied = u_sent if rng.random() < 0.97 else (u_sent[0] + 1.0, u_sent[1])
        m = Measurement(
            t, k, x["Fd"], x["ts"] if rng.random() > 0.01 else math.nan, fid,
            t - 0.03 - 0.3 * (rng.random() < 0.02), x["dl"], x["du"],
            u1_applied_mm_s=applied[0], u2_applied_mm_s=applied[1],
            flags=int(rng.random() < 0.01),
        )  # fmt: skip
        e = Estimate(
            t, x["Fg"], x["Fp"], x["Fs"], x["Fd"], x["dl"] + x["ts"], x["dl"], x["ts"], 0.25,
            0.0, m.camera_age_s, bool(rng.random() > 0.01), "estimate unhealthy", x["du"],
        )  # fmt: skip
        cmd = Command(float(rng.uniform(-35, 35)), float(rng.uniform(-8, 8)))
        status = int(rng.choice([0, 0, 0, 1, 3]))
        compute = 0.003 if rng.random() < 0.05 else 0.0005
        if (k // 100) % 2:  # quiet phases: the held conditions clear
            cmd, status, compute = Command(0.01, 0.0), 0, 0.0005
        if sup.admit(m):
            u = sup.step(t, m, e, cmd, compute, status, bool(rng.random() > 0.05))
        else:
            u = sup.step(t, m, e, NOT_ADMITTED, compute, status)
        u_sent = (u.u1_mm_s, u.u2_mm_s)
        if rng.random() < 0.01:
            sup.request(t, "operator_pause", bool(rng.random() < 0.5), "by the walk")
        events = [(ev.kind, ev.message) for ev in sup.pop_events()]
        out.append((u.u1_mm_s, u.u2_mm_s, sup.mode, sup.limited, events))
    return out


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_a_supervisor_reset_after_a_run_answers_as_a_new_one(seed):
    s = SupervisorSettings(deadline_s=0.002, Fg_max_N=0.4, Fp_max_N=1.5)
    used = Supervisor(s, 0.01)
    walk(used, seed + 100, 600)  # faults, latches, windows filled, a clock gone far
    used.request(6.0, "operator_abort", True, "an abort")  # and the operator's state
    used.reset()
    fresh = Supervisor(s, 0.01)
    got, want = walk(used, seed, 400), walk(fresh, seed, 400)
    for k, (a, b) in enumerate(zip(got, want, strict=True)):
        assert a == b, f"step {k}: after reset {a}, new {b}"


def test_a_supervisor_switched_off_passes_commands_and_never_says_it_overrode_one():
    """``--without-supervisor``: the loop still asks ``limited`` for the controller's
    anti-windup; a supervisor that is off overrides nothing."""
    from tests import factories

    sup = Supervisor(SupervisorSettings(enabled=False), 0.01)
    for k in range(3):
        m = factories.measurement(0.01 * k)
        u = sup.step(0.01 * k, m, factories.estimate(0.01 * k, Fg_N=9.0), Command(40.0, -9.0))
        assert (u.u1_mm_s, u.u2_mm_s) == (40.0, -9.0) and not sup.limited


def test_a_first_step_without_any_time_happens_at_zero():
    from tests import factories

    sup = Supervisor(SupervisorSettings(), 0.01)
    m = dataclasses.replace(factories.measurement(0.5), time_s=math.nan)
    sup.step(math.nan, m, factories.estimate(0.5, Fg_N=9.0), Command(0.0, 0.0))
    (ev,) = [e for e in sup.pop_events() if e.kind == "Fg_over_limit"]
    assert ev.time_s == 0.0 and sup.t_admitted == 0.0


def test_a_clock_standing_still_cannot_grow_the_windows_for_ever():
    """A device whose clock stands still while frames, gaps and readings keep coming: every
    window the supervisor keeps stays within twice its span in periods (and 16), as the C
    twin's fixed rings do; memory does not grow with the run."""
    from tests import factories

    T = 0.01
    sup = Supervisor(SupervisorSettings(), T)
    for k in range(3000):
        m = factories.measurement(
            1.0, T, seq=k, cam_frame_id=k, cam_time_s=1.0, Fd_N=1.0 + 1e-3 * (k % 7),
            ts_mm=0.3 + 1e-3 * (k % 5), du_mm=1.0, flags=int(Flags.SEQ_GAP),
        )  # fmt: skip
        sup.step(1.0, m, factories.estimate(1.0, Fp_N=0.5, dp_mm=2.0), Command(0.0, 0.0))
    cap = lambda span: 2 * span / T + 16  # noqa: E731
    assert len(sup._gaps) <= cap(1.0) and len(sup._uf) <= cap(1.0)
    assert len(sup._pull) <= cap(1.0) and len(sup._hist) <= cap(0.1)
    assert len(sup._cable) <= cap(sup.settings.cable_window_s)
    assert len(sup._sent) <= cap(sup.settings.command_window_s)
    assert len(sup._frames) <= 128 and len(sup._fd) <= 50 and len(sup._d2) <= 48
