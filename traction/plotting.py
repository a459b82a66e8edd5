"""Figures of a run: forces (target, estimate, reference sensor, truth), commands, drivers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

GRASP_EVENTS = ("slip", "break", "split")


def subplots(nrows: int = 1, ncols: int = 1, *, figsize=None, layout=None, **kw):
    """``(figure, axes)`` like ``pyplot.subplots``, but a bare :class:`~matplotlib.figure.Figure`
    outside pyplot: no backend is chosen or switched (a notebook keeps its own), no window
    opens, nothing stays registered once the figure is saved and dropped."""
    if kw.pop("constrained_layout", False):
        layout = "constrained"
    fig = Figure(figsize=figsize, layout=layout)
    return fig, fig.subplots(nrows, ncols, **kw)


def plot_run(log, path: str | Path | None = None, title: str | None = None):
    """Six stacked panels sharing time: each force with its error panel (target minus the
    estimate and minus the truth: where the lines coincide above, the errors still show),
    the drivers' commands (the applied velocity drawn only where it differs from the request:
    a clip, the supervisor's override), the displacements; grasp events marked."""
    c = log.columns
    t = c["t_s"]
    fig, ax = subplots(
        6,
        1,
        figsize=(9, 13),
        sharex=True,
        constrained_layout=True,
        gridspec_kw={"height_ratios": [2, 1, 2, 1, 1.5, 1.5]},
    )
    for a, ae, ch, label in (
        (ax[0], ax[1], "Fg", "grasping force $F_g$"),
        (ax[2], ax[3], "Fp", "pulling force $F_p$"),
    ):
        target = c[f"{ch}_target_N"]
        a.plot(t, target, "k--", lw=1.2, label="target")
        a.plot(t, c[f"{ch}_est_N"], color="C0", lw=1.0, label="estimate")
        if np.isfinite(c[f"{ch}_ref_N"]).any():
            a.plot(t, c[f"{ch}_ref_N"], color="C2", lw=0.8, alpha=0.8, label="reference sensor")
        ae.plot(t, target - c[f"{ch}_est_N"], color="C0", lw=0.8, label="target - estimate")
        if np.isfinite(c[f"{ch}_true_N"]).any():
            a.plot(t, c[f"{ch}_true_N"], color="C3", lw=0.8, alpha=0.8, label="truth")
            ae.plot(t, target - c[f"{ch}_true_N"], color="C3", lw=0.8, label="target - truth")
        ae.axhline(0.0, color="k", lw=0.6)
        a.set_ylabel(f"{label} (N)")
        ae.set_ylabel("error (N)")
        for x in (a, ae):
            x.legend(loc="upper left", fontsize=8, ncol=2)
            x.grid(alpha=0.3)
    for i, color in ((1, "C0"), (2, "C1")):
        req, app = np.asarray(c[f"u{i}_mm_s"]), np.asarray(c[f"u{i}_applied_mm_s"])
        ax[4].plot(t, req, color=color, lw=0.8, label=f"$u_{i}$ requested")
        differs = np.abs(app - req) > 1e-6
        if differs.any():
            ax[4].plot(
                t[differs],
                app[differs],
                "x",
                color=color,
                ms=3,
                label=f"$u_{i}$ applied, where it differs ({int(differs.sum())} periods)",
            )
    ax[4].set_ylabel("driver velocity (mm/s)")
    ax[4].legend(loc="upper left", fontsize=8, ncol=2)
    ax[4].grid(alpha=0.3)
    ax[5].plot(t, c["dl_mm"], label="$d_l$ lower driver")
    ax[5].plot(t, c["du_mm"], label="$d_u$ upper driver")
    ax[5].plot(t, c["ts_mm"], label="$t_s$ camera", lw=0.8)
    ax[5].set_ylabel("displacement (mm)")
    ax[5].set_xlabel("time (s)")
    ax[5].legend(loc="upper left", fontsize=8, ncol=3)
    ax[5].grid(alpha=0.3)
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
    return fig
