"""Pull tracking (paper): F_g grasped to 0.2 N, then sinusoidal F_p* of 2.0 N amplitude at
1/30, 1/15, 1/10 Hz x theta 10, 30, 50 deg, Mode II with the upper driver locked.

Grasp phase 0-5 s (F_g* ramps to 0.2 N over 0-3 s, Mode I with the spring compensation),
then F_p*(t) = 2.0 (1 - cos 2 pi f (t - 5)) / 2 (peak 2.0 N, as the traction profile) with
F_g* held at 0.2 N but not controlled. Two periods; metrics over the pull phase. The coupling
drift per run is max |F_g - F_g(pull start)| over the pull phase, from the truth.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from traction.control.modes import ModeSchedule
from traction.reference import PiecewiseLinear, Reference
from traction.studies.base import RunSpec
from traction.studies.figures import error_boxplot, grid_figure
from traction.studies.grasp import FREQS
from traction.studies.protocol import RunStudy
from traction.studies.summary import base_summary, metrics_table, run_entry, write_outputs

PULL_START_S = 5.0
GRASP_N = 0.2
PEAK_N = 2.0


def pull_reference(f: float, periods: float) -> Reference:
    """Grasp ramp then the pull sinusoid, as a fine piecewise-linear curve (5 ms knots)."""
    t_pull = np.arange(0.0, periods / f + 1e-9, 0.005)
    times = np.concatenate([[0.0, 3.0], PULL_START_S + t_pull])
    fg = np.concatenate([[0.0, GRASP_N], np.full_like(t_pull, GRASP_N)])
    fp = np.concatenate([[0.0, 0.0], PEAK_N * (1 - np.cos(2 * np.pi * f * t_pull)) / 2])
    return PiecewiseLinear(tuple(times), tuple(fg), tuple(fp), name=f"pull-{f:.4f}Hz")


def specs(
    controller: str,
    out_dir: str | None = None,
    thetas=(10.0, 30.0, 50.0),
    freqs=FREQS,
    periods: float = 2.0,
    seed: int = 1,
) -> list[RunSpec]:
    return [
        RunSpec(
            study="pull",
            controller=controller,
            label=f"th{th:g}_f{f:.4f}",
            theta_deg=float(th),
            seed=seed,
            reference=pull_reference(f, periods),
            schedule=ModeSchedule([(0.0, "grasp"), (PULL_START_S, "pull")]),
            duration_s=PULL_START_S + periods / f,
            window=(PULL_START_S, None),
            freq_hz=f,
            out_dir=out_dir,
        )
        for th in thetas
        for f in freqs
    ]


def coupling_drift(trace: dict) -> float:
    t, fg = trace["t_s"], trace["Fg_true_N"]
    i0 = int(np.searchsorted(t, PULL_START_S - 1e-9))
    return float(np.max(np.abs(fg[i0:] - fg[i0])))


def summarize(controller: str, results: list[dict], out: Path) -> dict:
    entries = [run_entry(r, coupling_drift_N=coupling_drift(r["trace"])) for r in results]
    summary = base_summary("pull", controller, entries)
    summary["worst_coupling_drift_N"] = max(e["coupling_drift_N"] for e in entries)
    table = metrics_table(summary, [("F_g drift (N)", "coupling_drift_N")])
    write_outputs(out, summary, table, f"pull study, controller {controller}")
    grid_figure(results, "Fp", out / "pull_forces.png", f"Pull tracking ({controller})")
    grid_figure(
        results,
        "Fg",
        out / "pull_grasp_drift.png",
        f"Grasp force during the pull: coupling ({controller})",
        truth=True,
    )
    error_boxplot(
        results,
        ["Fp"],
        out / "pull_errors.png",
        f"Pull tracking error ({controller})",
        window=(PULL_START_S, None),
    )
    return summary


class PullStudy(RunStudy):
    def summary_lines(self, summary: dict) -> list[str]:
        return [
            *super().summary_lines(summary),
            f"  worst F_g coupling drift: {summary['worst_coupling_drift_N']:.4f} N",
        ]


STUDY = PullStudy(
    "pull",
    "Pull tracking (sinusoidal F_p*, Mode II, upper locked)",
    specs,
    summarize,
    forces=("Fp",),
    error_columns=(("F_g coupling drift, worst (N)", "worst_coupling_drift_N"),),
)
