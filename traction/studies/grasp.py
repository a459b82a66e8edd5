"""Grasp tracking (paper): sinusoidal F_g* at 1/30, 1/15, 1/10 Hz x theta 10, 30, 50 deg, Mode I.

Amplitudes 0.2, 0.25, 0.3 N for theta 10, 30, 50 deg, read as the peak of the target:
F_g*(t) = A (1 - cos 2 pi f t) / 2, so F_g* sweeps 0..A (a peak of 2A would need F_d beyond
the spring's 5 N range at theta = 10 deg). Two periods per run; metrics over the whole run.
"""

from __future__ import annotations

from pathlib import Path

from traction.control.modes import ModeSchedule
from traction.reference import Sinusoid
from traction.studies.base import RunSpec
from traction.studies.figures import error_boxplot, grid_figure
from traction.studies.protocol import RunStudy
from traction.studies.summary import base_summary, metrics_table, run_entry, write_outputs

AMPLITUDES = {10.0: 0.2, 30.0: 0.25, 50.0: 0.3}
FREQS = (1 / 30, 1 / 15, 1 / 10)


def specs(
    controller: str,
    out_dir: str | None = None,
    thetas=(10.0, 30.0, 50.0),
    freqs=FREQS,
    periods: float = 2.0,
    seed: int = 1,
) -> list[RunSpec]:
    out = []
    for th in thetas:
        amp = AMPLITUDES.get(float(th), 0.25)
        for f in freqs:
            # A/2 - A/2 cos(2 pi f t): a sine started a quarter period early
            ref = Sinusoid(
                "Fg",
                amplitude_N=-amp / 2,
                frequency_hz=f,
                offset_N=amp / 2,
                start_s=-0.25 / f,
                duration_s=periods / f,
            )
            out.append(
                RunSpec(
                    study="grasp",
                    controller=controller,
                    label=f"th{th:g}_f{f:.4f}",
                    theta_deg=float(th),
                    seed=seed,
                    reference=ref,
                    schedule=ModeSchedule.constant("grasp"),
                    duration_s=periods / f,
                    freq_hz=f,
                    out_dir=out_dir,
                )
            )
    return out


def summarize(controller: str, results: list[dict], out: Path) -> dict:
    summary = base_summary("grasp", controller, [run_entry(r) for r in results])
    # the paper's trend: tracking error grows with the reference frequency
    by_theta: dict[str, list] = {}
    for r in summary["runs"]:
        by_theta.setdefault(f"{r['theta_deg']:g}", []).append(
            (r["freq_hz"], r["Fg"]["tracking"]["rms"])
        )
    summary["Fg_tracking_rms_by_freq"] = {
        th: [[f, e] for f, e in sorted(v)] for th, v in by_theta.items()
    }
    write_outputs(out, summary, metrics_table(summary), f"grasp study, controller {controller}")
    grid_figure(results, "Fg", out / "grasp_forces.png", f"Grasp tracking ({controller})")
    error_boxplot(results, ["Fg"], out / "grasp_errors.png", f"Grasp tracking error ({controller})")
    error_boxplot(
        results,
        ["Fg"],
        out / "grasp_estimation_errors.png",
        f"Grasp estimation error ({controller})",
        kind="estimation",
    )
    return summary


STUDY = RunStudy(
    "grasp", "Grasp tracking (sinusoidal F_g*, Mode I)", specs, summarize, forces=("Fg",)
)
