"""Figures of a run: forces (target, estimate, reference sensor, truth), commands, drivers."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

GRASP_EVENTS = ("slip", "break", "split")


def plot_run(log, path: str | Path | None = None, title: str | None = None):
    """Four stacked panels sharing time; grasp events marked. Saves to ``path`` if given."""
    c = log.columns
    t = c["t_s"]
    fig, ax = plt.subplots(4, 1, figsize=(9, 10), sharex=True, constrained_layout=True)
    for a, ch, label in (
        (ax[0], "Fg", "grasping force $F_g$"),
        (ax[1], "Fp", "pulling force $F_p$"),
    ):
        a.plot(t, c[f"{ch}_target_N"], "k--", lw=1.2, label="target")
        a.plot(t, c[f"{ch}_est_N"], color="C0", lw=1.0, label="estimate")
        if np.isfinite(c[f"{ch}_ref_N"]).any():
            a.plot(t, c[f"{ch}_ref_N"], color="C2", lw=0.8, alpha=0.8, label="reference sensor")
        if np.isfinite(c[f"{ch}_true_N"]).any():
            a.plot(t, c[f"{ch}_true_N"], color="C3", lw=0.8, alpha=0.8, label="truth")
        a.set_ylabel(f"{label} (N)")
        a.legend(loc="best", fontsize=8)
        a.grid(alpha=0.3)
    for i, color in ((1, "C0"), (2, "C1")):
        ax[2].plot(t, c[f"u{i}_mm_s"], color=color, lw=0.8, alpha=0.6, label=f"$u_{i}$ requested")
        ax[2].plot(
            t, c[f"u{i}_applied_mm_s"], color=color, lw=1.2, ls=":", label=f"$u_{i}$ applied"
        )
    ax[2].set_ylabel("driver velocity (mm/s)")
    ax[2].legend(loc="best", fontsize=8, ncol=2)
    ax[2].grid(alpha=0.3)
    ax[3].plot(t, c["dl_mm"], label="$d_l$ lower driver")
    ax[3].plot(t, c["du_mm"], label="$d_u$ upper driver")
    ax[3].plot(t, c["ts_mm"], label="$t_s$ camera", lw=0.8)
    ax[3].set_ylabel("displacement (mm)")
    ax[3].set_xlabel("time (s)")
    ax[3].legend(loc="best", fontsize=8)
    ax[3].grid(alpha=0.3)
    for e in log.events:
        if e.kind in GRASP_EVENTS:
            for a in ax:
                a.axvline(e.time_s, color="r", lw=0.8, alpha=0.6)
            ax[0].annotate(e.kind, (e.time_s, ax[0].get_ylim()[1]), fontsize=8, color="r", va="top")
    meta = log.meta
    ctrl = meta.get("controller", {})
    ctrl = ctrl.get("controller", ctrl) if isinstance(ctrl, dict) else ctrl
    fig.suptitle(
        title or f"{meta.get('profile', '')} run, controller {ctrl}, seed {meta.get('seed')}"
    )
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig
