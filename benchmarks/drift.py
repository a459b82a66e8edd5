"""The drift monitor's record: its margins on nominal runs and its campaign (issue 32).

    python benchmarks/drift.py --json docs/figures/drift.json

1. **Margins.** Nominal runs (no fault) of the traction profile on the bench, chicken and beef
   for four pairs and six seeds, and Algorithm 1's resections on chicken and beef for three
   strategies and three seeds: the largest value each check of
   :mod:`traction.supervisor.drift` saw, against its threshold, and every ``gauge_drift``
   raised (a false alarm).
2. **The campaign.** The fault campaign's gauge-drift scenarios (six rates from four onsets)
   at full length for ``pid+paper``, ``pid+transmission`` and ``mpc+transmission``: each row's
   outcome (detected, bounded: undetected with the true forces within 2 % of the limits, or
   missed), latency and peaks.

Prints both; ``--json`` writes the record ``docs/figures.py`` renders in docs/safety.md.
"""

from __future__ import annotations

import argparse
import datetime
import json
import subprocess
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

PAIRS = ("pid+paper", "pid+transmission", "mpc+transmission", "mpc")
CAMPAIGN_PAIRS = ("pid+paper", "pid+transmission", "mpc+transmission")
CHECKS = {  # the statistic -> the setting it is held against
    "creep_on_N": "drift_creep_N",
    "creep_back_N": "drift_creep_back_N",
    "creep_mm": "drift_creep_mm",
    "ramp_soften": "drift_soften",  # the secant's fall in a ramp, two segments on end
}


def _nominal(job):
    from traction.reference import traction_profile
    from traction.run import RigSpec, assemble

    kind, plant, name, seed = job
    if kind == "profile":
        spec = RigSpec(plant, name, reference=traction_profile(), duration_s=25.0, seed=seed)
    else:
        spec = RigSpec(plant=plant, resection=name, seed=seed)
    rig = assemble(spec)
    with rig.plant:
        log = rig.run()
    alarms = [f"{e.time_s:.2f} s: {e.message}" for e in log.events if e.kind == "gauge_drift"]
    return {
        "run": f"{kind} {plant} {name} seed {seed}",
        "peaks": dict(rig.supervisor.drift.peaks),
        "alarms": alarms,
    }


def margins(workers: int) -> dict:
    from traction.supervisor import SupervisorSettings

    jobs = [
        ("profile", p, c, s) for p in ("bench", "chicken", "beef") for c in PAIRS for s in range(6)
    ]
    jobs += [
        ("resection", p, r, s)
        for p in ("chicken", "beef")
        for r in ("pid-decoupled", "mpc", "pid-locked")
        for s in range(3)
    ]
    with ProcessPoolExecutor(workers) as pool:
        runs = list(pool.map(_nominal, jobs))
    s = SupervisorSettings()
    out = {}
    for stat, setting in CHECKS.items():
        worst = max(runs, key=lambda r: r["peaks"][stat])
        out[stat] = {
            "nominal_max": worst["peaks"][stat],
            "where": worst["run"],
            "threshold": getattr(s, setting),
            "setting": setting,
        }
    alarms = [f"{r['run']}: {a}" for r in runs for a in r["alarms"]]
    return {"runs": len(runs), "checks": out, "false_alarms": alarms}


def campaign(workers: int) -> dict:
    from traction.studies import run_study
    from traction.studies.faults import SCENARIOS

    names = [n for n in SCENARIOS if n.startswith("gauge_drift")]
    out = {}
    for pair in CAMPAIGN_PAIRS:
        with tempfile.TemporaryDirectory() as tmp:
            s = run_study("faults", pair, tmp, workers=workers, progress=False, scenarios=names)
        keep = ("scenario", "outcome", "detect_latency_s", "Fg_peak_N", "Fp_peak_N", "known_gap")
        out[pair] = [{k: r[k] for k in keep} for r in s["scenarios"]]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", help="write the record here (docs/figures/drift.json)")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    from traction.studies.fault_injection import (
        CAMPAIGN_FG_LIMIT_N,
        CAMPAIGN_FP_LIMIT_N,
        TOLERANCE,
    )

    def over(r) -> bool:  # a true force past its limit by more than the tolerance
        return r["Fp_peak_N"] > (1 + TOLERANCE) * CAMPAIGN_FP_LIMIT_N or (
            r["Fg_peak_N"] > (1 + TOLERANCE) * CAMPAIGN_FG_LIMIT_N
        )

    m = margins(args.workers)
    print(f"margins over {m['runs']} nominal runs:")
    for stat, c in m["checks"].items():
        print(
            f"  {stat:14s} nominal max {c['nominal_max']:.3f} ({c['where']}), "
            f"threshold {c['setting']} = {c['threshold']:g}"
        )
    print(f"  false alarms: {len(m['false_alarms'])}")
    for a in m["false_alarms"]:
        print(f"    {a}")
    c = campaign(args.workers)
    print(f"campaign (limits F_g {CAMPAIGN_FG_LIMIT_N} N, F_p {CAMPAIGN_FP_LIMIT_N} N):")
    for pair, rows in c.items():
        counts = {k: sum(1 for r in rows if r["outcome"] == k) for k in ("detected", "bounded")}
        missed = [r for r in rows if r["outcome"] == "missed" or over(r)]
        print(f"  {pair}: {counts['detected']} detected, {counts['bounded']} bounded, "
              f"{len(rows) - sum(counts.values())} missed of {len(rows)}")  # fmt: skip
        for r in rows:
            lat = "-" if r["detect_latency_s"] is None else f"{r['detect_latency_s']:.2f} s"
            flag = " (over the limit)" if r in missed else ""
            print(
                f"    {r['scenario']:26s} {r['outcome']:9s} {lat:>7s}  F_g {r['Fg_peak_N']:.3f}"
                f"  F_p {r['Fp_peak_N']:.3f}{flag}"
            )
    if args.json:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
        ).stdout.strip()
        record = {
            "command": f"python benchmarks/drift.py --json {args.json}",
            "date": datetime.date.today().isoformat(),
            "commit": commit,
            "limits": {"Fg_max_N": CAMPAIGN_FG_LIMIT_N, "Fp_max_N": CAMPAIGN_FP_LIMIT_N},
            "margins": m,
            "campaign": c,
        }
        Path(args.json).write_text(json.dumps(record, indent=1) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
