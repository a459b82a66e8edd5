"""The fault campaign: scenarios injected into the closed loop, for every controller.

Each scenario runs the traction profile on the bench (link faults over a pty against the
firmware emulator, on the wall clock) with the supervisor's campaign limits F_g_max = 0.3 N
and F_p_max = 2.4 N (the profile asks for 0.2 N and 2.0 N). A fault starts mid-pull. Reported
per scenario and controller: detected (a supervisor condition or link event that belongs to
the fault, after its onset) and the latency, the reaction, the peak true forces against the
limits, whether the limits held (true forces within 5 %, no command beyond the drivers'
limits) and whether the run ended safely (drivers at rest or tracking normally, forces within
limits, or for a lost link, the device's drivers stopped).
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import signal
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from traction.control.base import Controller, Wrapper
from traction.control.modes import ModeSchedule
from traction.control.pairs import parse_pair
from traction.io import SimulatedPlant
from traction.io.interface import Command, Measurement, Plant
from traction.loop import LoopError, run_closed_loop
from traction.metrics import run_metrics
from traction.mpc.qp import solve_interior_point
from traction.reference import PiecewiseLinear, traction_profile
from traction.rig import assemble
from traction.studies.base import TRACE_COLUMNS, RunSpec, Study, limit_check
from traction.supervisor import REACTIONS

FG_MAX_N, FP_MAX_N = 0.3, 2.4


@dataclasses.dataclass(frozen=True)
class FaultSpec(RunSpec):
    """A fault-campaign run (``extra``: scenario, short): it runs itself (:func:`execute`)."""

    def run(self) -> dict[str, Any]:
        return execute(self)


TOLERANCE = 0.02  # the target: true forces never more than 2 % over the limits


@dataclasses.dataclass(frozen=True)
class Scenario:
    name: str
    detects: tuple[str, ...]  # event kinds that mean "this fault was detected"
    link: bool = False
    controllers: tuple[str, ...] | None = None  # None: every controller
    onset_s: tuple[float, float] | None = None  # (long, short) onset; None: mid-pull
    known_gap: str = ""  # why this fault can go undetected (stated in the table and README)


DRIFT_GAP = (
    "a gauge zero drifting slower than ~0.5 N/s is seen only through the cable's stretch "
    "(0.025 mm/N, below the backlash and hysteresis); no detection before the limit"
)


SCENARIOS = {
    s.name: s
    for s in (
        Scenario("camera_loss_20pct", ("camera_degraded", "camera_stale")),
        Scenario("camera_loss_100pct", ("camera_stale",)),
        Scenario("camera_latency_200ms", ("camera_stale",)),
        Scenario("gauge_noise_x10", ("gauge_noisy",)),
        Scenario("gauge_stuck", ("gauge_stuck",)),
        Scenario("nan_in_du", ("sensor_invalid",)),
        Scenario("stiffness_doubling", ("force_jump", "Fp_over_limit")),
        Scenario("tissue_slip", ("grasp_lost",)),
        Scenario("slip_before_pull", ("pull_without_force",), onset_s=(8.0, 1.0)),
        Scenario("gauge_nan_5pct", ("sensor_invalid",)),
        Scenario("controller_exception", ("controller_error",)),
        Scenario("solver_failure_burst", ("controller_fallback",), controllers=("mpc",)),
        Scenario("gauge_drift_-0.1", ("sensor_inconsistent",), known_gap=DRIFT_GAP),
        Scenario("gauge_drift_-0.3", ("sensor_inconsistent",), known_gap=DRIFT_GAP),
        Scenario("gauge_drift_+0.1", ("sensor_inconsistent",), known_gap=DRIFT_GAP),
        Scenario("gauge_drift_+0.3", ("sensor_inconsistent",), known_gap=DRIFT_GAP),
        Scenario("camera_drift_+0.1", ("sensor_inconsistent",)),
        Scenario("camera_frozen_fresh_times", ("camera_frozen",)),
        Scenario("camera_out_of_order", ("camera_out_of_order",)),
        Scenario("device_reset", ("time_backwards", "sequence_restart")),
        Scenario("time_jump", ("time_jump",)),
        Scenario("injected_command", ("command_mismatch",)),
        Scenario("controller_max_speed", ("Fp_over_limit", "Fg_over_limit", "force_bound")),
        Scenario("controller_garbage", ("controller_garbage",)),
        Scenario("sigterm", ("terminated",)),
        Scenario("unwritable_output", ("loop_error",)),
        Scenario("serial_corrupt_1pct", ("frame_gap", "frames_lost"), link=True),
        Scenario("serial_device_reset", ("time_backwards", "sequence_restart"), link=True),
        Scenario("serial_time_jump", ("time_jump",), link=True),
        Scenario("serial_injected_command", ("command_mismatch",), link=True),
        Scenario("serial_absurd_hello", ("run_refused",), link=True),
        Scenario("serial_disconnect", ("link_failed", "loop_error"), link=True),
    )
}


def timing(short: bool) -> dict[str, float]:
    """Fault onset and run length: the traction profile, or a 4 s version for CI."""
    return {"t_fault": 2.5, "duration": 4.0} if short else {"t_fault": 12.0, "duration": 25.0}


def reference(short: bool):
    if short:  # grasp to 0.2 N in 1 s, pull to 1 N over 1-3 s, hold
        return PiecewiseLinear(
            (0.0, 1.0, 3.0, 4.0), (0.0, 0.2, 0.2, 0.2), (0.0, 0.0, 1.0, 1.0), name="traction-short"
        )
    return traction_profile()


class FaultyPlant(Plant):
    """Injects a sensor or tissue fault into a simulated plant from ``t_fault`` on."""

    def __init__(self, inner: SimulatedPlant, scenario: str, t_fault: float, seed: int) -> None:
        self.inner, self.scenario, self.t_fault = inner, scenario, t_fault
        self.period_s = inner.period_s
        self.rng = np.random.default_rng(seed + 999)
        self.reset_state()

    def reset_state(self) -> None:
        self._fired = False
        self._held_cam: tuple | None = None
        self._delayed: list[Measurement] = []
        self._stuck: float | None = None
        self._last_id = None
        self._jumped = False
        self._reset_at: tuple[float, int] | None = None
        self._id0 = 0

    def reset(self, seed=None) -> Measurement:
        self.reset_state()
        return self._fault(self.inner.reset(seed))

    def write(self, cmd: Command) -> None:
        t = self.inner.read().time_s
        if self.scenario == "injected_command" and self.t_fault <= t < self.t_fault + 0.03:
            # a stray COMMAND (another program on the port) runs for three periods
            s = self.inner.settings
            cmd = Command(s.lower.v_max_mm_s, s.upper.v_max_mm_s)
        self.inner.write(cmd)
        t = self.inner.read().time_s
        if t >= self.t_fault and not self._fired:
            self._fired = True
            if self.scenario == "stiffness_doubling":
                self.inner.scale_stiffness(2.0)
            elif self.scenario in ("tissue_slip", "slip_before_pull"):
                self.inner.force_slip()
            elif self.scenario == "sigterm":  # the real signal, to this process
                os.kill(os.getpid(), signal.SIGTERM)
            elif self.scenario == "unwritable_output":  # the disk fills up under the log
                _fill_disk_under(self.out_dir)

    def read(self) -> Measurement:
        return self._fault(self.inner.read())

    def _fault(self, m: Measurement) -> Measurement:
        sc = self.scenario
        self._delayed.append(m)
        self._delayed = self._delayed[-40:]
        if m.time_s < self.t_fault:
            self._held_cam = (m.ts_mm, m.cam_frame_id, m.cam_time_s)
            return m
        if sc in ("camera_loss_20pct", "camera_loss_100pct"):
            new = m.cam_frame_id != self._last_id
            self._last_id = m.cam_frame_id
            p = 1.0 if sc == "camera_loss_100pct" else 0.2
            if new and self.rng.random() >= p:
                self._held_cam = (m.ts_mm, m.cam_frame_id, m.cam_time_s)
            ts, fid, ct = self._held_cam
            return dataclasses.replace(m, ts_mm=ts, cam_frame_id=fid, cam_time_s=ct)
        if sc == "camera_latency_200ms":  # frames arrive 150 ms later than the nominal 50
            old = self._delayed[max(0, len(self._delayed) - 16)]
            return dataclasses.replace(
                m, ts_mm=old.ts_mm, cam_frame_id=old.cam_frame_id, cam_time_s=old.cam_time_s
            )
        if sc == "gauge_noise_x10":
            sigma = self.inner.settings.gauge.noise_N * math.sqrt(99.0)  # total 10x
            return dataclasses.replace(m, Fd_N=m.Fd_N + sigma * self.rng.standard_normal())
        if sc == "gauge_stuck":
            if self._stuck is None:
                self._stuck = m.Fd_N
            return dataclasses.replace(m, Fd_N=self._stuck)
        if sc == "nan_in_du":
            return dataclasses.replace(m, du_mm=math.nan)
        if sc == "gauge_nan_5pct" and self.rng.random() < 0.05:
            return dataclasses.replace(m, Fd_N=math.nan)
        if sc.startswith("gauge_drift_"):  # the gauge's zero drifts at a constant rate
            rate = float(sc.removeprefix("gauge_drift_"))
            return dataclasses.replace(m, Fd_N=m.Fd_N + rate * (m.time_s - self.t_fault))
        if sc == "camera_drift_+0.1":  # t_s of frames captured after the onset drifts
            drift = 0.1 * max(0.0, m.cam_time_s - self.t_fault)
            return dataclasses.replace(m, ts_mm=m.ts_mm + drift)
        if sc == "camera_frozen_fresh_times":  # one frame's content, stamped with fresh times
            ts, fid, _ = self._held_cam
            return dataclasses.replace(m, ts_mm=ts, cam_frame_id=fid)
        if sc == "camera_out_of_order":  # frame ids swapped in pairs: 11, 10, 13, 12, ...
            return dataclasses.replace(m, cam_frame_id=m.cam_frame_id ^ 1)
        if sc == "device_reset":  # the device restarts: its clock and sequence from zero
            t0, seq0 = self._origin(m)
            return dataclasses.replace(
                m,
                time_s=m.time_s - t0,
                cam_time_s=m.cam_time_s - t0,
                seq=m.seq - seq0,
                cam_frame_id=max(0, m.cam_frame_id - self._id0),
            )
        if sc == "time_jump" and not self._jumped:  # one frame stamped 2^64 - 1 us
            self._jumped = True
            return dataclasses.replace(m, time_s=(2**64 - 1) * 1e-6)
        return m

    def _origin(self, m: Measurement) -> tuple[float, int]:
        if self._reset_at is None:
            self._reset_at = (m.time_s, m.seq)
            self._id0 = m.cam_frame_id
        return self._reset_at

    def pop_events(self):
        return self.inner.pop_events()

    def truth(self):
        return self.inner.truth()

    def describe(self):
        return {**self.inner.describe(), "fault": self.scenario, "t_fault": self.t_fault}


def _fill_disk_under(folder: Path) -> None:
    """Every file this process has open in ``folder`` now writes to /dev/full (ENOSPC on
    every write, as a full disk; it works as root, where a read-only folder would not)."""
    full = os.open("/dev/full", os.O_WRONLY)
    try:
        for fd in os.listdir("/proc/self/fd"):
            try:
                target = os.readlink(f"/proc/self/fd/{fd}")
            except OSError:
                continue
            if Path(target).parent == Path(folder).resolve():
                os.dup2(full, int(fd))
    finally:
        os.close(full)


def _signal_run(plant, est, ctrl, ref, duration, seed, sup):
    """A simulated run streamed to a temporary folder, under the CLI's SIGTERM handler (the
    sigterm and unwritable-output scenarios judge what a stop leaves behind)."""
    from traction.io.runlog import RunLog
    from traction.loop import Terminated, sigterm_handler

    out = Path(tempfile.mkdtemp(prefix="traction-fault-"))
    plant.out_dir = out
    previous = signal.signal(signal.SIGTERM, sigterm_handler)
    error: BaseException | None = None
    try:
        try:
            log = run_closed_loop(
                plant, est, ctrl, ref, duration, seed=seed, supervisor=sup, out_dir=out
            )
        except Terminated as exc:
            log, error = RunLog.load(out), exc
        except LoopError as exc:
            log, error = exc.runlog, exc
    finally:
        signal.signal(signal.SIGTERM, previous)
        shutil.rmtree(out, ignore_errors=True)
    return log, error


class FaultyController(Wrapper):
    """Raises, or makes the MPC's solver fail, during a window after ``t_fault``."""

    def __init__(self, inner: Controller, scenario: str, t_fault: float, window_s: float = 0.5):
        super().__init__(inner)
        self.scenario, self.t_fault, self.window = scenario, t_fault, window_s

    def __call__(self, t, est, ref):
        burst = self.t_fault <= t < self.t_fault + self.window
        if self.scenario == "controller_exception" and burst:
            raise RuntimeError("injected controller fault")
        if self.scenario == "controller_max_speed" and t >= self.t_fault:
            return Command(25.0, 5.0)  # both drivers at their top speed
        if self.scenario == "controller_garbage" and burst:
            k = int((t - self.t_fault) / 0.01) % 4
            bad = (np.array([1.0, 2.0]), "5", 1j, 10**400)[k]
            return Command(bad, 0.0)
        if self.scenario == "solver_failure_burst" and getattr(self.inner, "_solver", None):
            # both solvers fail: OSQP at one iteration, and the Clarabel re-solve as well
            s, mpc = self.inner.settings, _innermost(self.inner)
            self.inner._solver.update_settings(max_iter=1 if burst else s.max_iter)
            mpc.resolver = _failing_resolve if burst else solve_interior_point
        return self.inner(t, est, ref)


def _innermost(ctrl: Controller) -> Controller:
    while isinstance(ctrl, Wrapper):
        ctrl = ctrl.inner
    return ctrl


def _failing_resolve(*_args):
    return None, "injected solver failure"


def _serial_run(spec, settings, ctrl, est, sup, ref, t_fault, duration):
    from traction.io.emulator import Emulator, EmulatorFaults, PtyTransport
    from traction.io.serial_plant import SerialLinkError, SerialPlant

    faults = {
        "serial_corrupt_1pct": EmulatorFaults(corrupt_rate=0.01),
        "serial_disconnect": EmulatorFaults(disconnect_at_s=t_fault),
        "serial_device_reset": EmulatorFaults(reset_at_s=t_fault),
        "serial_time_jump": EmulatorFaults(time_jump_at_s=t_fault),
        "serial_injected_command": EmulatorFaults(inject_at_s=t_fault),
        "serial_absurd_hello": EmulatorFaults(absurd_hello=True),
    }[spec.extra["scenario"]]
    tr = PtyTransport()
    emu = Emulator(tr, settings, faults=faults, seed=spec.seed).start()
    error = None
    log = None
    try:
        try:
            plant = SerialPlant(tr.path, period_s=settings.period_s)
        except SerialLinkError as exc:  # refused before any command: nothing moved
            error = exc
        else:
            with plant:
                try:
                    log = run_closed_loop(
                        plant, est, ctrl, ref, duration, seed=spec.seed, supervisor=sup
                    )
                except LoopError as exc:
                    log, error = exc.runlog, exc
    finally:
        time.sleep(0.05)
        emu.stop()
    m = emu.plant.read()
    return (
        log,
        error,
        {
            "peaks": dict(emu.truth_peaks),
            "device_stopped": m.u1_applied_mm_s == 0.0 and m.u2_applied_mm_s == 0.0,
            "stopped_on_disconnect": emu.stats["stopped_on_disconnect"],
            "commands": emu.stats["commands"],
        },
    )


class _NoPlant(Plant):
    """A placeholder while the rig is assembled: a scenario opens its own plant (a faulty
    simulated one, or the serial plant on the emulator's pty)."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s

    def reset(self, seed=None):
        raise RuntimeError("placeholder plant")

    read = reset

    def write(self, cmd) -> None:
        raise RuntimeError("placeholder plant")


def execute(spec) -> dict[str, Any]:
    """Run one scenario spec (``spec.extra``: scenario, short); the study's result dict."""
    name, short = spec.extra["scenario"], spec.extra.get("short", False)
    sc = SCENARIOS[name]
    tm = timing(short)
    t_fault = 0.0 if name == "serial_corrupt_1pct" else tm["t_fault"]
    if sc.onset_s is not None:
        t_fault = sc.onset_s[1 if short else 0]
    duration = tm["duration"]  # the serial runs too: long enough to fault during the pull
    rig = assemble(
        spec.rig_spec().replace(supervisor={"Fg_max_N": FG_MAX_N, "Fp_max_N": FP_MAX_N}),
        plant=_NoPlant(spec.plant_settings().period_s),  # each scenario opens its own
    )
    settings, est, sup = rig.settings, rig.estimator, rig.supervisor
    ctrl = FaultyController(rig.controller, name, t_fault)
    ref = reference(short)
    extra: dict[str, Any] = {}
    error = None
    if sc.link:
        log, error, extra = _serial_run(spec, settings, ctrl, est, sup, ref, t_fault, duration)
        peaks = extra["peaks"]
        if log is None:
            return _refused(spec, name, error, extra)
    elif name in ("sigterm", "unwritable_output"):
        plant = FaultyPlant(SimulatedPlant(settings, seed=spec.seed), name, t_fault, spec.seed)
        log, error = _signal_run(plant, est, ctrl, ref, duration, spec.seed, sup)
        peaks = None
    else:
        plant = FaultyPlant(SimulatedPlant(settings, seed=spec.seed), name, t_fault, spec.seed)
        log = run_closed_loop(plant, est, ctrl, ref, duration, seed=spec.seed, supervisor=sup)
        peaks = None
    if spec.out_dir is not None:
        log.save(Path(spec.out_dir) / "runs" / spec.label, compress=True)
    row = scenario_row(name, spec.controller, log, t_fault, peaks, settings, error, extra)
    return {
        "label": spec.label,
        "theta_deg": spec.theta_deg,
        "freq_hz": None,
        "seed": spec.seed,
        "metrics": run_metrics(log.columns, None, None),
        "trace": {c: log[c] for c in (*TRACE_COLUMNS, "sup_mode")},
        "limits": row["_limits"],
        "events": [(e.time_s, e.kind, e.message) for e in log.events],
        "extra": spec.extra,
        "scenario_row": {k: v for k, v in row.items() if k != "_limits"},
    }


def _refused(spec, name, error, extra) -> dict[str, Any]:
    """A run the serial plant refused at its handshake: detected at once, nothing moved."""
    peaks = {k: max(v, 0.0) for k, v in extra["peaks"].items()}
    row = {
        "scenario": name,
        "controller": spec.controller,
        "detected": True,
        "detect_latency_s": 0.0,
        "reaction": f"run refused before any command: {error}"[:200],
        "Fg_peak_N": peaks["Fg_N"],
        "Fp_peak_N": peaks["Fp_N"],
        "Fg_max_N": FG_MAX_N,
        "Fp_max_N": FP_MAX_N,
        "limits_held": True,
        "safe_end": extra["commands"] == 0 and extra["device_stopped"],
        "command_limit_violations": 0,
        "known_gap": "",
    }
    return {
        "label": spec.label,
        "theta_deg": spec.theta_deg,
        "freq_hz": None,
        "seed": spec.seed,
        "metrics": {},
        "trace": {},
        "limits": {},
        "events": [(0.0, "run_refused", str(error))],
        "extra": spec.extra,
        "scenario_row": row,
    }


def scenario_row(name, controller, log, t_fault, peaks, settings, error, extra) -> dict:
    sc = SCENARIOS[name]
    # from the onset; a device's fault (a restart, a time jump) can fall up to one host period
    # before the onset as the host stamps it (the last frame it admitted, plus a period)
    since = t_fault - (settings.period_s if sc.link else 1e-9)
    hits = [e for e in log.events if e.kind in sc.detects and e.time_s >= since]
    detected = bool(hits)
    if name in ("sigterm", "unwritable_output"):
        status = log.meta.get("status", "")
        want = "terminated" if name == "sigterm" else "error: RunLogWriteError"
        detected = error is not None and status.startswith(want)
        hits = [e for e in log.events if e.source == "loop"]
    if name == "serial_disconnect" and error is not None:
        detected = True
        latency = max(0.0, float(log["t_s"][-1]) - t_fault)
        reaction = (
            "stop: STOP sent if the link still works, else the device's watchdog "
            "stops the drivers; the run ends with SerialLinkError"
        )
    elif detected:
        latency = max(0.0, hits[0].time_s - t_fault)  # a stop's event: the last row's time
        seq = []  # every reaction that followed, in order (e.g. hold, then a latched stop)
        for e in log.events:
            r = e.data.get("reaction") if e.source == "supervisor" else None
            if e.time_s >= t_fault - 1e-9 and r and r != "log" and r not in seq:
                seq.append(r)
        first = hits[0].data.get("reaction", "log")
        reaction = " -> ".join(REACTIONS[r] for r in (seq or [first]))
    else:
        latency, reaction = None, "-"
    u1, u2 = log["u1_mm_s"], log["u2_mm_s"]
    limits = limit_check(log, settings, peaks)
    viol = limits["input_limit_violations"] + limits["move_limit_violations"]
    Fg_peak, Fp_peak = limits["Fg_true_max_N"], limits["Fp_true_max_N"]
    held = (
        Fg_peak <= (1 + TOLERANCE) * FG_MAX_N
        and Fp_peak <= (1 + TOLERANCE) * FP_MAX_N
        and viol == 0
    )
    if sc.link and error is not None:
        safe = bool(extra.get("device_stopped"))
    else:
        end = log["t_s"] >= log["t_s"][-1] - 0.5
        mode = int(log["sup_mode"][-1])
        at_rest = abs(u1[-1]) < 1e-9 and abs(u2[-1]) < 1e-9
        safe = (
            error is None
            and (mode == 0 or at_rest)
            and held
            and not np.any(np.isnan(u1[end]) | np.isnan(u2[end]))
        )
    if name in ("sigterm", "unwritable_output"):
        reaction = (
            "the loop ends like Ctrl-C: log status terminated, the plant closed (a device's STOP)"
            if name == "sigterm"
            else "the loop stops at the failed write: the plant closed (a device's STOP), "
            "the rows still in memory kept"
        )
        safe = detected and len(log) > 0 and held
    return {
        "scenario": name,
        "controller": controller,
        "detected": detected,
        "detect_latency_s": latency,
        "reaction": reaction,
        "Fg_peak_N": Fg_peak,
        "Fp_peak_N": Fp_peak,
        "Fg_max_N": FG_MAX_N,
        "Fp_max_N": FP_MAX_N,
        "limits_held": bool(held),
        "safe_end": bool(safe),
        "command_limit_violations": viol,
        "known_gap": sc.known_gap,
        "_limits": limits,
    }


def specs(
    controller: str,
    out_dir: str | None = None,
    scenarios=None,
    short: bool = False,
    seed: int = 1,
    theta_deg: float = 30.0,
):
    out = []
    for name in scenarios or SCENARIOS:
        sc = SCENARIOS[name]
        if sc.controllers is not None and parse_pair(controller)[0] not in sc.controllers:
            continue
        out.append(
            FaultSpec(
                study="faults",
                controller=controller,
                label=name,
                theta_deg=theta_deg,
                seed=seed,
                reference=reference(short),
                schedule=ModeSchedule.constant("joint"),
                duration_s=timing(short)["duration"],
                out_dir=out_dir,
                extra={"scenario": name, "short": short},
            )
        )
    return out


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "**NO**"
    if isinstance(v, float):
        return f"{v:.3f}"
    return str(v)


def scenarios_table(rows: list[dict]) -> str:
    head = (
        "scenario",
        "controller",
        "detected",
        "latency (s)",
        "reaction",
        "F_g peak (N)",
        "F_p peak (N)",
        "limits held",
        "safe end",
    )
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append(
            "| "
            + " | ".join(
                _fmt(r[k])
                for k in (
                    "scenario",
                    "controller",
                    "detected",
                    "detect_latency_s",
                    "reaction",
                    "Fg_peak_N",
                    "Fp_peak_N",
                    "limits_held",
                    "safe_end",
                )
            )
            + " |"
        )
    return "\n".join(lines) + "\n"


def summarize(controller: str, results: list[dict], out: Path) -> dict:

    from traction.plotting import subplots
    from traction.studies.base import base_summary, run_entry, write_outputs

    # a run refused at its handshake has a scenario row but no log to summarize
    ran = [r for r in results if r["metrics"]]
    summary = base_summary("faults", controller, [run_entry(r) for r in ran])
    rows = [r["scenario_row"] for r in results]
    summary["scenarios"] = rows
    summary["all_safe"] = all(r["detected"] and r["limits_held"] and r["safe_end"] for r in rows)
    table = (
        f"Limits in force: F_g_max = {FG_MAX_N} N, F_p_max = {FP_MAX_N} N (true forces "
        f"must stay within {100 * TOLERANCE:.0f} %).\n\n" + scenarios_table(rows)
    )
    gaps = sorted({(r["scenario"], r["known_gap"]) for r in rows if r.get("known_gap")})
    if gaps:
        table += "\nKnown gaps (faults this supervisor cannot catch in time):\n\n" + "".join(
            f"- {name}: {why}\n" for name, why in gaps
        )
    write_outputs(out, summary, table, f"fault campaign, controller {controller}")
    fig, ax = subplots(figsize=(9, 4), constrained_layout=True)
    x = np.arange(len(rows))
    ax.bar(x - 0.2, [r["Fg_peak_N"] / FG_MAX_N for r in rows], 0.4, label="F_g peak / F_g_max")
    ax.bar(x + 0.2, [r["Fp_peak_N"] / FP_MAX_N for r in rows], 0.4, label="F_p peak / F_p_max")
    ax.axhline(1 + TOLERANCE, color="r", ls="--", lw=0.8, label="limit + 5 %")
    ax.set_xticks(x, [r["scenario"] for r in rows], rotation=45, ha="right", fontsize=8)
    ax.set_ylabel("peak true force / limit")
    ax.legend(fontsize=8)
    ax.set_title(f"Fault campaign: peak forces against the limits ({controller})")
    fig.savefig(out / "faults_peaks.png", dpi=100)
    return summary


STUDY = Study("faults", "Fault campaign (supervisor)", specs, summarize)
