"""The summary at the end of a single run: errors over the whole run and per phase of the
profile, the true peaks, fallbacks and the tissue's outcome; printed and in ``summary.json``."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

#: a segment of the profile shorter than this is an edge (a step's 1 ms), not a phase, s
MIN_PHASE_S = 0.05


def phases(meta_reference: dict | None, duration_s: float) -> list[tuple[str, float, float]]:
    """The profile's phases, from the log's description of its reference: each segment
    between the knots of a piecewise-linear profile (a ramp of a target, or a hold); a
    scaled profile's are its inner one's; any other reference is one phase, the run."""
    ref = meta_reference or {}
    while ref.get("type") == "Scaled":
        ref = ref.get("inner") or {}
    if ref.get("type") != "PiecewiseLinear":
        return [("run", 0.0, duration_s)]
    t, fg, fp = ref["times_s"], ref["Fg_N"], ref["Fp_N"]
    out, stepped = [], []
    for i in range(len(t) - 1):
        t0, t1 = float(t[i]), min(float(t[i + 1]), duration_s)
        moving = [n for n, c in (("F_g*", fg), ("F_p*", fp)) if abs(c[i + 1] - c[i]) > 1e-12]
        if t0 >= duration_s:
            break
        if t1 - t0 < MIN_PHASE_S:  # a step's edge: the next phase is its response
            stepped += moving
            continue
        name = " and ".join(f"{n} ramp" for n in moving) or "hold"
        if stepped:
            name = " and ".join(f"{n} step" for n in stepped) + " response"
            stepped = []
        out.append((name, t0, t1))
    if t[-1] < duration_s - MIN_PHASE_S:
        out.append(("hold", float(t[-1]), duration_s))
    return out or [("run", 0.0, duration_s)]


def run_summary(log, out: Path) -> tuple[dict[str, Any], list[str]]:
    """The run's summary (also written to ``out/summary.json``) and its printed lines."""
    import numpy as np

    from traction.metrics import run_metrics, solver_steps, tissue_outcomes

    m = run_metrics(log.columns)
    lost = tissue_outcomes(log.events)
    peaks = {}
    for f in ("Fg", "Fp"):
        col = np.asarray(log[f"{f}_true_N"], dtype=float)
        peaks[f"{f}_true_max_N"] = float(np.nanmax(col)) if np.isfinite(col).any() else None
    t = np.asarray(log["t_s"], dtype=float)
    end = float(t[-1]) + float(log.meta.get("period_s", 0.0)) if len(t) else 0.0
    per_phase = []
    for name, t0, t1 in phases(log.meta.get("reference"), end):
        pm = run_metrics(log.columns, t0, t1)
        per_phase.append(
            {"phase": name, "t_from_s": t0, "t_to_s": t1, "Fg": pm["Fg"], "Fp": pm["Fp"]}
        )
    summary = {
        **m,
        **peaks,
        **solver_steps(log["ctrl_status"]),
        **lost,
        "events": len(log.events),
        "status": log.meta.get("status"),
        "phases": per_phase,
    }
    (out / "summary.json").write_text(json.dumps(_finite(summary), indent=2) + "\n")
    lines = ["errors over the run (N; tracking = F* - F^e, true = F* - F_true):"]
    for f, name in (("Fg", "F_g"), ("Fp", "F_p")):
        tr, tt = m[f]["tracking"], m[f].get("tracking_true")
        line = f"  {name}: tracking rms/max {_f(tr['rms'])}/{_f(tr['max'])}"
        if tt and tt["rms"] is not None:
            line += f", true rms/max {_f(tt['rms'])}/{_f(tt['max'])}"
        lines.append(line)
    if len(per_phase) > 1:
        lines.append("  per phase, rms (true in brackets):")
        for p in per_phase:
            parts = []
            for f, name in (("Fg", "F_g"), ("Fp", "F_p")):
                tr, tt = p[f]["tracking"], p[f].get("tracking_true")
                true = f" ({_f(tt['rms'])})" if tt and tt["rms"] is not None else ""
                parts.append(f"{name} {_f(tr['rms'])}{true}")
            span = f"{p['t_from_s']:g}-{p['t_to_s']:g} s"
            lines.append(f"    {span:>12} {p['phase']:<20} {', '.join(parts)}")
    lost_text = ", ".join(f"{k} {v}" for k, v in lost.items())
    peak_text = ", ".join(
        f"true {f} max {v:.3f} N"
        for f, v in (("F_g", peaks["Fg_true_max_N"]), ("F_p", peaks["Fp_true_max_N"]))
        if v is not None
    )
    lines.append(
        f"  {peak_text + '; ' if peak_text else ''}fallback steps {summary['fallback_steps']}; "
        f"tissue: {lost_text} -> {out / 'summary.json'}"
    )
    return summary, lines


def _finite(v: Any) -> Any:
    """JSON without NaN or Infinity (not valid JSON): None in their place."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_finite(x) for x in v]
    return v


def _f(v) -> str:
    return "-" if v is None else f"{v:.4f}"
