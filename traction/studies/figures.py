"""Figures like the paper's: forces over time per run, and error box plots."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from traction.metrics import window_mask  # noqa: E402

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


def _default_col_label(r: dict[str, Any], key) -> str:
    return f"f = {key:.4g} Hz" if r["freq_hz"] is not None else f"seed {key}"


def grid_figure(
    results: Sequence[dict[str, Any]],
    ch: str,
    path: Path,
    title: str,
    truth: bool = False,
    col=_default_col,
    col_label=_default_col_label,
) -> None:
    """Rows: theta; columns: ``col(run)`` (frequency, else seed); one run per panel."""
    thetas = sorted({r["theta_deg"] for r in results})
    cols = sorted({col(r) for r in results})
    fig, axes = plt.subplots(
        len(thetas),
        len(cols),
        figsize=(4 * len(cols), 2.6 * len(thetas)),
        squeeze=False,
        constrained_layout=True,
    )
    for r in results:
        key = col(r)
        ax = axes[thetas.index(r["theta_deg"])][cols.index(key)]
        _plot_forces(ax, r["trace"], ch, truth)
        sub = col_label(r, key)
        ax.set_title(f"theta = {r['theta_deg']:.0f} deg, {sub}", fontsize=9)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    for row in axes:
        row[0].set_ylabel(LABELS[ch])
    axes[0][0].legend(fontsize=7, loc="best")
    fig.suptitle(title)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def error_boxplot(
    results: Sequence[dict[str, Any]],
    channels: Sequence[str],
    path: Path,
    title: str,
    window: tuple[float | None, float | None] = (None, None),
    kind: str = "tracking",
) -> None:
    """Box plot of the per-sample error (tracking F* - F^e, or estimation F^e - F^r) per run."""
    fig, axes = plt.subplots(
        1,
        len(channels),
        figsize=(max(6, 0.6 * len(results)) * len(channels) / max(1, len(channels) - 0.3), 4),
        squeeze=False,
        constrained_layout=True,
    )
    for ax, ch in zip(axes[0], channels, strict=True):
        data, names = [], []
        for r in results:
            tr = r["trace"]
            m = window_mask(tr["t_s"], *window)
            if kind == "tracking":
                e = tr[f"{ch}_target_N"][m] - tr[f"{ch}_est_N"][m]
            else:
                e = tr[f"{ch}_est_N"][m] - tr[f"{ch}_ref_N"][m]
            data.append(e[np.isfinite(e)])
            names.append(r["label"])
        ax.boxplot(data, showfliers=False)
        ax.set_xticks(range(1, len(names) + 1), names, rotation=70, fontsize=7)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_ylabel(f"{kind} error of {LABELS[ch]}")
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle(title)
    fig.savefig(path, dpi=100)
    plt.close(fig)
