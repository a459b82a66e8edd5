"""One fault-campaign run: the rig with the campaign's limits, the fault injected (in the
simulated plant, the controller, or the emulated device behind a pty), and its scenario row:
detected and how soon, the reaction, the peaks against the limits, a safe end."""

from __future__ import annotations

import shutil
import signal
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from traction.contracts import Plant
from traction.metrics import run_metrics
from traction.plant import SimulatedPlant
from traction.run import assemble
from traction.run.loop import LoopError, run_closed_loop
from traction.studies.base import TRACE_COLUMNS, limit_check
from traction.studies.fault_injection import (
    CAMPAIGN_FG_LIMIT_N,
    CAMPAIGN_FP_LIMIT_N,
    SCENARIOS,
    TOLERANCE,
    FaultyController,
    FaultyPlant,
    reference,
    timing,
)
from traction.supervisor import REACTIONS


def _signal_run(plant, est, ctrl, ref, duration, seed, sup, meta=None):
    """A simulated run streamed to a temporary folder, under the CLI's SIGTERM handler (the
    sigterm and unwritable-output scenarios judge what a stop leaves behind)."""
    from traction.run.loop import Terminated, sigterm_handler
    from traction.runlog import RunLog

    out = Path(tempfile.mkdtemp(prefix="traction-fault-"))
    plant.out_dir = out
    previous = signal.signal(signal.SIGTERM, sigterm_handler)
    error: BaseException | None = None
    try:
        try:
            log = run_closed_loop(
                plant, est, ctrl, ref, duration, seed=seed, supervisor=sup, out_dir=out, meta=meta
            )
        except Terminated as exc:
            log, error = RunLog.load(out), exc
        except LoopError as exc:
            log, error = exc.runlog, exc
    finally:
        signal.signal(signal.SIGTERM, previous)
        shutil.rmtree(out, ignore_errors=True)
    return log, error


def _serial_run(spec, settings, ctrl, est, sup, ref, t_fault, duration, meta=None):
    from traction.plant.emulator import Emulator, EmulatorFaults, PtyTransport
    from traction.plant.serial.plant import SerialLinkError, SerialPlant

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
    plant = None
    try:
        try:
            plant = SerialPlant(tr.path, period_s=settings.period_s)
        except SerialLinkError as exc:  # refused before any command: nothing moved
            error = exc
        else:
            with plant:
                try:
                    log = run_closed_loop(
                        plant, est, ctrl, ref, duration, seed=spec.seed, supervisor=sup, meta=meta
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
            # what the host's side of the link went through (issue 32: a row said "detected,
            # safe end" over overruns and late frames it did not mention)
            "counters": dict(plant.counters) if plant is not None else {},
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
    rs = spec.rig_spec()  # the campaign's limits over a lab file's, its MPC's planning too
    campaign = {"Fg_max_N": CAMPAIGN_FG_LIMIT_N, "Fp_max_N": CAMPAIGN_FP_LIMIT_N}
    mpc = {**rs.mpc, **{k: min(v, rs.mpc.get(k, v)) for k, v in campaign.items()}}
    rig = assemble(
        rs.replace(supervisor={**rs.supervisor, **campaign}, mpc=mpc if rs.mpc else {}),
        plant=_NoPlant(spec.plant_settings().period_s),  # each scenario opens its own
    )
    settings, est, sup = rig.settings, rig.estimator, rig.supervisor
    ctrl = FaultyController(rig.controller, name, t_fault)
    ref = reference(short)
    # the log says what ran, but holds no "rig": its faults are the study's, not a spec's
    meta = {"study": "faults", "scenario": name, "label": spec.label}
    extra: dict[str, Any] = {}
    error = None
    if sc.link:
        log, error, extra = _serial_run(
            spec, settings, ctrl, est, sup, ref, t_fault, duration, meta
        )
        peaks = extra["peaks"]
        if log is None:
            return _refused(spec, name, error, extra)
    elif name in ("sigterm", "unwritable_output"):
        plant = FaultyPlant(SimulatedPlant(settings, seed=spec.seed), name, t_fault, spec.seed)
        log, error = _signal_run(plant, est, ctrl, ref, duration, spec.seed, sup, meta)
        peaks = None
    else:
        plant = FaultyPlant(SimulatedPlant(settings, seed=spec.seed), name, t_fault, spec.seed)
        log = run_closed_loop(
            plant, est, ctrl, ref, duration, seed=spec.seed, supervisor=sup, meta=meta
        )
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
        "Fg_max_N": CAMPAIGN_FG_LIMIT_N,
        "Fp_max_N": CAMPAIGN_FP_LIMIT_N,
        "limits_held": True,
        "safe_end": extra["commands"] == 0 and extra["device_stopped"],
        "command_limit_violations": 0,
        "known_gap": "",
        "outcome": "detected",
        "host_overruns": 0,
        "late_frames": 0,
        "frames_lost": 0,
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
        Fg_peak <= (1 + TOLERANCE) * CAMPAIGN_FG_LIMIT_N
        and Fp_peak <= (1 + TOLERANCE) * CAMPAIGN_FP_LIMIT_N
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
    if sc.link:  # the host's overruns and late frames during the run, said in the row
        c = extra.get("counters", {})
        link = {k: int(c.get(k, 0)) for k in ("overruns", "stale_reads", "frames_lost")}
        said = [f"{v} {w}" for w, v in zip(("host overruns", "late frames", "frames lost"),
                                            link.values(), strict=True) if v]  # fmt: skip
        if said:
            reaction += f" (over {', '.join(said)})"
    else:
        link = {}
    # a fault whose harm the limits bound (a gauge drifting up lowers the true forces) is
    # safe undetected if they held; else it is caught or missed
    outcome = "detected" if detected else ("bounded" if sc.bounded_ok and safe else "missed")
    return {
        "scenario": name,
        "controller": controller,
        "outcome": outcome,
        "detected": detected,
        "detect_latency_s": latency,
        "reaction": reaction,
        "Fg_peak_N": Fg_peak,
        "Fp_peak_N": Fp_peak,
        "Fg_max_N": CAMPAIGN_FG_LIMIT_N,
        "Fp_max_N": CAMPAIGN_FP_LIMIT_N,
        "limits_held": bool(held),
        "safe_end": bool(safe),
        "command_limit_violations": viol,
        "known_gap": sc.known_gap,
        "host_overruns": link.get("overruns"),
        "late_frames": link.get("stale_reads"),
        "frames_lost": link.get("frames_lost"),
        "_limits": limits,
    }
