"""Online tissue identification on the bench and the chicken and beef presets.

Each preset runs a grasp and a slow pull (the controller and its estimator in the loop),
twice: without a cut, and with a scripted 30 % stiffness drop mid-pull. The identifier
(:class:`traction.estimation.tissue_id.TissueID`) is replayed on the observer's estimates of
the same measurements. Truth: the elastic tangent stiffness k0 exp(b d_p) (k0 for
Kelvin-Voigt) times the scripted drop; the presets' relaxation branch is not counted in it.
Figures: ``kt_converge_s`` (from the start of the pull until k_t stays within 10 %),
``kt_rel_err`` (median relative error from then until the cut), ``cut_detect_s`` (detection
after the drop) and ``false_cuts`` (detections in the run without a cut). ``bench_kv`` is the
bench with a Kelvin-Voigt elastic: the case the 10 % / 2 s target is stated for.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from traction.control.modes import ModeSchedule  # noqa: E402
from traction.estimation import make_estimator  # noqa: E402
from traction.estimation.tissue_id import TissueID  # noqa: E402
from traction.io import preset  # noqa: E402
from traction.io.runlog import measurements  # noqa: E402
from traction.reference import PiecewiseLinear  # noqa: E402
from traction.studies.base import RunSpec, Study, base_summary, run_entry, write_outputs  # noqa: E402

CASES = {  # preset: (F_g*, F_p* at the end of the pull, plant overrides)
    "bench_kv": ("bench", 0.2, 1.2, {"tissue": {"law": "kelvin_voigt", "k0_N_per_mm": 0.25}}),
    "bench": ("bench", 0.2, 1.2, {}),
    "chicken": ("chicken", 0.3, 0.5, {}),
    "beef": ("beef", 0.35, 0.7, {}),
}
PULL_START, PULL_END, CUT_AT, DROP = 3.0, 15.0, 9.0, 0.7


def specs(controller: str, out_dir: str | None = None, cases=tuple(CASES), seed: int = 1):
    out = []
    for case in cases:
        name, fg, fp, ov = CASES[case]
        ref = PiecewiseLinear(
            (0.0, 2.0, PULL_START, PULL_END, PULL_END + 2.0),
            (0.0, fg, fg, fg, fg),
            (0.0, 0.0, 0.0, fp, fp),
            name=f"id-{case}",
        )
        for cut in (False, True):
            out.append(
                RunSpec(
                    study="identification",
                    controller=controller,
                    label=f"{case}_{'cut' if cut else 'nocut'}",
                    theta_deg=30.0,
                    seed=seed,
                    reference=ref,
                    schedule=ModeSchedule.constant("joint"),
                    duration_s=PULL_END + 2.0,
                    preset=name,
                    plant_overrides=ov,
                    out_dir=out_dir,
                    extra={
                        "case": case,
                        "cut": cut,
                        "stiffness_events": [(CUT_AT, DROP)] if cut else [],
                    },
                )
            )
    return out


def true_kt(case: str, t: np.ndarray, dp: np.ndarray, cut: bool) -> np.ndarray:
    name, _, _, ov = CASES[case]
    tis = preset(name).tissue
    law = ov.get("tissue", {}).get("law", tis.law)
    k0 = ov.get("tissue", {}).get("k0_N_per_mm", tis.k0_N_per_mm)
    k = (
        k0 * np.exp(tis.b_per_mm * np.maximum(dp, 0.0))
        if law == "strain_stiffening"
        else (np.full_like(t, k0))
    )
    return k * np.where(cut & (t >= CUT_AT), DROP, 1.0)


def identify(result: dict):
    tr = result["trace"]
    case = result["extra"]["case"]
    name, _, _, ov = CASES[case]
    params = preset(name).forceps.with_(theta_deg=result["theta_deg"])
    if "tissue" in ov:
        params = params.with_(kt_N_per_mm=ov["tissue"]["k0_N_per_mm"])
    est, tid = make_estimator("observer", params), TissueID()
    kts = []
    for m in measurements(tr):
        e = est.update(m)
        tid.update(e, m.u1_applied_mm_s + m.u2_applied_mm_s)
        kts.append(tid.kt)
    return np.array(kts), tid


def figures(result: dict, kt: np.ndarray, tid: TissueID) -> dict:
    tr, x = result["trace"], result["extra"]
    t = tr["t_s"]
    k_true = true_kt(x["case"], t, tr["dp_true_mm"], x["cut"])
    rel = np.abs(kt - k_true) / k_true
    end = CUT_AT if x["cut"] else PULL_END
    win = (t >= PULL_START) & (t < end)
    ok = rel[win] < 0.1
    conv = None
    for i in range(len(ok)):  # the first time from which it stays within 10 % until the end
        if ok[i:].all():
            conv = float(t[win][i] - PULL_START)
            break
    after = win & (t >= PULL_START + (conv if conv is not None else math.inf))
    out = {
        "kt_converge_s": conv,
        "kt_rel_err": float(np.median(rel[after])) if after.any() else float(np.median(rel[win])),
    }
    if x["cut"]:
        late = [c for c in tid.cuts if c >= CUT_AT - 1e-9]
        out["cut_detect_s"] = (late[0] - CUT_AT) if late else None
        out["cuts_before"] = len([c for c in tid.cuts if c < CUT_AT])
    else:
        out["false_cuts"] = len(tid.cuts)
    return out


def summarize(controller: str, results: list[dict], out: Path) -> dict:
    summary = base_summary("identification", controller, [run_entry(r) for r in results])
    per: dict[str, dict] = {}
    fig, axes = plt.subplots(
        len(results) // 2,
        2,
        figsize=(11, 2.6 * (len(results) // 2)),
        squeeze=False,
        constrained_layout=True,
    )
    for i, r in enumerate(results):
        kt, tid = identify(r)
        f = figures(r, kt, tid)
        case = r["extra"]["case"]
        row = per.setdefault(case, {})
        if r["extra"]["cut"]:
            row["cut_detect_s"] = f["cut_detect_s"]
            row["false_cuts_before_cut"] = f["cuts_before"]
        else:
            row.update(
                kt_converge_s=f["kt_converge_s"],
                kt_rel_err=f["kt_rel_err"],
                false_cuts=f["false_cuts"],
            )
        tr = r["trace"]
        ax = axes[i // 2][i % 2]
        ax.plot(
            tr["t_s"],
            true_kt(case, tr["t_s"], tr["dp_true_mm"], r["extra"]["cut"]),
            "k",
            lw=1.2,
            label="truth (elastic tangent)",
        )
        ax.plot(tr["t_s"], kt, color="C0", lw=0.9, label="RLS k_t")
        for c in tid.cuts:
            ax.axvline(c, color="r", lw=0.8, alpha=0.7)
        ax.set_ylim(0, 2.5 * float(np.nanmax(true_kt(case, tr["t_s"], tr["dp_true_mm"], False))))
        ax.set_title(r["label"], fontsize=9)
        ax.set_ylabel("k_t (N/mm)")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"Online identification of k_t ({controller} in the loop; red: cuts detected)")
    fig.savefig(out / "identification_kt.png", dpi=100)
    plt.close(fig)
    summary["presets"] = per
    lines = [
        "| preset | k_t converged (s of pulling) | k_t rel. error | cut detected after (s) |"
        " false cuts |",
        "|---|---|---|---|---|",
    ]
    for case, v in per.items():
        conv = "-" if v.get("kt_converge_s") is None else f"{v['kt_converge_s']:.2f}"
        det = "-" if v.get("cut_detect_s") is None else f"{v['cut_detect_s']:.2f}"
        lines.append(
            f"| {case} | {conv} | {v.get('kt_rel_err', float('nan')):.3f} | {det} | "
            f"{v.get('false_cuts')} |"
        )
    write_outputs(out, summary, "\n".join(lines) + "\n", f"identification ({controller})")
    return summary


STUDY = Study(
    "identification", "Online tissue identification (RLS, cut detection)", specs, summarize
)
