"""Model mismatch: the controller's tissue parameters (k_t, c_t) off by -50, -25, 0, +25, +50 %
against the plant preset's nominal values, on the traction profile, theta 10, 30, 50 deg.

The truth tissue is the preset's (bench: a strain-stiffening elastic; chicken and beef:
strain-stiffening and relaxing, the profile's F_p scaled to half their grip) whatever the
level; only the controller's model changes (the PID's gains do not use k_t, so its row is the
same at every level). The steady-state error of a hold phase is the mean |F* - F^e| over its
last second (7-8 s for the grasp hold, 24-25 s for the final hold), per force; the truth's
figure beside it. ``Fp_true_rms_by_level_N``: the true-force F_p RMS over the pulling phase,
worst over theta (the adaptive MPC's target figure).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from traction.control.modes import ModeSchedule
from traction.metrics import window_mask
from traction.plotting import subplots
from traction.reference import traction_profile
from traction.studies.base import RunSpec
from traction.studies.figures import grid_figure
from traction.studies.protocol import RunStudy
from traction.studies.summary import base_summary, fmt, metrics_table, run_entry, write_outputs
from traction.studies.traction_profile import PULL_PHASE

LEVELS = (-0.5, -0.25, 0.0, 0.25, 0.5)
HOLD_ENDS = ((7.0, 8.0), (24.0, 25.0))


def specs(
    controller: str,
    out_dir: str | None = None,
    thetas=(10.0, 30.0, 50.0),
    levels=LEVELS,
    seed: int = 1,
) -> list[RunSpec]:
    out = []
    for th in thetas:
        for lv in levels:
            # relative to the preset the run is on (base.execute), so --preset keeps its sense
            model = {"kt_N_per_mm": 1 + lv, "ct_N_s_per_mm": 1 + lv}
            out.append(
                RunSpec(
                    study="mismatch",
                    controller=controller,
                    label=f"th{th:g}_kt{100 * lv:+.0f}pct",
                    theta_deg=float(th),
                    seed=seed,
                    reference=traction_profile(),
                    schedule=ModeSchedule.constant("joint"),
                    duration_s=25.0,
                    window=PULL_PHASE,
                    out_dir=out_dir,
                    controller_options={"model_scale": model},
                    extra={"mismatch": lv},
                )
            )
    return out


def steady_state(trace: dict, kind: str = "est") -> dict[str, float]:
    t = trace["t_s"]
    out = {}
    for ch in ("Fg", "Fp"):
        errs = []
        for a, b in HOLD_ENDS:
            m = window_mask(t, a, b)
            errs.append(
                float(np.mean(np.abs(trace[f"{ch}_target_N"][m] - trace[f"{ch}_{kind}_N"][m])))
            )
        out[ch] = max(errs)
    return out


def summarize(controller: str, results: list[dict], out: Path) -> dict:
    entries = [
        run_entry(
            r,
            mismatch=r["extra"]["mismatch"],
            steady_state_error_N=steady_state(r["trace"]),
            steady_state_error_true_N=steady_state(r["trace"], "true"),
        )
        for r in results
    ]
    summary = base_summary("mismatch", controller, entries)
    by_level: dict[str, dict] = {}
    for e in entries:
        key = f"{100 * e['mismatch']:+.0f}%"
        cur = by_level.setdefault(key, {"Fg": 0.0, "Fp": 0.0, "Fg_true": 0.0, "Fp_true": 0.0})
        for ch in ("Fg", "Fp"):
            cur[ch] = max(cur[ch], e["steady_state_error_N"][ch])
            cur[f"{ch}_true"] = max(cur[f"{ch}_true"], e["steady_state_error_true_N"][ch])
    summary["steady_state_error_by_level_N"] = by_level
    rms: dict[str, float] = {}
    for e in entries:
        key = f"{100 * e['mismatch']:+.0f}%"
        rms[key] = max(rms.get(key, 0.0), e["Fp"]["tracking_true"]["rms"])
    summary["Fp_true_rms_by_level_N"] = rms
    summary["Fp_true_rms_worst_N"] = max(rms.values())
    summary["worst_steady_state_error_N"] = max(max(v["Fg"], v["Fp"]) for v in by_level.values())
    table = metrics_table(summary)
    table += (
        "\n| model error | F_g steady state (N) | F_p steady state (N) | truth F_g | truth F_p |"
        " true F_p RMS, pull phase (N) |"
    )
    table += "\n|---|---|---|---|---|---|\n"
    for k, v in by_level.items():
        table += (
            f"| {k} | {v['Fg']:.4f} | {v['Fp']:.4f} | {v['Fg_true']:.4f} | {v['Fp_true']:.4f} |"
            f" {rms[k]:.4f} |\n"
        )
    write_outputs(out, summary, table, f"mismatch study, controller {controller}")
    grid_figure(
        results,
        "Fp",
        out / "mismatch_Fp.png",
        f"Traction with a wrong tissue model ({controller})",
        col=lambda r: r["extra"]["mismatch"],
        col_label=lambda r, k: f"model k_t, c_t {100 * k:+.0f} %",
    )
    fig, (ax, ax2) = subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    levels = sorted({e["mismatch"] for e in entries})
    x = [100 * lv for lv in levels]
    for ch, marker in (("Fg", "o"), ("Fp", "s")):
        ax.plot(
            x,
            [by_level[f"{100 * lv:+.0f}%"][ch] for lv in levels],
            marker=marker,
            label=f"{ch}, target - estimate",
        )
        ax.plot(
            x,
            [by_level[f"{100 * lv:+.0f}%"][f"{ch}_true"] for lv in levels],
            marker=marker,
            ls=":",
            label=f"{ch}, target - truth",
        )
    if controller.startswith("mpc"):  # the MPC's offset-free target (the PID has none)
        ax.axhline(0.01, color="r", ls="--", lw=0.8, label="0.01 N (MPC target)")
    ax.set_ylim(bottom=0.0)  # linear: the values span less than a decade
    ax.set_xticks(x)
    ax.set_xlabel("error of the model's tissue parameters k_t, c_t (%)")
    ax.set_ylabel("steady-state error of the holds, worst over theta (N)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax2.plot(x, [rms[f"{100 * lv:+.0f}%"] for lv in levels], marker="s", color="C3")
    ax2.set_ylim(bottom=0.0)
    ax2.set_xticks(x)
    ax2.set_xlabel("error of the model's tissue parameters k_t, c_t (%)")
    ax2.set_ylabel("true F_p RMS of the pull, worst over theta (N)")
    ax2.grid(alpha=0.3)
    fig.suptitle(f"Steady state and pull vs model mismatch ({controller})")
    fig.savefig(out / "mismatch_steady_state.png", dpi=100)
    return summary


def mismatch_table(per: dict[str, dict]) -> str:
    """Markdown: the holds' steady-state error per level, one row per pair and force."""
    levels = list(next(iter(per.values()))["steady_state_error_by_level_N"])
    lines = [
        "| controller | force | " + " | ".join(levels) + " |",
        "|---|---|" + "---|" * len(levels),
    ]
    for c, s in per.items():
        lv = s["steady_state_error_by_level_N"]
        for ch in ("Fg", "Fp"):
            lines.append(f"| {c} | {ch} | " + " | ".join(fmt(lv[k][ch]) for k in levels) + " |")
    return "\n".join(lines) + "\n"


class MismatchStudy(RunStudy):
    def report(self, summary: dict[str, dict], out: Path) -> str:
        return "\n".join(
            [
                "## Mismatch: steady-state error of the holds (N), worst over theta",
                "",
                mismatch_table(summary),
            ]
        )


STUDY = MismatchStudy(
    "mismatch",
    "Model mismatch (wrong tissue parameters), traction profile",
    specs,
    summarize,
    note="The PID's gains do not use the tissue model, so its rows are the same at every level.",
    report_order=10,
)
