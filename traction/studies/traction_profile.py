"""Simultaneous traction (paper): the traction profile at theta 10, 30, 50 deg, 5 repeats.

0-5 s F_g* ramps to 0.2 N, 5-8 s hold, 8-18 s F_p* ramps to 2.0 N with F_g* held, 18-25 s
hold; joint mode (Mode II on the lower driver and Mode I on the upper) throughout. Repeats
differ by the plant's seed (sensor noise, dropped frames). Metrics over the pulling phase
8-25 s, as in the paper.
"""

from __future__ import annotations

from pathlib import Path

from traction.control.modes import ModeSchedule
from traction.reference import traction_profile
from traction.studies.base import RunSpec
from traction.studies.figures import error_boxplot, grid_figure
from traction.studies.protocol import RunStudy
from traction.studies.summary import base_summary, metrics_table, run_entry, write_outputs

PULL_PHASE = (8.0, 25.0)


def specs(
    controller: str, out_dir: str | None = None, thetas=(10.0, 30.0, 50.0), seeds=(1, 2, 3, 4, 5)
) -> list[RunSpec]:
    return [
        RunSpec(
            study="traction",
            controller=controller,
            label=f"th{th:g}_s{seed}",
            theta_deg=float(th),
            seed=seed,
            reference=traction_profile(),
            schedule=ModeSchedule.constant("joint"),
            duration_s=25.0,
            window=PULL_PHASE,
            out_dir=out_dir,
        )
        for th in thetas
        for seed in seeds
    ]


def summarize(controller: str, results: list[dict], out: Path) -> dict:
    summary = base_summary("traction", controller, [run_entry(r) for r in results])
    summary["window_s"] = list(PULL_PHASE)
    write_outputs(out, summary, metrics_table(summary), f"traction study, controller {controller}")
    first = [r for r in results if r["seed"] == min(x["seed"] for x in results)]
    for ch in ("Fg", "Fp"):
        grid_figure(
            first,
            ch,
            out / f"traction_{ch}.png",
            f"Simultaneous traction, {ch} ({controller}, first seed)",
        )
    for kind, name, what in (
        ("tracking", "traction_errors.png", "F* - F^e"),
        ("tracking_true", "traction_true_errors.png", "F* - F_true"),
    ):
        error_boxplot(
            results,
            ["Fg", "Fp"],
            out / name,
            f"Traction, pulling phase: {what} per theta, seeds pooled ({controller})",
            window=PULL_PHASE,
            kind=kind,
            group=lambda r: f"theta {r['theta_deg']:g} deg",
        )
    return summary


STUDY = RunStudy("traction", "Simultaneous traction profile", specs, summarize)
