"""How fast simulated runs go (issue 18, item 3), every figure a ratio measured in this run.

``python benchmarks/sim_speed.py [--repeats R] [--json PATH]``

1. **closed loop alone**: the 25 s traction profile on the bench (10 ms period, the plant's
   1 ms internal step), no start-up and no figure, for the PID and the MPC, with the plant's
   Python engine (the reference) and its compiled one, and the MPC's osqp and generated
   solvers; each case R times, interleaved (the machine's speed drifts), the median kept.
   Printed: times faster than real time, and the speed-ups.
2. **start-up**: ``traction --help``, and ``traction simulate`` of one period with and
   without its figure, as subprocesses (median of R).

Targets (issue 18): the MPC >= 15x real time and the PID >= 60x, closed loop alone.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from traction.run import RigSpec, assemble

CASES = (
    ("pid", "python", None),
    ("pid", "compiled", None),
    ("mpc", "python", "osqp"),
    ("mpc", "compiled", "osqp"),
    ("mpc", "compiled", "generated"),
)


def closed_loop(controller: str, engine: str, solver: str | None) -> float:
    """Wall seconds of one closed loop (assembly excluded)."""
    os.environ["TRACTION_PLANT_ENGINE"] = engine
    mpc = {"solver": "generated" if solver == "generated" else "osqp"} if solver else {}
    rig = assemble(RigSpec("bench", controller, seed=1, mpc=mpc))
    assert rig.plant.engine == engine, (rig.plant.engine, engine)
    t0 = time.perf_counter()
    rig.run()
    return time.perf_counter() - t0


def startup(args: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "traction", *args], check=True, capture_output=True)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3, help="runs per case (3)")
    ap.add_argument("--json", default=None, help="write the figures here")
    args = ap.parse_args()
    t_all = time.perf_counter()
    for c, e, s in CASES:  # warm: builds the libraries, loads the modules
        closed_loop(c, e, s)
    times: dict[str, list[float]] = {f"{c}/{e}/{s or '-'}": [] for c, e, s in CASES}
    for r in range(args.repeats):
        for c, e, s in CASES:
            times[f"{c}/{e}/{s or '-'}"].append(closed_loop(c, e, s))
        print(f"  round {r + 1}/{args.repeats} done", file=sys.stderr)
    duration = assemble(RigSpec("bench", "pid")).duration_s
    med = {k: statistics.median(v) for k, v in times.items()}
    with tempfile.TemporaryDirectory() as tmp:
        out = str(Path(tmp) / "run")
        one = ["simulate", "--out", out, "--duration", "0.01"]
        starts: dict[str, list[float]] = {"help": [], "simulate": [], "simulate --no-figure": []}
        for _ in range(args.repeats):
            starts["help"].append(startup(["--help"]))
            starts["simulate"].append(startup(one))
            starts["simulate --no-figure"].append(startup([*one, "--no-figure"]))
    smed = {k: statistics.median(v) for k, v in starts.items()}
    print(
        f"closed loop alone, {duration:g} s traction profile, bench, 10 ms period; median of "
        f"{args.repeats}, interleaved; {platform.node()}, {os.cpu_count()} CPUs, python "
        f"{platform.python_version()} ({time.perf_counter() - t_all:.0f} s in all)"
    )
    print("| controller | plant engine | MPC solver | wall (s) | x real time |")
    print("|---|---|---|---|---|")
    for c, e, s in CASES:
        k = f"{c}/{e}/{s or '-'}"
        print(f"| {c} | {e} | {s or '-'} | {med[k]:.3f} | {duration / med[k]:.1f} |")
    pid_x = duration / med["pid/compiled/-"]
    mpc_x = duration / med["mpc/compiled/generated"]
    print(
        f"\nPID {pid_x:.1f}x real time (target >= 60; "
        f"{med['pid/python/-'] / med['pid/compiled/-']:.1f}x the Python plant's); "
        f"MPC {mpc_x:.1f}x (target >= 15; "
        f"{med['mpc/python/osqp'] / med['mpc/compiled/generated']:.1f}x the Python plant "
        "with osqp)"
    )
    print(
        "start-up (s, median): "
        + ", ".join(f"traction {k}: {v:.2f}" for k, v in smed.items())
        + f"; the figure costs {smed['simulate'] - smed['simulate --no-figure']:.2f} s"
    )
    if args.json:
        res = {
            "closed_loop_s": med,
            "x_real_time": {k: duration / v for k, v in med.items()},
            "startup_s": smed,
            "targets": {"pid_x": pid_x, "mpc_x": mpc_x},
        }
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
