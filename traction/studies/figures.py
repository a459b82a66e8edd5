"""Figures like the paper's: forces over time per run, and error box plots."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from traction.metrics import window_mask
from traction.plotting import subplots

LABELS = {"Fg": "$F_g$ (N)", "Fp": "$F_p$ (N)"}


def _plot_forces(ax, tr: dict[str, np.ndarray], ch: str, truth: bool = False) -> None:
    t = tr["t_s"]
    ax.plot(t, tr[f"{ch}_target_N"], "k--", lw=1.0, label="target")
    ax.plot(t, tr[f"{ch}_est_N"], color="C0", lw=0.9, label="estimate")
    if np.isfinite(tr[f"{ch}_ref_N"]).any():
        ax.plot(t, tr[f"{ch}_ref_N"], color="C2", lw=0.7, alpha=0.8, label="reference")
    if truth:
        ax.plot(t, tr[f"{ch}_true_N"], color="C3", lw=0.7, alpha=0.8, label="truth")
    ax.grid(alpha=0.3)


def _default_col(r: dict[str, Any]):
    return r["freq_hz"] if r["freq_hz"] is not None else r["seed"]


def hz(f: float) -> str:
    """A frequency as the paper writes it: 1/30 Hz where its period is a whole number."""
    period = 1.0 / f
    if abs(period - round(period)) < 1e-6 * period and round(period) > 1:
        return f"1/{round(period)} Hz"
    return f"{f:.4g} Hz"


def _default_col_label(r: dict[str, Any], key) -> str:
    return f"f = {hz(key)}" if r["freq_hz"] is not None else f"seed {key}"


def _plot_errors(ax, tr: dict[str, np.ndarray], ch: str, truth: bool) -> None:
    """The error under a force panel: where target, estimate and truth coincide above, their
    differences still show here."""
    t, target = tr["t_s"], tr[f"{ch}_target_N"]
    ax.plot(t, target - tr[f"{ch}_est_N"], color="C0", lw=0.8, label="target - estimate")
    if truth:
        ax.plot(t, target - tr[f"{ch}_true_N"], color="C3", lw=0.8, label="target - truth")
    elif np.isfinite(tr[f"{ch}_ref_N"]).any():
        ax.plot(t, target - tr[f"{ch}_ref_N"], color="C2", lw=0.8, label="target - reference")
    ax.axhline(0.0, color="k", lw=0.6)
    ax.grid(alpha=0.3)


def grid_figure(
    results: Sequence[dict[str, Any]],
    ch: str,
    path: Path | None,
    title: str,
    truth: bool = False,
    col=_default_col,
    col_label=_default_col_label,
):
    """Rows: theta, each a force panel over its error panel; columns: ``col(run)``
    (frequency, else seed); one run per panel, time shared down a column; one legend."""
    thetas = sorted({r["theta_deg"] for r in results})
    cols = sorted({col(r) for r in results})
    fig, axes = subplots(
        2 * len(thetas),
        len(cols),
        figsize=(4 * len(cols), 3.4 * len(thetas) + 0.6),
        squeeze=False,
        sharex="col",
        gridspec_kw={"height_ratios": [2, 1] * len(thetas)},
        constrained_layout=True,
    )
    for r in results:
        key = col(r)
        i, j = 2 * thetas.index(r["theta_deg"]), cols.index(key)
        _plot_forces(axes[i][j], r["trace"], ch, truth)
        _plot_errors(axes[i + 1][j], r["trace"], ch, truth)
        axes[i][j].set_title(f"theta = {r['theta_deg']:.0f} deg, {col_label(r, key)}", fontsize=9)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    for k in range(len(thetas)):
        axes[2 * k][0].set_ylabel(LABELS[ch])
        axes[2 * k + 1][0].set_ylabel("error (N)")
    handles, labels = [], []
    for ax in (axes[0][0], axes[1][0]):
        h, lab = ax.get_legend_handles_labels()
        handles += h
        labels += lab
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=8)
    fig.suptitle(title)
    if path is None:  # for inspection (tests)
        return fig
    fig.savefig(path, dpi=100)
    return None


def error_boxplot(
    results: Sequence[dict[str, Any]],
    channels: Sequence[str],
    path: Path,
    title: str,
    window: tuple[float | None, float | None] = (None, None),
    kind: str = "tracking",
    group=None,
) -> None:
    """Box plot of the per-sample error (tracking F* - F^e, estimation F^e - F^r, or
    ``tracking_true`` F* - F_true) per run, or per ``group(run)`` with the runs' samples pooled
    (repeats that differ only by seed say more together than as near-identical boxes)."""
    fig, axes = subplots(
        1,
        len(channels),
        figsize=(max(6, 0.6 * len(results)) * len(channels) / max(1, len(channels) - 0.3), 4),
        squeeze=False,
        constrained_layout=True,
    )
    for ax, ch in zip(axes[0], channels, strict=True):
        pooled: dict[str, list[np.ndarray]] = {}
        for r in results:
            tr = r["trace"]
            m = window_mask(tr["t_s"], *window)
            if kind == "tracking":
                e = tr[f"{ch}_target_N"][m] - tr[f"{ch}_est_N"][m]
            elif kind == "tracking_true":
                e = tr[f"{ch}_target_N"][m] - tr[f"{ch}_true_N"][m]
            else:
                e = tr[f"{ch}_est_N"][m] - tr[f"{ch}_ref_N"][m]
            key = r["label"] if group is None else group(r)
            pooled.setdefault(key, []).append(e[np.isfinite(e)])
        names = list(pooled)
        data = [np.concatenate(v) for v in pooled.values()]
        ax.boxplot(data, showfliers=False)
        ax.set_xticks(
            range(1, len(names) + 1), names, rotation=70 if group is None else 0, fontsize=7
        )
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_ylabel(f"{kind.replace('_', ' ')} error of {LABELS[ch]}")
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle(title)
    fig.savefig(path, dpi=100)
