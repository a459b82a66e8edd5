"""The bench against the paper's hardware: the PID with the paper's estimator (``pid+paper``)
on the paper's grasp and pull experiments, each hardware figure beside the bench's.

The figures (../shared/SPEC.md, "Hardware figures to calibrate against"):

- grasp, 1/10 Hz, theta 50: max tracking error |F_g* - F_g^e| (paper 0.095 N);
- grasp: largest estimation error |F_g^e - F_g^r| over the runs (paper: below 0.06 N);
- pull, 1/10 Hz, theta 50: max tracking error |F_p* - F_p^e| (paper 0.4 N);
- pull: largest estimation error |F_p^e - F_p^r| over the runs (paper: below 0.16 N);
- pull at 1/30 Hz: grasp drift from coupling at theta 10, 30, 50 (paper 0.073, 0.096,
  0.116 N), read from the jaw pressure sensor F_g^r as on the hardware bench;
- the step responses (``traction study step``: rise time and displacement of both steps).

The departures are drawn per seed (forceps mismatch, calibration errors), so each figure is
measured over ``seeds`` forceps and the table gives the median (with the range); a figure is
``ok`` when the median is within ``TOLERANCE`` of the paper's (25 % for the step figures, as
since the first calibration). ``quick`` runs only the runs the headline figures come from
(and the estimation errors over those runs only): the test suite's check.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

import traction.studies.grasp as grasp
import traction.studies.pull as pull
import traction.studies.step as step
from traction.studies.base import RunSpec, run_specs
from traction.studies.protocol import Study
from traction.studies.summary import fmt, write_outputs
from traction.supervisor import CONDITIONS

#: events that make a run's figure untrustworthy: the supervisor stepping in (any reaction
#: but logging) and the tissue failing
TROUBLE = frozenset(k for k, v in CONDITIONS.items() if v != "log") | {"slip", "split", "break"}

TOLERANCE = 0.30
DEFAULT_SEEDS = 5
STEP_TOLERANCE = step.TOLERANCE
PAIR = "pid+paper"

#: (key, description, paper value, tolerance)
FIGURES = (
    (
        "grasp_track_max_N",
        "grasp 1/10 Hz, theta 50: max tracking error F_g* - F_g^e (N)",
        0.095,
        TOLERANCE,
    ),
    ("grasp_est_max_N", "grasp: largest estimation error F_g^e - F_g^r (N)", 0.06, TOLERANCE),
    (
        "pull_track_max_N",
        "pull 1/10 Hz, theta 50: max tracking error F_p* - F_p^e (N)",
        0.4,
        TOLERANCE,
    ),
    ("pull_est_max_N", "pull: largest estimation error F_p^e - F_p^r (N)", 0.16, TOLERANCE),
    ("drift_th10_N", "pull 1/30 Hz: F_g drift, theta 10 (N)", 0.073, TOLERANCE),
    ("drift_th30_N", "pull 1/30 Hz: F_g drift, theta 30 (N)", 0.096, TOLERANCE),
    ("drift_th50_N", "pull 1/30 Hz: F_g drift, theta 50 (N)", 0.116, TOLERANCE),
    ("step_Fg_rise_s", "F_g step 0.35 N: rise 10-90 % (s)", 1.5, STEP_TOLERANCE),
    ("step_Fg_mm", "F_g step: cable displacement (mm)", 1.6, STEP_TOLERANCE),
    ("step_Fp_rise_s", "F_p step 1.0 N: rise 10-90 % (s)", 0.5, STEP_TOLERANCE),
    ("step_Fp_mm", "F_p step: pulling distance (mm)", 4.0, STEP_TOLERANCE),
)
SLOW, FAST = grasp.FREQS[0], grasp.FREQS[-1]


def specs(
    controller: str = PAIR,
    out_dir: str | None = None,
    seeds: int = DEFAULT_SEEDS,
    preset: str = "bench",
    quick: bool = False,
) -> list[RunSpec]:
    """The grasp, pull and step runs of ``seeds`` forceps (seed 1..seeds)."""
    if not isinstance(seeds, int) or seeds < 1:
        raise ValueError(f"calibration: seeds = {seeds!r} must be a whole number >= 1")
    out: list[RunSpec] = []
    for seed in range(1, seeds + 1):
        if quick:
            g = grasp.specs(controller, None, thetas=(50.0,), freqs=(FAST,), seed=seed)
            p = pull.specs(controller, None, thetas=(50.0,), freqs=(FAST,), seed=seed)
            p += pull.specs(controller, None, thetas=(10.0, 30.0, 50.0), freqs=(SLOW,), seed=seed)
        else:
            g = grasp.specs(controller, None, seed=seed)
            p = pull.specs(controller, None, seed=seed)
        st = step.specs(controller, None, seed=seed)
        for kind, group in (("grasp", g), ("pull", p), ("step", st)):
            for s in group:
                out.append(
                    dataclasses.replace(
                        s,
                        preset=preset,
                        label=f"{kind}_{s.label}_s{seed}",
                        extra={**s.extra, "kind": kind, "preset": preset, "quick": quick},
                        out_dir=out_dir,
                    )
                )
    return out


def _drift_ref(trace: dict) -> float:
    """max |F_g^r - F_g^r(pull start)| over the pull phase (the jaw pressure sensor)."""
    t, fg = trace["t_s"], trace["Fg_ref_N"]
    i0 = int(np.searchsorted(t, pull.PULL_START_S - 1e-9))
    return float(np.nanmax(np.abs(fg[i0:] - fg[i0])))


def figures_of_seed(results: list[dict]) -> dict[str, float | None]:
    """The table's figures from one seed's runs."""
    f: dict[str, float | None] = {}
    grasp_runs = [r for r in results if r["extra"]["kind"] == "grasp"]
    pull_runs = [r for r in results if r["extra"]["kind"] == "pull"]
    step_runs = [r for r in results if r["extra"]["kind"] == "step"]

    def at(runs, th, fr):
        for r in runs:
            if r["theta_deg"] == th and abs(r["freq_hz"] - fr) < 1e-9:
                return r
        return None

    r = at(grasp_runs, 50.0, FAST)
    f["grasp_track_max_N"] = r["metrics"]["Fg"]["tracking"]["max"] if r else None
    f["grasp_est_max_N"] = max(
        (r["metrics"]["Fg"]["estimation"]["max"] or 0.0 for r in grasp_runs), default=None
    )
    r = at(pull_runs, 50.0, FAST)
    f["pull_track_max_N"] = r["metrics"]["Fp"]["tracking"]["max"] if r else None
    f["pull_est_max_N"] = max(
        (r["metrics"]["Fp"]["estimation"]["max"] or 0.0 for r in pull_runs), default=None
    )
    for th in (10.0, 30.0, 50.0):
        r = at(pull_runs, th, SLOW)
        f[f"drift_th{th:g}_N"] = _drift_ref(r["trace"]) if r else None
    steps = {r["extra"]["channel"]: step.step_figures(r) for r in step_runs}
    for ch in ("Fg", "Fp"):
        s = steps.get(ch, {})
        f[f"step_{ch}_rise_s"] = s.get("rise_s")
        f[f"step_{ch}_mm"] = s.get("displacement_mm")
    return f


def troubles(result: dict) -> list[str]:
    """Why a run's figures are not to be trusted: fallback steps, a supervisor reaction, a
    tissue failure (none: an empty list)."""
    why = sorted({kind for _, kind, _ in result["events"] if kind in TROUBLE})
    if result["limits"]["fallback_steps"]:
        why.append(f"{result['limits']['fallback_steps']} fallback steps")
    return why


def summarize(
    controller: str, results: list[dict], out: Path, meta: dict[str, Any] | None = None
) -> dict:
    by_seed: dict[int, list[dict]] = {}
    for r in results:
        by_seed.setdefault(r["seed"], []).append(r)
    per_seed = {seed: figures_of_seed(rs) for seed, rs in sorted(by_seed.items())}
    rows = []
    for key, desc, paper, tol in FIGURES:
        vals = [v[key] for v in per_seed.values() if v[key] is not None]
        med = float(np.median(vals)) if vals else None
        ratio = med / paper if med is not None else None
        rows.append(
            {
                "figure": key,
                "description": desc,
                "bench": med,
                "bench_min": min(vals) if vals else None,
                "bench_max": max(vals) if vals else None,
                "paper": paper,
                "ratio": ratio,
                "tolerance": tol,
                "ok": ratio is not None and abs(ratio - 1.0) <= tol,
            }
        )
    troubled = {r["label"]: troubles(r) for r in results if troubles(r)}
    summary = {
        "study": "calibration",
        "controller": controller,
        **(meta or {}),
        "seeds": sorted(per_seed),
        "table": rows,
        "per_seed": {str(k): v for k, v in per_seed.items()},
        "runs": len(results),
        "troubled_runs": troubled,
        "all_ok": all(r["ok"] for r in rows) and not troubled,
    }
    write_outputs(out, summary, table(summary), f"calibration against the hardware ({controller})")
    plot(summary, out / "calibration.png")
    return summary


def run(
    out: str | Path,
    seeds: int = DEFAULT_SEEDS,
    preset: str = "bench",
    quick: bool = False,
    workers: int | None = None,
    progress: bool = True,
    executor=None,
) -> dict:
    """Run the calibration for ``pid+paper`` on ``preset``; write ``summary.json`` and
    ``table.md`` to ``out``; return the summary."""
    check_preset(preset)
    out = Path(out)
    sp = specs(PAIR, str(out), seeds=seeds, preset=preset, quick=quick)
    results = run_specs(sp, workers, progress, desc="calibration", executor=executor)
    return summarize(PAIR, results, out, {"preset": preset, "quick": quick})


def check_preset(preset: str) -> None:
    from traction.plant.sim.settings import PRESETS

    if preset not in PRESETS:
        raise ValueError(f"calibration: unknown preset {preset!r}; known: {sorted(PRESETS)}")


def plot(summary: dict, path: Path) -> None:
    """Each figure's bench / paper ratio (median, and the range over the forceps) against the
    tolerance band: where the bench stands for the hardware and where it does not."""
    from matplotlib.patches import Rectangle

    from traction.plotting import subplots

    rows = [r for r in summary["table"] if r["bench"] is not None]
    fig, ax = subplots(figsize=(9, 0.45 * len(rows) + 1.5), constrained_layout=True)
    for i, r in enumerate(rows):
        y = len(rows) - 1 - i
        tol = r["tolerance"]
        ax.add_patch(Rectangle((1 - tol, y - 0.4), 2 * tol, 0.8, color="0.9", zorder=0))
        lo, hi = r["bench_min"] / r["paper"], r["bench_max"] / r["paper"]
        ax.plot([lo, hi], [y, y], color="0.4", lw=1.5)
        ax.plot(r["ratio"], y, "o", color="C2" if r["ok"] else "C3", ms=7)
    ax.axvline(1.0, color="k", lw=0.8)
    ax.set_yticks(range(len(rows)), [r["description"] for r in rows][::-1], fontsize=8)
    ax.set_xlabel("bench / paper's hardware (dot: median over the forceps; line: range)")
    fig.suptitle(
        f"{summary['controller']}: bench / hardware, {len(summary['seeds'])} drawn forceps "
        "(grey: the tolerance)",
        fontsize=10,
    )
    ax.grid(axis="x", alpha=0.3)
    fig.savefig(path, dpi=100)


def table(summary: dict) -> str:
    lines = [
        "| figure | bench (median) | bench range | paper | ratio | ok |",
        "|---|---|---|---|---|---|",
    ]
    for r in summary["table"]:
        rng = f"{fmt(r['bench_min'], 3)}-{fmt(r['bench_max'], 3)}"
        lines.append(
            f"| {r['description']} | {fmt(r['bench'], 3)} | {rng} | {r['paper']} | "
            f"{fmt(r['ratio'], 2)} | {'yes' if r['ok'] else 'NO'} |"
        )
    n = len(summary["seeds"])
    lines.append(f"\n{n} seed(s); ok: median within 30 % of the paper (steps: 25 %).")
    bad = summary.get("troubled_runs", {})
    lines.append(
        f"{len(bad)} of {summary.get('runs', '?')} runs with a fallback, a supervisor "
        "reaction or a tissue failure"
        + (": " + "; ".join(f"{k} ({', '.join(v)})" for k, v in bad.items()) if bad else ".")
    )
    return "\n".join(lines) + "\n"


class CalibrationStudy(Study):
    """Once, for :data:`PAIR` whatever the controllers: ``seeds`` drawn forceps on
    ``preset`` (``quick``: the headline runs only)."""

    name = "calibration"
    title = "The bench against the paper's hardware (pid+paper)"
    per_controller = False
    in_compare = False
    nominal = False
    report_order = 60

    def specs(
        self,
        controller: str | None,
        out_dir: str | None = None,
        controllers=None,
        seeds: int = DEFAULT_SEEDS,
        preset: str = "bench",
        quick: bool = False,
    ) -> list[RunSpec]:
        check_preset(preset)
        return specs(PAIR, out_dir, seeds=seeds, preset=preset, quick=quick)

    def summarize(self, controller: str | None, results: list[dict], out_dir: Path) -> dict:
        x = results[0]["extra"]  # every run's spec says how the study ran
        return summarize(PAIR, results, out_dir, {"preset": x["preset"], "quick": x["quick"]})

    def report(self, summary: dict, out: Path) -> str:
        figure = f"![{self.name}]({self.name}/calibration.png)"
        return "\n".join([f"## {self.title}", "", table(summary), figure, ""])

    def cli_options(self, args) -> dict[str, Any]:
        seeds = getattr(args, "seeds", None)
        return {
            "seeds": DEFAULT_SEEDS if seeds is None else seeds,
            "preset": getattr(args, "preset", None) or "bench",
            "quick": bool(getattr(args, "quick", False)),
        }

    def lines(self, controller: str, summary: dict, out: Path) -> list[str]:
        head = f"study calibration ({summary['controller']} on {summary['preset']}): -> {out}"
        return [head, table(summary)]


STUDY = CalibrationStudy()
