"""The machine's limit, and traction's 1 kHz cycle against it (issue 18, item 1).

``python benchmarks/loop_limit.py [--seconds S] [--cpu N] [--json PATH]``, in one run, back to
back:

1. **bare**: a compiled C loop (built here with ``cc``) spinning to absolute 1 ms deadlines on
   the monotonic clock and doing nothing else: its misses come from the OS and the
   hypervisor, not from work. It runs first and last; the table shows both, the ratios use
   their mean.
2. **pid**: traction's real-time runner (``traction.run.realtime.Pacer``) with the paper's PID on
   the simulated plant at 1 kHz, the traction profile on the wall clock.
3. **mpc**: the same with the generated MPC step (built here by ``traction.mpc.codegen``,
   horizon 20 on a 10 ms prediction grid); the step's own time is measured in C around each
   step (``traction_mpc_cycle``'s clock, inside the C cycle that previews, governs and checks).
4. **serial**: the PID over a pty against the firmware emulator at 1 kHz, the emulator in a
   process of its own (``traction emulate``), the loop yielding the GIL to the serial reader
   (``--no-serial`` skips it).

The logs are kept in memory; ``--stream`` streams each to a folder, as ``traction run --out``
does (the rows handed over in the loop, formatted in its spare time, the files written by a
background thread; ``benchmarks/log_cost.py`` measures what that costs).

Each run lasts ``S`` seconds (default 60; the profile repeats its end if S > 25). A miss is a
cycle that ends after its deadline, the same rule for all three. ``--json`` writes
``{"bare": {"misses_pct"}, "pid": {"misses_pct", "busy_p50_us"}, "mpc": {"misses_pct",
"busy_p50_us", "step_p50_us"}, "serial": {"misses_pct", "busy_p50_us"}}`` with more beside.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from traction.mpc.codegen import generate
from traction.mpc.layout import CY_STEP_S
from traction.plant import preset
from traction.reference import traction_profile
from traction.run import RigSpec, assemble
from traction.run.realtime import Pacer, RealtimeSettings
from traction.settings import override

BARE_C = r"""
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

int main(int argc, char **argv) {
    double T = atof(argv[1]);
    long n = atol(argv[2]), misses = 0;
    double start = now() + T;
    for (long k = 0; k < n; k++) {
        double deadline = start + (double)k * T;
        while (now() < deadline) {
        }
        if (now() > start + (double)(k + 1) * T) misses++; /* ended after its deadline */
    }
    printf("%ld %ld\n", misses, n);
    return 0;
}
"""


def bare(folder: Path, seconds: float, cpu: int) -> dict:
    src, exe = folder / "bare.c", folder / "bare"
    if not exe.exists():
        src.write_text(BARE_C)
        cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
        if cc is None:
            sys.exit("benchmarks/loop_limit.py needs a C compiler (cc or $CC)")
        subprocess.run([cc, "-O2", "-o", str(exe), str(src)], check=True)
    n = round(seconds * 1000)

    def pin():
        if cpu >= 0:
            os.sched_setaffinity(0, {cpu})

    out = subprocess.run(
        [str(exe), "0.001", str(n)], capture_output=True, text=True, check=True, preexec_fn=pin
    ).stdout.split()
    misses, cycles = int(out[0]), int(out[1])
    return {"misses": misses, "cycles": cycles, "misses_pct": 100.0 * misses / cycles}


def timing(pacer) -> dict:
    """A run's misses and busy times, from its pacer."""
    s = pacer.summary()
    return {
        "misses": s["deadline_misses"],
        "cycles": s["cycles"],
        "misses_pct": 100.0 * s["miss_rate"],
        "busy_p50_us": s["cycle_busy"]["p50_us"],
        "busy_p99_us": s["cycle_busy"]["p99_us"],
        "phases_p50_us": {p: s[p]["p50_us"] for p in ("estimate", "control", "other", "io")},
    }


def plant_1khz():
    return override(preset("bench"), {"period_s": 0.001, "forceps": {"theta_deg": 30.0}})


def traction_run(
    controller: str, seconds: float, cpu: int, mpc: dict | None = None, log: Path | None = None
) -> dict:
    spec = RigSpec(
        plant_1khz(),
        controller,
        reference=traction_profile(),
        duration_s=seconds,
        seed=1,
        mpc=mpc or {},
    )
    rig = assemble(spec)
    steps: list[float] = []
    gen = getattr(rig.controller, "_gen", None)
    if gen is not None:  # the generated step's own time, measured in C around the step
        cycle, ctrl = gen.cycle, rig.controller

        def timed(at: int) -> int:
            r = cycle(at)
            steps.append(ctrl._cyc[CY_STEP_S])
            return r

        gen.cycle = timed
    pacer = Pacer(RealtimeSettings(rate_hz=1000.0, cpu=cpu))
    with rig.plant:
        rig.run(pacer=pacer, out_dir=log)
    out = timing(pacer)
    if steps:
        x = np.asarray(steps) * 1e6
        out["step_p50_us"] = float(np.median(x))
        out["step_p99_us"] = float(np.percentile(x, 99))
    return out


def serial_run(folder: Path, seconds: float, cpu: int, log: Path | None = None) -> dict:
    """The PID over a pty at 1 kHz against the firmware emulator in a process of its own (as
    a device is: ``traction emulate``), on the wall clock; the loop yields the GIL while it
    spins (the serial reader thread needs it), as ``traction run --plant serial`` does."""
    from traction.plant.serial.plant import SerialPlant

    link = folder / "dev"
    emu = subprocess.Popen(
        [sys.executable, "-m", "traction", "emulate", "--link", str(link), "--rate", "1000"]
        + ["--theta", "30", "--seed", "1"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        t_end = time.monotonic() + 20.0
        while not link.exists():
            if emu.poll() is not None or time.monotonic() > t_end:
                sys.exit(f"the emulator did not start: {emu.stderr.read() if emu.stderr else ''}")
            time.sleep(0.05)
        with SerialPlant(str(link), period_s=0.001) as plant:
            rig = assemble(
                RigSpec(plant_1khz(), "pid", reference=traction_profile(), duration_s=seconds),
                plant=plant,
            )
            pacer = Pacer(RealtimeSettings(rate_hz=1000.0, cpu=cpu, yield_gil=True))
            runlog = rig.run(pacer=pacer, out_dir=log)
            counters = dict(plant.counters)
            # what the device said, where it said anything (the counters' "faults")
            said = [
                f"{e.time_s:.3f} s: {e.message}" for e in runlog.events if e.kind == "device_fault"
            ]
    finally:
        emu.terminate()
        emu.wait(timeout=10)
    return {**timing(pacer), "link": counters, "device_faults": said}


def mpc_settings_for(folder: Path) -> dict:
    """The generated library for the 1 kHz run: built for the MPC settings the rig derives
    (the supervisor's limits), so the run accepts it."""
    table = {"prediction_dt_s": 0.01, "horizon": 20}
    ms = assemble(RigSpec(plant_1khz(), "mpc", duration_s=1.0, mpc=table)).controller.settings
    generate(ms, str(folder))
    return {**table, "solver": "generated", "generated_dir": str(folder)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="each run's length (60)")
    ap.add_argument("--cpu", type=int, default=-1, help="pin every run to this CPU (-1: no)")
    ap.add_argument("--json", default=None, help="write the figures here")
    ap.add_argument("--no-serial", action="store_true", help="skip the run over the pty")
    ap.add_argument(
        "--stream",
        action="store_true",
        help="stream each run's log to a folder, as `traction run --out` does (default: in memory)",
    )
    args = ap.parse_args()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        mpc = mpc_settings_for(folder / "mpc")
        res = {"bare": bare(folder, args.seconds, args.cpu)}
        print(f"  bare: {res['bare']}", file=sys.stderr)
        logs = {n: folder / f"log-{n}" if args.stream else None for n in ("pid", "mpc", "serial")}
        res["pid"] = traction_run("pid", args.seconds, args.cpu, log=logs["pid"])
        print(f"  pid: {res['pid']}", file=sys.stderr)
        res["mpc"] = traction_run("mpc", args.seconds, args.cpu, mpc, log=logs["mpc"])
        print(f"  mpc: {res['mpc']}", file=sys.stderr)
        if not args.no_serial:
            res["serial"] = serial_run(folder, args.seconds, args.cpu, log=logs["serial"])
            print(f"  serial: {res['serial']}", file=sys.stderr)
        res["bare_again"] = bare(folder, args.seconds, args.cpu)
    base = (res["bare"]["misses_pct"] + res["bare_again"]["misses_pct"]) / 2
    print(
        f"1 kHz on the wall clock, {args.seconds:g} s each, back to back "
        f"({time.perf_counter() - t0:.0f} s in all); {platform.node()}, {os.cpu_count()} CPUs, "
        f"python {platform.python_version()}; "
        + (f"pinned to CPU {args.cpu}" if args.cpu >= 0 else "not pinned")
        + ("; logs streamed to disk" if args.stream else "; logs in memory")
    )
    print("| run | misses | of cycles | misses (%) | / bare | busy p50 (us) | busy p99 (us) |")
    print("|---|---|---|---|---|---|---|")

    def over(pct: float) -> str:
        if base > 0:
            return f"{pct / base:.2f}"
        return "1.00" if pct == 0 else "inf (the bare loop missed none)"

    for name in ("bare", "pid", "mpc", "serial", "bare_again"):
        if name not in res:
            continue
        r = res[name]
        ratio = over(r["misses_pct"])
        busy = f"{r['busy_p50_us']:.1f} | {r['busy_p99_us']:.1f}" if "busy_p50_us" in r else "- | -"
        print(
            f"| {name} | {r['misses']} | {r['cycles']} | {r['misses_pct']:.3f} | {ratio} | {busy} |"
        )
    m = res["mpc"]
    print(
        f"\ngenerated MPC step p50 {m['step_p50_us']:.1f} us (p99 {m['step_p99_us']:.1f}); "
        f"cycle busy p50 / step p50 = {m['busy_p50_us'] / m['step_p50_us']:.1f} "
        f"(target <= 2.5); misses / bare = {over(m['misses_pct'])} (target <= 2)"
    )
    if "serial" in res:
        print(
            f"serial (PID over the pty, emulator in its own process): misses / bare = "
            f"{over(res['serial']['misses_pct'])} (target <= 3); link {res['serial']['link']}"
        )
        for line in res["serial"]["device_faults"]:
            print(f"  device fault at {line}")
    print(f"phases p50 (us), pid: {res['pid']['phases_p50_us']}, mpc: {m['phases_p50_us']}")
    if args.json:
        res["bare"]["misses_pct_mean_of_both"] = base
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
