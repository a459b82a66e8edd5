"""Online tissue identification on the bench and the chicken and beef presets.

Each preset runs a grasp and a slow pull (the controller and its estimator in the loop),
twice: without a cut, and with a scripted 30 % stiffness drop mid-pull. The identifier
(:class:`traction.estimation.tissue_id.TissueID`) is replayed on the observer's estimates of
the same measurements. Truth: the elastic tangent stiffness k0 exp(b d_p) (k0 for
Kelvin-Voigt) times the scripted drop; the presets' relaxation branch is not counted in it.
Two regressions (``TissueIDSettings.model``: viscoelastic, the default, and the first
round's Kelvin-Voigt) are replayed on the estimates and on the plant's true signals, so the
identifier's own error and the sensing chain's are told apart; both start from the nominal
tissue off by ``PRIOR_ERROR`` (+50 %). Figures: ``kt_converge_s``
(from the start of the pull until k_t stays within 10 %),
``kt_rel_err`` (median relative error from then until the cut), ``cut_detect_s`` (detection
after the drop) and ``false_cuts`` (detections in the run without a cut). ``bench_kv`` is the
bench with a Kelvin-Voigt elastic: the case the 10 % / 2 s target is stated for.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from traction.control.modes import ModeSchedule
from traction.estimation import make_estimator
from traction.estimation.tissue_id import MODELS, TissueID, TissueIDSettings
from traction.plant import preset
from traction.plotting import subplots
from traction.reference import PiecewiseLinear
from traction.runlog import measurements
from traction.studies.base import RunSpec
from traction.studies.protocol import RunStudy
from traction.studies.summary import base_summary, run_entry, write_outputs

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


#: the regressions compared (TissueIDSettings.model), the default first
METHODS = MODELS
#: the identifiers start from the nominal tissue off by this much: the presets' nominal k_t
#: is their truth's k0, and a prior on the truth would make "converged at 0 s" a given
PRIOR_ERROR = 0.5


def _true_estimates(tr: dict):
    """The plant's true F_p, d_p and F_g as estimates: what an identifier fed with perfect
    sensing would see (separates its own error from the sensing chain's)."""
    from traction.estimation.paper import Estimate

    nan = math.nan
    for t, Fp, dp, Fg in zip(
        tr["t_s"], tr["Fp_true_N"], tr["dp_true_mm"], tr["Fg_true_N"], strict=True
    ):
        yield Estimate(
            float(t), float(Fg), float(Fp), nan, nan, float(dp), nan, nan, nan, nan, nan, True
        )


def _nominal(result: dict):
    """The controller's nominal forceps and tissue for a run's case."""
    name, _, _, ov = CASES[result["extra"]["case"]]
    params = preset(name).forceps.with_(theta_deg=result["theta_deg"])
    if "tissue" in ov:
        params = params.with_(kt_N_per_mm=ov["tissue"]["k0_N_per_mm"])
    return params


def observer_estimates(result: dict) -> list:
    """The observer's estimates, replayed on the run's measurements."""
    est = make_estimator("observer", _nominal(result))
    return [est.update(m) for m in measurements(result["trace"])]


def identify(result: dict, method: str = METHODS[0], source: str = "estimate", estimates=None):
    """Replay identifier ``method`` on the run's observer estimates (``source`` "estimate";
    ``estimates``: the replay already made, else it is made here) or on the plant's true
    signals ("truth"); (k_t series, the identifier)."""
    tr = result["trace"]
    params = _nominal(result)
    off = 1.0 + PRIOR_ERROR  # the identifier must find the tissue, not be told it
    tid = TissueID(
        TissueIDSettings(
            model=method, kt_init=off * params.kt_N_per_mm, ct_init=off * params.ct_N_s_per_mm
        )
    )
    kts = []
    v = tr["u1_applied_mm_s"] + tr["u2_applied_mm_s"]
    if source == "truth":
        stream = _true_estimates(tr)
    else:
        stream = observer_estimates(result) if estimates is None else estimates
    for e, vi in zip(stream, v, strict=True):
        tid.update(e, float(vi))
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
    methods: dict[str, dict] = {}
    fig, axes = subplots(
        len(results) // 2,
        2,
        figsize=(11, 2.6 * (len(results) // 2)),
        squeeze=False,
        sharex=True,
        constrained_layout=True,
    )
    for i, r in enumerate(results):
        case, cut = r["extra"]["case"], r["extra"]["cut"]
        tr = r["trace"]
        ax = axes[i // 2][i % 2]
        truth = true_kt(case, tr["t_s"], tr["dp_true_mm"], cut)
        ax.plot(tr["t_s"], truth, "k", lw=1.2, label="truth (elastic tangent)")
        estimates = observer_estimates(r)  # once per run, for both regressions
        for m, method in enumerate(METHODS):
            for source in ("estimate", "truth"):
                kt, tid = identify(r, method, source, estimates)
                f = figures(r, kt, tid)
                row = methods.setdefault(f"{method}/{source}", {}).setdefault(case, {})
                if cut:
                    row["cut_detect_s"] = f["cut_detect_s"]
                    row["false_cuts_before_cut"] = f["cuts_before"]
                else:
                    row.update(
                        kt_converge_s=f["kt_converge_s"],
                        kt_rel_err=f["kt_rel_err"],
                        false_cuts=f["false_cuts"],
                    )
                if source == "estimate":
                    ax.plot(tr["t_s"], kt, color=f"C{m}", lw=0.9, label=f"{method} RLS")
                    if m == 0:
                        for c in tid.cuts:
                            ax.axvline(c, color="r", lw=0.8, alpha=0.7)
        ax.axvline(PULL_START, color="0.5", ls=":", lw=0.8)
        ax.set_ylim(0, 2.5 * float(np.nanmax(true_kt(case, tr["t_s"], tr["dp_true_mm"], False))))
        ax.set_title(r["label"], fontsize=9)
        ax.set_ylabel("k_t (N/mm)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    for ax in axes[-1]:
        ax.set_xlabel("time (s); dotted: the pull starts")
    fig.suptitle(
        f"Online identification of the tangent k_t from the observer's estimates\n({controller} "
        "in the loop; red: cuts detected by the default, viscoelastic regression)"
    )
    fig.savefig(out / "identification_kt.png", dpi=100)
    per = methods[f"{METHODS[0]}/estimate"]  # the default, under the first round's keys
    summary["presets"] = per
    summary["methods"] = methods
    lines = [
        "k_t of the elastic tangent: converged = s of pulling until it stays within 10 %; "
        "rel. error = median from then (or over the pull); on the estimates (the observer's, "
        "what the controller has) and on the plant's true signals (perfect sensing); the "
        f"prior: the nominal k_t, c_t {100 * PRIOR_ERROR:+.0f} %.",
        "",
        "| preset | regression | input | k_t converged (s) | k_t rel. error | "
        "cut detected after (s) | false cuts |",
        "|---|---|---|---|---|---|---|",
    ]
    for key, rows in methods.items():
        method, source = key.split("/")
        for case, v in rows.items():
            conv = "-" if v.get("kt_converge_s") is None else f"{v['kt_converge_s']:.2f}"
            det = "-" if v.get("cut_detect_s") is None else f"{v['cut_detect_s']:.2f}"
            lines.append(
                f"| {case} | {method} | {source} | {conv} | "
                f"{v.get('kt_rel_err', float('nan')):.3f} | {det} | {v.get('false_cuts')} |"
            )
    write_outputs(out, summary, "\n".join(lines) + "\n", f"identification ({controller})")
    return summary


STUDY = RunStudy(
    "identification",
    "Online tissue identification (RLS, cut detection)",
    specs,
    summarize,
    own_table=True,
    own_presets="bench_kv, bench, chicken, beef",
)
