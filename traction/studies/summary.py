"""A study's summary from its runs' results: per-run entries, the common summary (worst case,
limits, tissue outcomes), Markdown tables and the files ``summary.json`` and ``table.md``."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from traction.control.pairs import parse_pair
from traction.deprecation import moved_names
from traction.metrics import TISSUE_EVENTS, worst_case
from traction.runlog import _jsonable


def tissue_lost(entry: dict[str, Any]) -> bool:
    return any(entry.get(key, 0) for key in TISSUE_EVENTS.values())


def run_entry(result: dict[str, Any], **extra: Any) -> dict[str, Any]:
    entry = {
        **result["limits"],
        "label": result["label"],
        "theta_deg": result["theta_deg"],
        "seed": result["seed"],
        **({"freq_hz": result["freq_hz"]} if result["freq_hz"] is not None else {}),
        "Fg": result["metrics"]["Fg"],
        "Fp": result["metrics"]["Fp"],
        **({"Fp_scale": result["extra"]["Fp_scale"]} if "Fp_scale" in result["extra"] else {}),
        **extra,
    }
    return entry


def base_summary(study: str, controller: str, entries: list[dict[str, Any]]) -> dict[str, Any]:
    """The common summary; ``controller`` may be a pair, recorded as its parsed parts
    (``"controller"``, ``"estimator"``) so a reader knows what ran."""
    ctrl, est = parse_pair(controller)
    return {
        "study": study,
        "controller": ctrl,
        "estimator": est,
        "runs": entries,
        "worst": worst_case(entries),
        "limits": {
            "input_limit_violations": sum(e["input_limit_violations"] for e in entries),
            "move_limit_violations": sum(e["move_limit_violations"] for e in entries),
            "fallback_steps": sum(e["fallback_steps"] for e in entries),
            "resolved_steps": sum(e.get("resolved_steps", 0) for e in entries),
            **{k: sum(e.get(k, 0) for e in entries) for k in TISSUE_EVENTS.values()},
            "runs": len(entries),
            "runs_tissue_lost": sum(tissue_lost(e) for e in entries),
            "runs_with_fallback": sum(bool(e["fallback_steps"]) for e in entries),
            "supervisor_reactions": sum(e.get("supervisor_reactions", 0) for e in entries),
            # the targets' F_p scale on a weaker tissue (fit_to_grip); 1 = as specified
            "Fp_scale_min": min((e.get("Fp_scale", 1.0) for e in entries), default=1.0),
            "Fg_true_max_N": max(e["Fg_true_max_N"] for e in entries),
            "Fp_true_max_N": max(e["Fp_true_max_N"] for e in entries),
        },
    }


def fmt(v: Any, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def metrics_table(summary: dict[str, Any], extra_cols: Sequence[tuple[str, str]] = ()) -> str:
    """Markdown table: one row per run plus the worst case, errors in N."""
    head = ["run", "theta (deg)", "f (Hz)", "seed"]
    cols = []
    for f in ("Fg", "Fp"):
        for s in ("mean", "rms", "max"):
            cols.append((f, "tracking", s))
        cols.append((f, "estimation", "rms"))
    head += [f"{f} {k[:5]}. {s}" for f, k, s in cols] + [name for name, _ in extra_cols]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in summary["runs"]:
        row = [r["label"], fmt(r["theta_deg"], 0), fmt(r.get("freq_hz"), 4), str(r["seed"])]
        row += [fmt(r[f][k][s]) for f, k, s in cols]
        row += [fmt(r.get(key)) for _, key in extra_cols]
        lines.append("| " + " | ".join(row) + " |")
    w = summary["worst"]
    row = ["**worst**", "", "", ""] + [f"**{fmt(w[f][k][s])}**" for f, k, s in cols]
    row += [f"**{fmt(summary.get('worst_' + key))}**" for _, key in extra_cols]
    lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def write_outputs(out: Path, summary: dict[str, Any], table_md: str, title: str) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(_jsonable(summary), indent=2) + "\n")
    (out / "table.md").write_text(f"# {title}\n\n{table_md}")


def _f(v) -> str:
    return "-" if v is None else f"{v:.4f}"


def worst_lines(summary: dict[str, Any]) -> list[str]:
    """The worst case and the runs' outcomes, as ``traction study NAME`` prints them."""
    w = summary["worst"]
    out = []
    for f in ("Fg", "Fp"):
        t, e = w[f]["tracking"], w[f]["estimation"]
        out.append(
            f"  worst {f}: tracking mean/rms/max = {_f(t['mean'])}/{_f(t['rms'])}/"
            f"{_f(t['max'])} N, estimation rms = {_f(e['rms'])} N"
        )
    lim = summary.get("limits", {})
    if "runs_tissue_lost" in lim:
        out.append(
            f"  outcomes: {lim['runs']} runs, tissue lost in {lim['runs_tissue_lost']} "
            f"(slips {lim['slips']}, splits {lim['splits']}, breaks {lim['breaks']}), "
            f"fallback steps {lim['fallback_steps']} in {lim['runs_with_fallback']} runs, "
            f"supervisor reactions {lim.get('supervisor_reactions', 0)}"
        )
        if lim.get("Fp_scale_min", 1.0) < 1.0:
            out.append(
                f"  F_p targets scaled by as little as {lim['Fp_scale_min']:.3f} to stay within "
                "half the tissue's grip (studies.base.fit_to_grip)"
            )
    return out


def finite(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    return x[np.isfinite(x)]


#: names this module re-exported before issue 28, and where they live (deprecated here)
_MOVED = {
    "solver_steps": "traction.metrics",
    "tissue_outcomes": "traction.metrics",
}


__getattr__ = moved_names(__name__, _MOVED)
