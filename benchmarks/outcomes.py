"""Every nominal study on every tissue with every controller: did any run lose the tissue?

For each study (step, grasp, pull, traction, mismatch, estimation; the identification study
runs its own four presets once per controller), each preset (bench, chicken, beef: the
study's forces scaled to half the tissue's grip, ``studies.base.fit_to_grip``, as
``traction study NAME --preset P`` does) and each controller, it runs the study's specs and
counts, per row: runs, runs that lost the tissue (the plant's slip, split or break events),
fallback steps and re-solved steps (the MPC's Clarabel re-solves, not fallbacks).

    python benchmarks/outcomes.py                        # about 25 minutes on two cores
    python benchmarks/outcomes.py --studies step,traction --presets chicken --json out.json

Not a test: it takes minutes. The issue-14 target is a zero in every "lost" and "fallback".
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

from traction.control.pairs import parse_pair
from traction.plant.sim.settings import PRESETS
from traction.studies import STUDIES, get_study
from traction.studies.base import fit_to_grip, run_specs
from traction.studies.summary import tissue_lost

NOMINAL = ("step", "grasp", "pull", "traction", "mismatch", "estimation", "identification")


def row(study: str, preset: str, controller: str, workers: int | None) -> dict:
    specs = get_study(study).specs(controller, None)
    if study != "identification":
        specs = [fit_to_grip(dataclasses.replace(s, preset=preset)) for s in specs]
    t0 = time.perf_counter()
    results = run_specs(specs, workers, progress=False)
    lim = [r["limits"] for r in results]
    return {
        "study": study,
        "preset": preset,
        "controller": controller,
        "runs": len(results),
        "lost": sum(tissue_lost(x) for x in lim),
        "slips": sum(x["slips"] for x in lim),
        "splits": sum(x["splits"] for x in lim),
        "breaks": sum(x["breaks"] for x in lim),
        "fallback_steps": sum(x["fallback_steps"] for x in lim),
        "resolved_steps": sum(x["resolved_steps"] for x in lim),
        "Fp_scale": min((r["extra"].get("Fp_scale", 1.0) for r in results), default=1.0),
        "seconds": round(time.perf_counter() - t0, 1),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--studies", default=",".join(NOMINAL))
    ap.add_argument("--presets", default="bench,chicken,beef")
    ap.add_argument("--controllers", default="pid,mpc,mpc-adaptive")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    studies = args.studies.split(",")
    for s in studies:
        if s not in STUDIES:
            ap.error(f"unknown study {s!r}; known: {', '.join(NOMINAL)}")
    for p in args.presets.split(","):
        if p not in PRESETS:
            ap.error(f"unknown preset {p!r}; known: {', '.join(sorted(PRESETS))}")
    for c in args.controllers.split(","):
        try:
            parse_pair(c)  # a controller, or a CONTROLLER+ESTIMATOR pair
        except ValueError as exc:
            ap.error(f"--controllers: {exc}")
    if args.workers is not None and args.workers < 1:
        ap.error(f"--workers {args.workers}: must be >= 1")
    rows = []
    print(
        "| study | preset | controller | runs | lost (slip/split/break) | fallback steps "
        "| re-solved steps | F_p scale |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for study in studies:
        for preset in ["own"] if study == "identification" else args.presets.split(","):
            for ctrl in args.controllers.split(","):
                r = row(study, preset, ctrl, args.workers)
                rows.append(r)
                print(
                    f"| {study} | {preset} | {ctrl} | {r['runs']} | {r['lost']} "
                    f"({r['slips']}/{r['splits']}/{r['breaks']}) | {r['fallback_steps']} | "
                    f"{r['resolved_steps']} | {r['Fp_scale']:.3f} |",
                    flush=True,
                )
    lost = sum(r["lost"] for r in rows)
    fb = sum(r["fallback_steps"] for r in rows)
    print(f"\n{sum(r['runs'] for r in rows)} runs: {lost} lost the tissue, {fb} fallback steps")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=2)
    return 0 if lost == 0 and fb == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
