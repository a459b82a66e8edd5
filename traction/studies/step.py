"""Step responses: the calibration of the simulated bench against the paper.

- grasp step: F_g* steps 0 -> 0.35 N at t = 1 s, Mode I; the paper: 10-90 % rise in about
  1.5 s with about 1.6 mm of cable displacement (d_u from the step to the end);
- pull step: F_g grasped to 0.2 N (ramp 0-2 s, Mode I), then F_p* steps 0 -> 1.0 N at
  t = 4 s, Mode II with the upper driver locked; the paper: about 0.5 s with about 4 mm of
  pulling distance (d_l from the step to the end).

Rise times are read from the true forces (the bench's reference sensors, less their 0.01 N
quantization). The step runs at theta = 50 deg (the paper does not say which angle; the
calibration chose the linkage for this one). Each figure passes within 25 % of the paper's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from traction.control.modes import ModeSchedule
from traction.metrics import rise_time
from traction.plotting import subplots
from traction.reference import PiecewiseLinear
from traction.studies.base import RunSpec
from traction.studies.protocol import RunStudy
from traction.studies.summary import base_summary, fmt, metrics_table, run_entry, write_outputs

PAPER = {
    "Fg": {"rise_s": 1.5, "displacement_mm": 1.6},
    "Fp": {"rise_s": 0.5, "displacement_mm": 4.0},
}
TOLERANCE = 0.25
THETA_DEG = 50.0
GRASP_STEP = {"t_s": 1.0, "size_N": 0.35, "duration_s": 6.0}
PULL_STEP = {"t_s": 4.0, "size_N": 1.0, "grasp_N": 0.2, "duration_s": 8.0}


def specs(
    controller: str, out_dir: str | None = None, theta_deg: float = THETA_DEG, seed: int = 1
) -> list[RunSpec]:
    g, p = GRASP_STEP, PULL_STEP
    tg, tp = g["t_s"], p["t_s"]
    grasp_ref = PiecewiseLinear(
        (0.0, tg, tg + 1e-3, g["duration_s"]),
        (0.0, 0.0, g["size_N"], g["size_N"]),
        (0.0,) * 4,
        name="step-Fg",
    )
    pull_ref = PiecewiseLinear(
        (0.0, 2.0, tp, tp + 1e-3, p["duration_s"]),
        (0.0, p["grasp_N"], p["grasp_N"], p["grasp_N"], p["grasp_N"]),
        (0.0, 0.0, 0.0, p["size_N"], p["size_N"]),
        name="step-Fp",
    )
    return [
        RunSpec(
            study="step",
            controller=controller,
            label="step_Fg",
            theta_deg=theta_deg,
            seed=seed,
            reference=grasp_ref,
            schedule=ModeSchedule.constant("grasp"),
            duration_s=g["duration_s"],
            window=(tg, None),
            out_dir=out_dir,
            extra={"channel": "Fg", "t_step": tg, "size_N": g["size_N"], "driver": "du_mm"},
        ),
        RunSpec(
            study="step",
            controller=controller,
            label="step_Fp",
            theta_deg=theta_deg,
            seed=seed,
            reference=pull_ref,
            schedule=ModeSchedule([(0.0, "grasp"), (tp, "pull")]),
            duration_s=p["duration_s"],
            window=(tp, None),
            out_dir=out_dir,
            extra={"channel": "Fp", "t_step": tp, "size_N": p["size_N"], "driver": "dl_mm"},
        ),
    ]


def step_figures(result: dict) -> dict:
    x, tr = result["extra"], result["trace"]
    t = tr["t_s"]
    i0 = int(np.searchsorted(t, x["t_step"] - 1e-9))
    y = tr[f"{x['channel']}_true_N"]
    target = float(tr[f"{x['channel']}_target_N"][-1])  # the level the step asks for
    return {
        "rise_s": rise_time(t, y, x["t_step"], target),
        "displacement_mm": float(tr[x["driver"]][-1] - tr[x["driver"]][i0]),
        "overshoot_N": float(max(0.0, np.max(y[i0:]) - target)),
    }


def compare_to_paper(step: dict) -> dict:
    out = {}
    for ch, figs in PAPER.items():
        out[ch] = {}
        for key, ref in figs.items():
            v = step[ch][key]
            dev = None if v is None else (v - ref) / ref
            out[ch][key] = {
                "sim": v,
                "paper": ref,
                "deviation": dev,
                "within_25pct": dev is not None and abs(dev) <= TOLERANCE,
            }
    return out


def summarize(controller: str, results: list[dict], out: Path) -> dict:
    summary = base_summary("step", controller, [run_entry(r) for r in results])
    summary["step"] = {r["extra"]["channel"]: step_figures(r) for r in results}
    summary["paper"] = PAPER
    summary["calibration"] = compare_to_paper(summary["step"])
    summary["theta_deg"] = results[0]["theta_deg"]
    table = calibration_table(summary) + "\n" + metrics_table(summary)
    write_outputs(out, summary, table, f"step study, controller {controller}")
    plot_steps(results, summary, out / "step_responses.png", controller)
    return summary


def calibration_table(summary: dict) -> str:
    lines = ["| figure | simulated | paper | deviation | within 25 % |", "|---|---|---|---|---|"]
    names = {"rise_s": "rise 10-90 % (s)", "displacement_mm": "displacement (mm)"}
    for ch, figs in summary["calibration"].items():
        for key, c in figs.items():
            dev = "-" if c["deviation"] is None else f"{100 * c['deviation']:+.0f} %"
            lines.append(
                f"| {ch} step {names[key]} | {fmt(c['sim'], 3)} | {c['paper']} | "
                f"{dev} | {'yes' if c['within_25pct'] else 'NO'} |"
            )
    return "\n".join(lines) + "\n"


def plot_steps(results: list[dict], summary: dict, path: Path, controller: str) -> None:
    fig, axes = subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    for ax, r in zip(axes, results, strict=True):
        x, tr = r["extra"], r["trace"]
        ch = x["channel"]
        t = tr["t_s"]
        ax.plot(t, tr[f"{ch}_target_N"], "k--", lw=1, label="target")
        ax.plot(t, tr[f"{ch}_est_N"], color="C0", lw=0.8, label="estimate")
        ax.plot(t, tr[f"{ch}_true_N"], color="C3", lw=1.0, label="truth")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"{ch} (N)")
        ax2 = ax.twinx()
        ax2.plot(t, tr[x["driver"]], color="C1", lw=0.9, label=f"{x['driver'][:2]} (right axis)")
        ax2.set_ylabel(f"{x['driver'][:2]} (mm)", color="C1")
        s = summary["step"][ch]
        ax.set_title(
            f"{ch} step: rise {fmt(s['rise_s'], 2)} s (paper {PAPER[ch]['rise_s']}), "
            f"{fmt(s['displacement_mm'], 2)} mm (paper {PAPER[ch]['displacement_mm']})",
            fontsize=9,
        )
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, loc="lower right", fontsize=8)  # both axes in one legend
        ax.grid(alpha=0.3)
    fig.suptitle(
        f"Step responses on the simulated bench ({controller}, "
        f"theta = {summary['theta_deg']:g} deg)"
    )
    fig.savefig(path, dpi=100)


def step_lines(summary: dict) -> list[str]:
    """The four step figures beside the paper's; the 25 % verdict is the PID's calibration
    (another controller's figures are its own response, shown beside the paper's PID)."""
    names = {"rise_s": "rise 10-90 %", "displacement_mm": "displacement"}
    units = {"rise_s": "s", "displacement_mm": "mm"}
    est = summary.get("estimator", "paper")
    # the calibrated pair, on the experiment as the paper ran it (not scaled to a tissue's grip)
    scaled = summary.get("limits", {}).get("Fp_scale_min", 1.0) < 1.0
    judge = summary["controller"] == "pid" and est == "paper" and not scaled
    why = "; F_p* scaled to the tissue's grip, not the paper's experiment" if scaled else ""
    out = [
        f"step responses at theta = {summary['theta_deg']:g} deg "
        f"(controller {summary['controller']}+{est}"
        + ("" if judge else (why or "; beside the paper's PID, not a calibration"))
        + "):"
    ]
    for ch, figs in summary["calibration"].items():
        for key, c in figs.items():
            sim = "n/a" if c["sim"] is None else f"{c['sim']:.3f}"
            dev = "" if c["deviation"] is None else f"{100 * c['deviation']:+5.1f} %"
            ok = ("ok" if c["within_25pct"] else "OUTSIDE 25 %") if judge else ""
            out.append(
                f"  {ch} {names[key]:>13}: {sim:>6} {units[key]:<2} paper {c['paper']:<4} "
                f"{units[key]:<2} {dev}  {ok}".rstrip()
            )
    return out


def step_table(per: dict[str, dict]) -> str:
    """Markdown: the step figures of every pair (``per``: pair -> summary) beside the paper's."""
    controllers = list(per)
    lines = [
        "| figure | paper | " + " | ".join(controllers) + " |",
        "|---|---|" + "---|" * len(controllers),
    ]
    names = {"rise_s": "rise 10-90 % (s)", "displacement_mm": "displacement (mm)"}
    first = per[controllers[0]]
    for ch, figs in first["paper"].items():
        for key, ref in figs.items():
            vals = [fmt(per[c]["step"][ch][key], 3) for c in controllers]
            lines.append(f"| {ch} step {names[key]} | {ref} | " + " | ".join(vals) + " |")
    return "\n".join(lines) + "\n"


class StepStudy(RunStudy):
    def report(self, summary: dict[str, dict], out: Path) -> str:
        return "\n".join(["## Step responses (calibration of the bench)", "", step_table(summary)])

    def summary_lines(self, summary: dict) -> list[str]:
        return [*step_lines(summary), *super().summary_lines(summary)]


STUDY = StepStudy("step", "Step responses (bench calibration)", specs, summarize, report_order=20)
