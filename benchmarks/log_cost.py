"""What streaming the run log costs the 1 kHz cycle (issue 18; issue 28 decided the rows'
formatting on it): the generated MPC on the simulated plant on the wall clock, its log kept
in memory, and streamed to disk (the rows formatted in Python in the loop's spare time between
cycles, what is left on the writer's thread: ``traction.runlog.writer.TextRowFile``).

``python benchmarks/log_cost.py [--seconds S] [--rounds R] [--dir FOLDER] [--cpu N]
[--json PATH]``: the kinds interleaved (memory; streamed, written out every 50 ms in the
spare time, issue 32; streamed_1s, written out by the writer threads every second, as before)
for R rounds (default 4) of S seconds each (default 15), so a change in the machine's speed
falls on all;
it prints each run, then the medians over the rounds and each streamed run's busy p50 less
its round's in-memory run's (this machine's speed changes 2-3x from one minute to the next).

The record of issue 28's decision, ``docs/figures/log_cost.json``, was made by this script at
commit 416c9a5, with two more kinds since removed: the rows formatted in C (the formatter the
decision retired) and in Python in the loop's thread.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from loop_limit import mpc_settings_for, traction_run  # noqa: E402

#: memory; streamed (written out every Recorder.SPILL_S in the spare time, the default);
#: streamed_1s (written out by the writer threads alone, every second, as before issue 32)
from traction.runlog.recorder import Recorder  # noqa: E402

SPILL_S = Recorder.SPILL_S
KINDS = ("memory", "streamed", "streamed_1s")


def format_cost(folder: Path, n: int = 2000) -> dict:
    """What formatting a row costs, one at a time as the spare time does, on a run's own
    rows (the median of 5 passes)."""
    from traction.runlog.folder import COLUMNS, INT_COLUMNS, RunLog
    from traction.runlog.recorder import _line

    log = RunLog.load(folder)
    ints = {*INT_COLUMNS, "seq", "cam_frame_id", "flags"}
    cols = [log[c] for c in COLUMNS]
    rows = [
        [int(col[k]) if c in ints else float(col[k]) for c, col in zip(COLUMNS, cols, strict=True)]
        for k in range(min(n, len(log["t_s"])))
    ]
    times = []
    for _ in range(5):
        t = time.perf_counter()
        for r in rows:
            _line(r)
        times.append((time.perf_counter() - t) / len(rows) * 1e6)
    return {"rows": len(rows), "python_us": float(np.median(times))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=15.0, help="each run's length (15)")
    ap.add_argument("--rounds", type=int, default=4, help="rounds of the three kinds (4)")
    ap.add_argument("--cpu", type=int, default=-1, help="pin the loop to this CPU (-1: no)")
    ap.add_argument("--json", default=None, help="write the figures here")
    ap.add_argument(
        "--dir", default=None, help="stream the logs under this folder (default: the system's temp)"
    )
    args = ap.parse_args()
    if not (math.isfinite(args.seconds) and args.seconds > 0) or args.rounds < 1:
        ap.error("--seconds must be a number > 0 and --rounds >= 1")
    if args.dir is not None and not Path(args.dir).is_dir():
        ap.error(f"--dir {args.dir}: no such folder")
    if args.json is not None and not Path(args.json).resolve().parent.is_dir():
        ap.error(f"--json {args.json}: its folder does not exist")
    if args.cpu >= 0 and args.cpu not in os.sched_getaffinity(0):
        ap.error(
            f"--cpu {args.cpu}: this process may run on CPUs {sorted(os.sched_getaffinity(0))}"
        )
    t0 = time.perf_counter()
    runs: dict[str, list[dict]] = {k: [] for k in KINDS}
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        folder = Path(tmp)
        mpc = mpc_settings_for(folder / "mpc")
        for r in range(args.rounds):
            for kind in KINDS:
                log = None if kind == "memory" else folder / f"log-{kind}-{r}"
                Recorder.SPILL_S = math.inf if kind == "streamed_1s" else SPILL_S
                res = traction_run("mpc", args.seconds, args.cpu, mpc, log=log)
                runs[kind].append(res)
                print(
                    f"{kind:16s}: busy p50 {res['busy_p50_us']:6.1f} us, p99 "
                    f"{res['busy_p99_us']:6.1f}; supervisor+log p50 "
                    f"{res['phases_p50_us']['other']:5.1f} us; step p50 "
                    f"{res['step_p50_us']:4.1f} us; misses {res['misses']}",
                    flush=True,
                )
        per_row = format_cost(folder / "log-streamed-0")
    print(
        f"\nthe generated MPC at 1 kHz, {args.rounds} rounds of {args.seconds:g} s, interleaved "
        f"({time.perf_counter() - t0:.0f} s in all); {platform.node()}, {os.cpu_count()} CPUs, "
        f"python {platform.python_version()}; logs under {args.dir or tempfile.gettempdir()}; "
        + (f"the loop pinned to CPU {args.cpu}" if args.cpu >= 0 else "not pinned")
    )
    print(
        "| log | busy p50 (us) | busy p99 (us) | supervisor+log p50 (us) | misses | "
        "cost: busy p50 - the round's in-memory run (us) |"
    )
    print("|---|---|---|---|---|---|")
    mem = [r["busy_p50_us"] for r in runs["memory"]]
    summary = {}
    for k in KINDS:
        v = runs[k]
        paired = [r["busy_p50_us"] - m for r, m in zip(v, mem, strict=True)]
        summary[k] = {
            "busy_p50_us": float(np.median([r["busy_p50_us"] for r in v])),
            "busy_p99_us": float(np.median([r["busy_p99_us"] for r in v])),
            "other_p50_us": float(np.median([r["phases_p50_us"]["other"] for r in v])),
            "misses": int(sum(r["misses"] for r in v)),
            "cost_us": float(np.median(paired)),
            "cost_each_us": paired,
        }
        m = summary[k]
        cost = (
            "-"
            if k == "memory"
            else (f"{m['cost_us']:+.1f} (rounds: " + ", ".join(f"{x:+.0f}" for x in paired) + ")")
        )
        print(
            f"| {k} | {m['busy_p50_us']:.1f} | {m['busy_p99_us']:.1f} | {m['other_p50_us']:.1f} "
            f"| {m['misses']} | {cost} |"
        )
    print("(medians over the rounds; misses summed)")
    print(
        f"formatting a row, one at a time as the spare time does, on {per_row['rows']} rows "
        f"of a streamed run's log: {per_row['python_us']:.1f} us"
    )
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {
                    "command": "python benchmarks/log_cost.py " + " ".join(sys.argv[1:]),
                    "date": time.strftime("%Y-%m-%d"),
                    "machine": f"{platform.node()}, {os.cpu_count()} CPUs",
                    "rounds": args.rounds,
                    "seconds": args.seconds,
                    "cpu": args.cpu,
                    "runs": runs,
                    "summary": summary,
                    "format_per_row": per_row,
                },
                indent=2,
            )
            + "\n"
        )
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
