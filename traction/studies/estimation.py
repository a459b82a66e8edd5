"""Estimators compared on the same data: the paper's (latest frame held) and the observer.

The loop runs the 1/10 Hz pull sinusoid (theta 10, 30, 50 deg) and the traction profile
(theta 30 deg) with the controller and its own estimator; then every estimator is replayed on
the *same* recorded measurements and scored against the simulation's truth: RMS and max of
F^e - F_true for F_p and F_g, and the delay (the shift of the truth that best explains the
estimate, 0-300 ms in 10 ms steps). Errors over the pull phase (from 5 s; 8 s for traction).
``summary.json["estimators"]`` holds the 1/10 Hz pull sinusoid's figures, worst over theta.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from traction.control.modes import ModeSchedule
from traction.estimation import make_estimator
from traction.plant import preset
from traction.plotting import subplots
from traction.reference import traction_profile
from traction.runlog import measurements
from traction.studies.base import RunSpec
from traction.studies.protocol import RunStudy
from traction.studies.pull import PULL_START_S, pull_reference
from traction.studies.summary import base_summary, run_entry, write_outputs

ESTIMATORS = ("paper", "observer")
MAX_LAG_S = 0.3


def specs(
    controller: str,
    out_dir: str | None = None,
    thetas=(10.0, 30.0, 50.0),
    periods: float = 2.0,
    seed: int = 1,
) -> list[RunSpec]:
    out = [
        RunSpec(
            study="estimation",
            controller=controller,
            label=f"pull_th{th:g}",
            theta_deg=float(th),
            seed=seed,
            reference=pull_reference(0.1, periods),
            schedule=ModeSchedule([(0.0, "grasp"), (PULL_START_S, "pull")]),
            duration_s=PULL_START_S + periods / 0.1,
            window=(PULL_START_S, None),
            freq_hz=0.1,
            out_dir=out_dir,
            extra={"case": "pull", "from_s": PULL_START_S},
        )
        for th in thetas
    ]
    out.append(
        RunSpec(
            study="estimation",
            controller=controller,
            label="traction_th30",
            theta_deg=30.0,
            seed=seed,
            reference=traction_profile(),
            schedule=ModeSchedule.constant("joint"),
            duration_s=25.0,
            window=(8.0, None),
            out_dir=out_dir,
            extra={"case": "traction", "from_s": 8.0},
        )
    )
    return out


def delay(t: np.ndarray, est: np.ndarray, true: np.ndarray, dt: float) -> float:
    """The lag (s) of the truth that best explains the estimate: least RMS of the residual
    of est ~ a true(t - lag) + b, so that a calibration's gain and offset (the hard bench's)
    are not mistaken for a lag."""
    best, best_lag = np.inf, 0.0
    n = len(t)
    for k in range(int(round(MAX_LAG_S / dt)) + 1):
        y, x = est[k:], true[: n - k]
        ok = np.isfinite(y) & np.isfinite(x)
        if ok.sum() < 3:
            continue
        A = np.column_stack([x[ok], np.ones(int(ok.sum()))])
        coef, *_ = np.linalg.lstsq(A, y[ok], rcond=None)
        e = y[ok] - A @ coef
        r = float(np.sqrt(np.mean(e**2)))
        if r < best:
            best, best_lag = r, k * dt
    return best_lag


def score(result: dict, name: str) -> dict:
    """Replay estimator ``name`` on the run's measurements; errors against the truth."""
    tr = result["trace"]
    theta = result["theta_deg"]
    params = preset("bench").forceps.with_(theta_deg=theta)
    est = make_estimator(name, params)
    est.reset()
    ests = [est.update(m) for m in measurements(tr)]
    t = tr["t_s"]
    m = t >= result["extra"]["from_s"] - 1e-9
    dt = float(t[1] - t[0])
    out = {}
    for ch in ("Fp", "Fg"):
        e_val = np.array([getattr(x, f"{ch}_N") for x in ests])
        err = (e_val - tr[f"{ch}_true_N"])[m]
        out[ch] = {
            "rms": float(np.sqrt(np.mean(err**2))),
            "max": float(np.abs(err).max()),
            "delay_s": delay(t[m], e_val[m], tr[f"{ch}_true_N"][m], dt),
        }
    out["_series"] = {ch: np.array([getattr(x, f"{ch}_N") for x in ests]) for ch in ("Fp", "Fg")}
    return out


def summarize(controller: str, results: list[dict], out: Path) -> dict:
    summary = base_summary("estimation", controller, [run_entry(r) for r in results])
    scored = {r["label"]: {n: score(r, n) for n in ESTIMATORS} for r in results}
    summary["by_run"] = {
        lab: {n: {k: v for k, v in sc.items() if k != "_series"} for n, sc in per.items()}
        for lab, per in scored.items()
    }
    pulls = [lab for lab in scored if lab.startswith("pull")]
    summary["estimators"] = {
        n: {
            ch: {
                stat: max(scored[lab][n][ch][stat] for lab in pulls)
                for stat in ("rms", "max", "delay_s")
            }
            for ch in ("Fp", "Fg")
        }
        for n in ESTIMATORS
    }
    e = summary["estimators"]
    summary["observer_over_paper_Fp_rms"] = e["observer"]["Fp"]["rms"] / e["paper"]["Fp"]["rms"]
    lines = [
        "| run | estimator | F_p RMS (N) | F_p max (N) | F_p delay (s) | F_g RMS (N) | "
        "F_g max (N) | F_g delay (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for lab, per in summary["by_run"].items():
        for n, sc in per.items():
            lines.append(
                f"| {lab} | {n} | {sc['Fp']['rms']:.4f} | {sc['Fp']['max']:.4f} | "
                f"{sc['Fp']['delay_s']:.3f} | {sc['Fg']['rms']:.5f} | "
                f"{sc['Fg']['max']:.5f} | {sc['Fg']['delay_s']:.3f} |"
            )
    table = "\n".join(lines) + (
        f"\n\n1/10 Hz pull, worst over theta: observer / paper F_p RMS = "
        f"{summary['observer_over_paper_Fp_rms']:.3f}\n"
    )
    write_outputs(out, summary, table, f"estimation study (loop controller {controller})")
    r = next(x for x in results if x["label"] == "pull_th30")
    tr = r["trace"]
    fig, ax = subplots(2, 1, figsize=(9, 6), sharex=True, constrained_layout=True)
    ax[0].plot(tr["t_s"], tr["Fp_true_N"], "k", lw=1.2, label="truth")
    for n in ESTIMATORS:
        ax[0].plot(tr["t_s"], scored["pull_th30"][n]["_series"]["Fp"], lw=0.8, label=n)
        ax[1].plot(
            tr["t_s"],
            scored["pull_th30"][n]["_series"]["Fp"] - tr["Fp_true_N"],
            lw=0.7,
            label=f"{n} - truth",
        )
    ax[0].set_ylabel("$F_p$ (N)")
    ax[1].set_ylabel("estimation error (N)")
    ax[1].set_xlabel("time (s)")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle("F_p estimates on the same measurements, 1/10 Hz pull, theta 30 deg")
    fig.savefig(out / "estimation_Fp.png", dpi=100)
    return summary


def side_by_side(summaries: dict[str, dict]) -> str:
    """The estimators in one table: per pair whose loop recorded the measurements, each
    estimator's F_p and F_g error against the truth (RMS, max, delay), 1/10 Hz pull, worst
    over theta; and the observer's F_p RMS over the paper estimator's."""
    head = ["recorded with", *(f"{e}: F_p RMS / max (N), delay (s)" for e in ESTIMATORS)]
    head += [f"{e}: F_g RMS (N)" for e in ESTIMATORS] + ["observer / paper, F_p RMS"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for pair, s in summaries.items():
        est = s.get("estimators", {})
        row = [pair]
        for e in ESTIMATORS:
            f = est.get(e, {}).get("Fp", {})
            row.append(f"{_n(f.get('rms'))} / {_n(f.get('max'))}, {_n(f.get('delay_s'), 2)}")
        row += [_n(est.get(e, {}).get("Fg", {}).get("rms")) for e in ESTIMATORS]
        row.append(_n(s.get("observer_over_paper_Fp_rms"), 3))
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def _n(v, digits: int = 4) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


class EstimationStudy(RunStudy):
    def report(self, summary: dict[str, dict], out: Path) -> str:
        return "\n".join(
            [
                "## Estimators side by side (the same measurements, scored against the truth)",
                "",
                side_by_side(summary),
                "",
                "Each row replays both estimators on the measurements its pair's loop recorded; "
                "the estimators' own tables per pair follow in the estimation section below.",
            ]
        )


STUDY = EstimationStudy(
    "estimation",
    "Estimators on the same data (paper vs observer)",
    specs,
    summarize,
    own_table=True,
    report_order=25,
)
