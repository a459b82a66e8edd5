"""The calibration's coverage: over drawn instruments, how often each identified value lies
within its stated uncertainty (a 95 % half-width) of the truth (``plant.draws``).

Draw ``i`` is the bench instrument of seed ``base + i`` at theta 10, 30, 50 deg in turn (the
robustness study's draws), calibrated on the rig as ``traction calibrate`` does. Per value:
the share of draws with |error| <= uncertainty (the issue-31 target: at least 95 %), the mean
of error / uncertainty (a bias shows as a mean far from 0) and the largest |error| /
uncertainty.

    python benchmarks/calibration_coverage.py           # 21 draws, ~5 min on 2 cores, then cached
    python benchmarks/calibration_coverage.py --json docs/figures/calibration_coverage.json
    python docs/figures.py                              # the table in docs/calibration.md

The JSON record is what docs/calibration.md's table is rendered from (``docs/figures.py``,
checked by a test), so the figures there are this command's. Not a test: it takes minutes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

THETAS = (10.0, 30.0, 50.0)


def one(seed: int) -> dict:
    from traction.calibration import for_simulated, rig_settings
    from traction.calibration.truth import truth_of
    from traction.plant.sim.settings import preset
    from traction.plant.sim.simulated import SimulatedPlant

    th = THETAS[(seed - 1) % len(THETAS)]
    s = preset("bench")
    s = dataclasses.replace(s, forceps=s.forceps.with_(theta_deg=th))
    t0 = time.perf_counter()
    # as a run with the transmission estimator gets it (and kept in the cache for those runs)
    cal = for_simulated(s, seed)
    plant = SimulatedPlant(rig_settings(s), seed=seed)
    plant.reset(seed)
    truth = truth_of(plant)
    p = cal.params
    z = {n: (p.values[n] - truth[n]) / p.uncertainty[n] for n in p.identified}
    return {
        "seed": seed,
        "theta_deg": th,
        "z": z,
        "plant_time_s": cal.plant_time_s,
        "wall_s": time.perf_counter() - t0,
        "gauge_residual_N": cal.residual_rms["gauge_N"],
    }


def table(runs: list[dict]) -> str:
    names = list(runs[0]["z"])
    rows = [
        f"{len(runs)} drawn instruments (bench, seeds {runs[0]['seed']}-{runs[-1]['seed']}, "
        f"theta 10/30/50), plant time {max(r['plant_time_s'] for r in runs):.1f} s at most:",
        "",
        "| value | within its uncertainty | mean error / uncertainty "
        "| largest \\|error\\| / unc. |",
        "|---|---|---|---|",
    ]
    for n in names:
        z = np.array([r["z"][n] for r in runs])
        cover = 100.0 * float(np.mean(np.abs(z) <= 1.0))
        flag = "" if cover >= 95.0 else " (short of 95 %)"
        rows.append(f"| {n} | {cover:.0f} %{flag} | {z.mean():+.2f} | {np.abs(z).max():.2f} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--draws", type=int, default=21)
    ap.add_argument("--base-seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.draws < 1:
        ap.error("--draws must be at least 1")
    seeds = list(range(args.base_seed, args.base_seed + args.draws))
    runs = []
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        for i, r in enumerate(pool.map(one, seeds), start=1):
            runs.append(r)
            msg = f"  draw {i}/{len(seeds)}: seed {r['seed']}, {r['wall_s']:.1f} s"
            print(msg, file=sys.stderr)
    text = table(runs)
    print(text)
    if args.json:
        Path(args.json).write_text(json.dumps(runs, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
