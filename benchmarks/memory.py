"""Recorder memory on a long real-time run: RSS over a 1 kHz simulated run on the wall clock.

The closed loop (PID, bench plant at 1 ms) runs on absolute deadlines (the real-time pacer,
as ``traction run --realtime``) and streams its log to a temporary folder, as a hardware run
does. RSS (``/proc/self/statm``) is sampled once a simulated second; the slope is a least
squares line through the samples after a warm-up (the first 10 %, at least 5 s), in MB per
minute. Target: below 1 MB/min (the recorder once kept every row: about 960 B per row,
57 MB/min at 1 kHz).

    python benchmarks/memory.py                 # 10 minutes
    python benchmarks/memory.py --seconds 180 --json mem.json

Not a test: it takes minutes and measures the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from traction.plant import SimulatedPlant, preset
from traction.run import RigSpec, assemble
from traction.run.realtime import Pacer, RealtimeSettings
from traction.settings import override

PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * PAGE / 1e6


def slope_mb_per_min(t_s: np.ndarray, rss: np.ndarray, warmup_s: float) -> float:
    keep = t_s >= warmup_s
    if keep.sum() < 3:
        return float("nan")
    a, _ = np.polyfit(t_s[keep] / 60.0, rss[keep], 1)
    return float(a)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0, help="run length, s (default 600)")
    ap.add_argument("--rate", type=float, default=1000.0, help="loop rate, Hz (default 1000)")
    ap.add_argument("--spin-us", type=float, default=200.0, help="spin before each deadline")
    ap.add_argument("--json", default=None, help="also write the figures and samples here")
    ap.add_argument("--out", default=None, help="the log folder (default: a temporary one)")
    args = ap.parse_args(argv)

    if not args.seconds >= 10.0:
        ap.error(f"--seconds {args.seconds}: at least 10 (the slope is fitted after a warm-up)")
    period = 1.0 / args.rate
    s = override(preset("bench"), {"period_s": period})
    plant = SimulatedPlant(s, seed=1)
    pacer = Pacer(RealtimeSettings(rate_hz=args.rate, spin_s=args.spin_us * 1e-6))
    samples: list[tuple[float, float, float]] = []  # (wall s, simulated s, RSS MB)
    t0 = time.perf_counter()

    def progress(frac: float) -> None:
        samples.append((time.perf_counter() - t0, frac * args.seconds, rss_mb()))

    with tempfile.TemporaryDirectory(prefix="traction-mem-") as tmp:
        out = Path(args.out or tmp)
        rss0 = rss_mb()
        spec = RigSpec(plant=s, controller="pid", duration_s=args.seconds, seed=1)
        log = assemble(spec, plant=plant).run(out_dir=out, progress=progress, pacer=pacer)
        rss_end = rss_mb()
        rows = len(log)
        del log
    timing = pacer.summary()
    t = np.array([x[1] for x in samples])
    rss = np.array([x[2] for x in samples])
    warmup = max(5.0, 0.1 * args.seconds)
    slope = slope_mb_per_min(t, rss, warmup)
    result = {
        "seconds": args.seconds,
        "rate_hz": args.rate,
        "rows": rows,
        "rss_start_MB": rss0,
        "rss_after_warmup_MB": float(rss[t >= warmup][0]) if (t >= warmup).any() else None,
        "rss_last_sample_MB": float(rss[-1]) if len(rss) else None,
        "rss_after_finish_MB": rss_end,
        "rss_slope_MB_per_min": slope,
        "target_MB_per_min": 1.0,
        "deadline_misses": timing["deadline_misses"],
        "cycles": timing["cycles"],
        "python": platform.python_version(),
        "samples": [{"wall_s": a, "t_s": b, "rss_MB": c} for a, b, c in samples],
    }
    print(
        f"memory: {rows} rows at {args.rate:g} Hz on the wall clock ({args.seconds:g} s), "
        f"log streamed to disk"
    )
    print(
        f"  RSS {result['rss_after_warmup_MB']:.1f} MB after {warmup:g} s warm-up -> "
        f"{result['rss_last_sample_MB']:.1f} MB at the end of the loop; "
        f"{rss_end:.1f} MB after finish (the returned log, read back from disk)"
    )
    verdict = "ok" if slope < 1.0 else "ABOVE TARGET"
    print(f"  RSS slope: {slope:.3f} MB/min (target < 1 MB/min): {verdict}")
    print(f"  deadline misses: {timing['deadline_misses']} of {timing['cycles']}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
        print(f"  -> {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
