"""End-to-end over a pty, and the fault runs: prints the figures the serial issue asks for.

``python benchmarks/serial_e2e.py``: the PID on the traction profile on the direct simulated
plant, over the pty in lockstep, and over the pty on the wall clock against the emulator at
1 kHz (same seed), pulling-phase tracking errors side by side; then one run per injected fault
(watchdog, 1 % corrupted bytes, a 0.2 s stall, a disconnect) with its outcome.
"""

from __future__ import annotations

import time

import numpy as np

from traction.metrics import run_metrics
from traction.plant import Command, Flags, SimulatedPlant, preset
from traction.plant.emulator import Emulator, EmulatorFaults, PtyTransport
from traction.plant.serial.plant import SerialPlant
from traction.run import RigSpec, assemble
from traction.run.loop import LoopError


def pid_run(plant, duration=None):
    """The PID on the traction profile, assembled for ``plant`` (a device: its HELLO's
    limits) by the composition root."""
    return assemble(RigSpec(plant="bench", duration_s=duration, seed=1), plant=plant).run()


def device(lockstep=None, faults=None):
    tr = PtyTransport()
    return Emulator(tr, preset("bench"), lockstep_s=lockstep, faults=faults).start(), tr.path


def main() -> None:
    rows = []
    t0 = time.perf_counter()
    rows.append(("direct simulated plant", pid_run(SimulatedPlant("bench", seed=1)), {}))
    for name, lock in (("pty, lockstep", 0.01), ("pty, wall clock, 1 kHz device", None)):
        emu, path = device(lock)
        with SerialPlant(path, lockstep=lock is not None) as plant:
            log = pid_run(plant)
            rows.append((name, log, dict(plant.counters)))
        emu.stop()
    print(
        f"PID, traction profile, theta 30 deg, seed 1, pulling phase (8-25 s); "
        f"{time.perf_counter() - t0:.0f} s"
    )
    print(
        "| plant | F_g RMS (N) | F_g max (N) | F_p RMS (N) | F_p max (N) | vs direct F_p RMS |"
        " link counters |"
    )
    print("|---|---|---|---|---|---|---|")
    ref = run_metrics(rows[0][1].columns, 8.0, None)["Fp"]["tracking"]["rms"]
    for name, log, counters in rows:
        m = run_metrics(log.columns, 8.0, None)
        g, p = m["Fg"]["tracking"], m["Fp"]["tracking"]
        print(
            f"| {name} | {g['rms']:.4f} | {g['max']:.4f} | {p['rms']:.4f} | {p['max']:.4f} "
            f"| {p['rms'] / ref:.3f} | {counters or '-'} |"
        )

    print("\nfault runs (wall clock, emulator at 1 kHz):")
    emu, path = device()
    with SerialPlant(path, watchdog_ms=50) as plant:
        plant.reset(1)
        for _ in range(10):
            plant.write(Command(2.0, 0.5))
            plant.read()
        t_silent = plant.latest().time_s
        time.sleep(0.3)
        m = plant.latest()
        trip = [e for e in plant.pop_events() if e.kind == "device_fault"]
        print(
            f"- watchdog 50 ms, host silent from device time {t_silent:.3f} s: drivers at "
            f"u = ({m.u1_applied_mm_s}, {m.u2_applied_mm_s}) mm/s, watchdog flag "
            f"{bool(m.flags & Flags.WATCHDOG_TRIPPED)}, {len(trip)} fault message(s): "
            f"{trip[0].message if trip else '-'}; trips counted by the device: "
            f"{emu.stats['watchdog_trips']}"
        )
    emu.stop()
    for label, faults, dur in (
        ("1 % of bytes corrupted", EmulatorFaults(corrupt_rate=0.01), 5.0),
        ("stall 0.2 s at 0.3 s", EmulatorFaults(stall_at_s=0.3, stall_for_s=0.2), 2.0),
        ("disconnect at 0.5 s", EmulatorFaults(disconnect_at_s=0.5), 5.0),
    ):
        emu, path = device(faults=faults)
        with SerialPlant(path) as plant:
            try:
                log = pid_run(plant, duration=dur)
                flags = log["flags"].astype(int)
                outcome = (
                    f"completed {len(log)} periods; decoder errors "
                    f"{ {k: v for k, v in plant.decoder.errors.items() if v} }, "
                    f"sequence gaps {plant.counters['seq_gaps']} "
                    f"({plant.counters['frames_lost']} frames lost), "
                    f"{int(np.sum(flags & Flags.SEQ_GAP > 0))} rows flagged SEQ_GAP, "
                    f"{plant.counters['stale_reads']} rows flagged STALE"
                )
            except LoopError as exc:
                outcome = (
                    f"stopped at t = {exc.runlog['t_s'][-1]:.2f} s with "
                    f"{type(exc.__cause__).__name__}: {exc.__cause__}"
                )
        emu.stop()
        print(f"- {label}: {outcome}")


if __name__ == "__main__":
    main()
