"""Error metrics of the paper's appendix: per run and worst case over runs.

Per run, for F_g and F_p: mean absolute, RMS and max absolute of
``tracking = F* - F^e`` and ``estimation = F^e - F^r`` over a time window (the paper's), and
``tracking_true = F* - F_true`` where the plant knows the truth (simulation): controllers
that bring their own estimators are compared on it too, whatever their estimate says. The
worst case over runs takes, for each force, kind and statistic separately, the largest value
of any run (so the worst mean and the worst max may come from different runs, as in the
paper's tables).
Missing data (no reference sensor) gives ``None``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

STATS = ("mean", "rms", "max")
KINDS = ("tracking", "estimation", "tracking_true")
FORCES = ("Fg", "Fp")


def error_stats(err: np.ndarray) -> dict[str, float | None]:
    """Mean absolute, RMS and max absolute of the finite values of ``err`` (None if none)."""
    e = np.asarray(err, dtype=float)
    e = e[np.isfinite(e)]
    if e.size == 0:
        return dict.fromkeys(STATS)
    return {
        "mean": float(np.mean(np.abs(e))),
        "rms": float(np.sqrt(np.mean(e * e))),
        "max": float(np.max(np.abs(e))),
    }


def window_mask(t: np.ndarray, t_from: float | None = None, t_to: float | None = None):
    m = np.ones_like(t, dtype=bool)
    if t_from is not None:
        m &= t >= t_from - 1e-9
    if t_to is not None:
        m &= t <= t_to + 1e-9
    return m


def run_metrics(
    columns: Mapping[str, np.ndarray], t_from: float | None = None, t_to: float | None = None
) -> dict[str, dict[str, dict[str, float | None]]]:
    """Tracking and estimation statistics for F_g and F_p of one run's log columns."""
    m = window_mask(np.asarray(columns["t_s"]), t_from, t_to)
    out: dict[str, dict[str, dict[str, float | None]]] = {}
    for f in FORCES:
        target, est, ref = (np.asarray(columns[f"{f}_{k}_N"])[m] for k in ("target", "est", "ref"))
        out[f] = {"tracking": error_stats(target - est), "estimation": error_stats(est - ref)}
        if f"{f}_true_N" in columns:
            out[f]["tracking_true"] = error_stats(target - np.asarray(columns[f"{f}_true_N"])[m])
    return out


def worst_case(runs: Iterable[Mapping[str, Any]]) -> dict[str, dict[str, dict[str, float | None]]]:
    """Largest value over runs of every (force, kind, statistic); None where no run has one."""
    runs = list(runs)
    out: dict[str, dict[str, dict[str, float | None]]] = {}
    for f in FORCES:
        out[f] = {}
        for k in KINDS:
            if not any(k in r[f] for r in runs):
                continue
            out[f][k] = {}
            for s in STATS:
                vals = [r[f][k][s] for r in runs if k in r[f] and r[f][k][s] is not None]
                vals = [v for v in vals if math.isfinite(v)]
                out[f][k][s] = max(vals) if vals else None
    return out


def rise_time(t: np.ndarray, y: np.ndarray, t_step: float, y_final: float) -> float | None:
    """10-90 % rise time of ``y`` after a step at ``t_step`` towards ``y_final``.

    The start level is ``y`` at the step; None if the 90 % level is never reached.
    """
    t, y = np.asarray(t), np.asarray(y)
    i0 = int(np.searchsorted(t, t_step - 1e-9))
    y0 = y[i0]
    span = y_final - y0
    if span == 0:
        return None
    frac = (y[i0:] - y0) / span
    hit10 = np.flatnonzero(frac >= 0.1)
    hit90 = np.flatnonzero(frac >= 0.9)
    if hit10.size == 0 or hit90.size == 0:
        return None
    return float(t[i0 + hit90[0]] - t[i0 + hit10[0]])


def solver_steps(status) -> dict[str, int]:
    """Fallback steps (any non-zero controller status but 3) and re-solved steps (3: the
    MPC's own answer after its check made it re-solve, counted apart, not a fallback)."""
    status = np.asarray(status)
    return {
        "fallback_steps": int(np.sum((status != 0) & (status != 3))),
        "resolved_steps": int(np.sum(status == 3)),
    }


#: the plant's grasp events that mean the tissue was lost or damaged
#: (traction/plant/sim/simulated.py)
TISSUE_EVENTS = {"slip": "slips", "split": "splits", "break": "breaks"}


def tissue_outcomes(events) -> dict[str, int]:
    """How often the tissue slipped, split or broke in a run (the simulated plant's events;
    a run with any of them lost or damaged the tissue, whatever its errors say)."""
    out = {key: 0 for key in TISSUE_EVENTS.values()}
    for e in events:
        if e.source == "plant" and e.kind in TISSUE_EVENTS:
            out[TISSUE_EVENTS[e.kind]] += 1
    return out
