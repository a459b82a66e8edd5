"""The robustness study's figures: a box per pair for each figure metric (the draws as dots),
and the metrics' empirical CDFs per pair."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from traction.plotting import subplots

FIGURE_METRICS = (
    ("Fp_track_true_rms_N", "true $F_p$ tracking RMS (N)"),
    ("Fg_track_true_max_N", "true $F_g$ tracking max error (N)"),
    ("Fp_est_err_rms_N", "$F_p$ estimation error RMS (N)"),
    ("Fg_est_err_rms_N", "$F_g$ estimation error RMS (N)"),
)


def _values(summary: dict[str, Any], pair: str, key: str) -> np.ndarray:
    x = [e[key] for e in summary["runs"] if e["pair"] == pair and e[key] is not None]
    x = np.asarray(x, dtype=float)
    return x[np.isfinite(x)]


def plot_boxes(summary: dict[str, Any], path: Path) -> None:
    """A box per pair for each figure metric, the draws as dots."""
    pairs = list(summary["pairs"])
    fig, axes = subplots(
        1,
        len(FIGURE_METRICS),
        figsize=(max(3.2, 1.3 * len(pairs)) * len(FIGURE_METRICS), 4),
        squeeze=False,
        constrained_layout=True,
    )
    rng = np.random.default_rng(0)  # jitter of the dots only
    for ax, (key, label) in zip(axes[0], FIGURE_METRICS, strict=True):
        data = [_values(summary, p, key) for p in pairs]
        ax.boxplot(data, showfliers=False, whis=(5, 95))
        for j, x in enumerate(data, start=1):
            ax.plot(j + rng.uniform(-0.12, 0.12, x.size), x, ".", color="C0", ms=3, alpha=0.6)
        ax.set_xticks(range(1, len(pairs) + 1), pairs, rotation=20, fontsize=8)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle(
        f"Robustness over {summary['draws']} draws (whiskers p5-p95, pulling phase, "
        f"preset {summary['preset']})"
    )
    fig.savefig(path, dpi=100)


def plot_ecdf(summary: dict[str, Any], path: Path) -> None:
    """Empirical CDFs per pair of each figure metric."""

    from matplotlib.ticker import MaxNLocator

    fig, axes = subplots(
        1, len(FIGURE_METRICS), figsize=(4 * len(FIGURE_METRICS), 3.6), squeeze=False,
        constrained_layout=True,
    )  # fmt: skip
    for ax, (key, label) in zip(axes[0], FIGURE_METRICS, strict=True):
        for j, pair in enumerate(summary["pairs"]):
            x = np.sort(_values(summary, pair, key))
            if x.size:
                y = np.arange(0, x.size + 1) / x.size
                ax.step(np.r_[x[0], x], y, where="post", color=f"C{j}", lw=1.2, label=pair)
        ax.axhline(0.95, color="k", lw=0.6, ls=":")
        ax.set_ylim(0.0, 1.02)
        ax.xaxis.set_major_locator(MaxNLocator(4))
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("fraction of draws")
    axes[0][0].legend(fontsize=7, loc="lower right")
    fig.suptitle(f"Robustness over {summary['draws']} draws: ECDF per pair (dotted: p95)")
    fig.savefig(path, dpi=100)
