"""Study ``robustness``: Monte Carlo over the simulated plant's seeded departures, per pair.

Each draw ``i = 0..N-1`` is one run of the traction profile (the ``traction`` study's
reference, joint schedule and duration) on plant seed ``base_seed + i``, at theta 10, 30, 50
deg in turn. The plant draws its per-run departures (forceps mismatch, camera calibration
error, gauge bias and drift, noise ...) from its seed, so the draws differ only by the seed;
every controller x estimator pair (:mod:`traction.control.pairs`) runs on the same seeds, a
paired comparison.

Per run, over the pulling phase (8-25 s): the true-force tracking error F* - F_true and the
estimation error F^e - F_true (RMS and max absolute, F_g and F_p); over the whole run: the
largest true forces, whether one went beyond the supervisor's force limit
(``SupervisorSettings.Fg_max_N``/``Fp_max_N``, strictly, no tolerance), the plant's tissue
events (``slip``, ``split``, ``break``) and the controller's fallback steps. Per pair: the
median, p95 and worst of each metric over the draws, and the draws (count and fraction) with
a limit exceeded or a tissue event. ``summary.json``: ``{"study", "draws", "seeds", "pairs":
{PAIR: {METRIC: {median, p95, worst}, COUNT: {count, fraction}}}, "paired", "runs"}``.

One study for all the pairs (:class:`RobustnessStudy`, ``per_controller = False``: the pairs
are its option ``controllers``); ``traction compare`` runs it only when ``--studies`` names it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from traction.control.modes import ModeSchedule
from traction.control.pairs import pair_name
from traction.deprecation import moved_names
from traction.metrics import error_stats, window_mask
from traction.plant import preset as plant_preset
from traction.reference import traction_profile
from traction.studies.base import RunSpec, fit_to_grip, run_specs
from traction.studies.protocol import Study
from traction.studies.robustness_figures import plot_boxes, plot_ecdf
from traction.studies.summary import fmt, write_outputs
from traction.studies.traction_profile import PULL_PHASE
from traction.supervisor import SupervisorSettings

NAME = "robustness"
DEFAULT_PAIRS = ("pid+paper", "pid+observer", "mpc+observer")
DEFAULT_DRAWS = 50
DEFAULT_SEED = 1
THETAS = (10.0, 30.0, 50.0)
CHALLENGER, BASELINE = "mpc+observer", "pid+paper"
TISSUE_EVENTS = ("slip", "split", "break")
#: per-run metrics summarized by median, p95 and worst (the largest: every one is "less is better")
METRICS = (
    "Fg_track_true_rms_N",
    "Fg_track_true_max_N",
    "Fp_track_true_rms_N",
    "Fp_track_true_max_N",
    "Fg_est_err_rms_N",
    "Fg_est_err_max_N",
    "Fp_est_err_rms_N",
    "Fp_est_err_max_N",
    "Fg_true_peak_N",
    "Fp_true_peak_N",
    "fallback_steps",
)
#: per-run shares of samples within the estimate's stated bound (estimators that state one)
BOUND_METRICS = ("Fg_bound_cover", "Fp_bound_cover")
#: per-run flags counted over the draws
COUNTS = (
    "Fg_limit_exceeded",
    "Fp_limit_exceeded",
    "limit_exceeded",
    *TISSUE_EVENTS,
    "tissue_failed",
)


def force_limits() -> dict[str, float]:
    """The force limits of the supervisor every study run has (the default settings)."""
    s = SupervisorSettings()
    return {"Fg_max_N": s.Fg_max_N, "Fp_max_N": s.Fp_max_N}


def parse_pairs(text: str | Sequence[str] | None) -> list[str]:
    """Comma-separated (or listed) pairs in canonical form, duplicates dropped; ValueError
    on an unknown controller or estimator, or none at all."""
    if text is None:
        return list(DEFAULT_PAIRS)
    items = text.split(",") if isinstance(text, str) else list(text)
    pairs: list[str] = []
    for item in (i.strip() for i in items):
        if item:
            p = pair_name(item)
            if p not in pairs:
                pairs.append(p)
    if not pairs:
        raise ValueError(f"--controllers {text!r}: no controller pair given")
    return pairs


def parse_count(
    text: str | int | None, name: str = "--draws", default: int = DEFAULT_DRAWS, lo: int = 1
) -> int:
    """A whole number >= ``lo`` from the command line; ValueError with a one-line message."""
    if text is None:
        return default
    try:
        n = int(str(text).strip())
    except ValueError:
        n = None
    if n is None or n < lo:
        raise ValueError(f"{name} {text!r}: must be a whole number >= {lo}")
    return n


def specs(
    pairs: Sequence[str] = DEFAULT_PAIRS,
    draws: int = DEFAULT_DRAWS,
    base_seed: int = DEFAULT_SEED,
    preset: str = "bench",
    duration_s: float | None = None,
    out_dir: str | None = None,
) -> list[RunSpec]:
    """One run per pair and draw; draw ``i`` has seed ``base_seed + i`` for every pair.
    ``duration_s`` (default: the profile's 25 s) may shorten the run (e.g. for tests); the
    pulling-phase window then ends with the run."""
    pairs = parse_pairs(pairs)
    draws = parse_count(draws)
    plant_preset(preset)  # an unknown preset is an error now, not in every worker
    ref = traction_profile()
    duration = ref.duration_s if duration_s is None else float(duration_s)
    if not (math.isfinite(duration) and duration > PULL_PHASE[0]):
        raise ValueError(
            f"duration_s = {duration_s!r}: must be beyond the pulling phase's start "
            f"({PULL_PHASE[0]:g} s)"
        )
    window = (PULL_PHASE[0], min(PULL_PHASE[1], duration))
    out = []
    for pair in pairs:
        for i in range(draws):
            th, seed = THETAS[i % len(THETAS)], int(base_seed) + i
            out.append(
                RunSpec(
                    study=NAME,
                    controller=pair,
                    label=f"{pair.replace('+', '_')}_d{i:03d}_th{th:g}_s{seed}",
                    theta_deg=th,
                    seed=seed,
                    reference=ref,
                    schedule=ModeSchedule.constant("joint"),
                    duration_s=duration,
                    window=window,
                    preset=preset,
                    extra={"pair": pair, "draw": i, "window_s": window, "preset": preset},
                    out_dir=out_dir,
                )
            )
    return [fit_to_grip(s) for s in out]  # chicken, beef: the pull within half the grip


# ---------------------------------------------------------------------------- per run
def run_entry(result: dict[str, Any], limits: dict[str, float]) -> dict[str, Any]:
    """The robustness metrics of one run (from :func:`traction.studies.base.execute`)."""
    tr, lim = result["trace"], result["limits"]
    window = tuple(result["extra"]["window_s"])
    m = window_mask(np.asarray(tr["t_s"]), *window)
    entry: dict[str, Any] = {
        "pair": result["extra"]["pair"],
        "draw": result["extra"]["draw"],
        "seed": result["seed"],
        "theta_deg": result["theta_deg"],
        "label": result["label"],
    }
    for f in ("Fg", "Fp"):
        true = np.asarray(tr[f"{f}_true_N"])[m]
        track = error_stats(np.asarray(tr[f"{f}_target_N"])[m] - true)
        est = error_stats(np.asarray(tr[f"{f}_est_N"])[m] - true)
        entry[f"{f}_track_true_rms_N"], entry[f"{f}_track_true_max_N"] = track["rms"], track["max"]
        entry[f"{f}_est_err_rms_N"], entry[f"{f}_est_err_max_N"] = est["rms"], est["max"]
        # the share of the window's samples whose estimate lies within its stated bound
        bound = np.asarray(tr.get(f"{f}_bound_N", np.full(len(m), np.nan)))[m]
        err = np.abs(np.asarray(tr[f"{f}_est_N"])[m] - true)
        ok = np.isfinite(bound) & np.isfinite(err)
        entry[f"{f}_bound_cover"] = (
            float(np.mean(err[ok] <= bound[ok])) if ok.any() and ok.mean() > 0.5 else None
        )
    entry["Fg_true_peak_N"] = lim["Fg_true_max_N"]
    entry["Fp_true_peak_N"] = lim["Fp_true_max_N"]
    entry["fallback_steps"] = lim["fallback_steps"]
    entry["input_limit_violations"] = lim["input_limit_violations"]
    entry["move_limit_violations"] = lim["move_limit_violations"]
    entry["Fg_limit_exceeded"] = bool(lim["Fg_true_max_N"] > limits["Fg_max_N"])
    entry["Fp_limit_exceeded"] = bool(lim["Fp_true_max_N"] > limits["Fp_max_N"])
    entry["limit_exceeded"] = entry["Fg_limit_exceeded"] or entry["Fp_limit_exceeded"]
    tissue = [[float(t), k, msg] for t, k, msg in result["events"] if k in TISSUE_EVENTS]
    for k in TISSUE_EVENTS:
        entry[k] = sum(1 for e in tissue if e[1] == k)
    entry["tissue_failed"] = bool(tissue)
    entry["tissue_events"] = tissue
    return entry


# ---------------------------------------------------------------------------- summary
def distribution(values: Sequence[float | None]) -> dict[str, float | None]:
    """Median, p95 (linear interpolation) and worst (largest) of the finite values."""
    x = np.asarray([v for v in values if v is not None], dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"median": None, "p95": None, "worst": None}
    return {
        "median": float(np.median(x)),
        "p95": float(np.percentile(x, 95)),
        "worst": float(np.max(x)),
    }


def pair_summary(entries: Sequence[dict[str, Any]]) -> dict[str, Any]:
    n = len(entries)
    out: dict[str, Any] = {"draws": n}
    for k in METRICS:
        out[k] = distribution([e[k] for e in entries])
    for k in COUNTS:
        c = sum(1 for e in entries if e[k])
        out[k] = {"count": c, "fraction": c / n if n else 0.0}
    for k in BOUND_METRICS:
        v = [e[k] for e in entries if e.get(k) is not None]
        out[k] = {"mean": float(np.mean(v)), "min": float(np.min(v))} if v else None
    return out


def ratios(summary_pairs: dict[str, Any]) -> list[dict[str, Any]]:
    """For each controller run on both estimators of a comparison (``+transmission`` against
    ``+observer`` and ``+paper``): the p95 ratios of the estimation errors and of true F_p RMS."""
    out = []
    for pair in summary_pairs:
        ctrl, _, est = pair.partition("+")
        if est != "transmission":
            continue
        for base in ("observer", "paper"):
            other = f"{ctrl}+{base}"
            if other not in summary_pairs:
                continue
            row: dict[str, Any] = {"pair": pair, "against": other}
            for k in ("Fp_est_err_rms_N", "Fg_est_err_rms_N", "Fp_track_true_rms_N"):
                a, b = summary_pairs[pair][k]["p95"], summary_pairs[other][k]["p95"]
                row[k] = a / b if a is not None and b else None
            out.append(row)
    return out


def paired(summary_pairs: dict[str, Any], runs: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """The challenger's p95 of true F_p RMS over the baseline's, and the draws (same seed)
    where the challenger's true F_p RMS is the lower; None unless both pairs ran."""
    if CHALLENGER not in summary_pairs or BASELINE not in summary_pairs:
        return None
    key = "Fp_track_true_rms_N"
    c, b = summary_pairs[CHALLENGER][key]["p95"], summary_pairs[BASELINE][key]["p95"]
    by = {(e["pair"], e["seed"]): e[key] for e in runs}
    both = [
        (by[(CHALLENGER, s)], by[(BASELINE, s)])
        for (p, s) in by
        if p == BASELINE and (CHALLENGER, s) in by
    ]
    both = [(x, y) for x, y in both if x is not None and y is not None]
    return {
        "challenger": CHALLENGER,
        "baseline": BASELINE,
        "metric": key,
        "p95_ratio": (c / b) if (c is not None and b) else None,
        "challenger_lower_draws": sum(1 for x, y in both if x < y),
        "paired_draws": len(both),
    }


def summarize(
    results: Sequence[dict[str, Any]],
    out: str | Path | None = None,
    base_seed: int | None = None,
    preset: str = "bench",
) -> dict[str, Any]:
    """Summary of the runs (in spec order); with ``out``: summary.json, table.md, figures."""
    limits = force_limits()
    runs = [run_entry(r, limits) for r in results]
    pairs = list(dict.fromkeys(e["pair"] for e in runs))
    seeds = sorted({e["seed"] for e in runs})
    summary: dict[str, Any] = {
        "study": NAME,
        "draws": len(seeds),
        "seeds": seeds,
        "base_seed": seeds[0] if base_seed is None and seeds else base_seed,
        "preset": preset,
        "window_s": list(results[0]["extra"]["window_s"]) if results else list(PULL_PHASE),
        "limits": limits,
        "pairs": {p: pair_summary([e for e in runs if e["pair"] == p]) for p in pairs},
        "runs": runs,
    }
    summary["paired"] = paired(summary["pairs"], runs)
    summary["ratios"] = ratios(summary["pairs"])
    if out is not None:
        out = Path(out)
        title = f"robustness study: {len(seeds)} draws, preset {preset}"
        write_outputs(
            out, summary, table(summary) + "\n\n" + "\n".join(lines(summary)) + "\n", title
        )
        plot_boxes(summary, out / "robustness_boxes.png")
        plot_ecdf(summary, out / "robustness_ecdf.png")
    return summary


def _cell(d: dict[str, float | None], digits: int = 4) -> str:
    return " / ".join(fmt(d[k], digits) for k in ("median", "p95", "worst"))


TABLE_COLUMNS = (
    ("true F_p RMS (N)", "Fp_track_true_rms_N"),
    ("true F_g max err. (N)", "Fg_track_true_max_N"),
    ("true F_g RMS (N)", "Fg_track_true_rms_N"),
    ("F_p est. err. RMS (N)", "Fp_est_err_rms_N"),
    ("F_g est. err. RMS (N)", "Fg_est_err_rms_N"),
    ("F_p peak (N)", "Fp_true_peak_N"),
    ("F_g peak (N)", "Fg_true_peak_N"),
)


def table(summary: dict[str, Any]) -> str:
    """Markdown, one row per pair: metrics as median / p95 / worst, then draw counts."""
    head = ["pair", "draws", *(n for n, _ in TABLE_COLUMNS)]
    head += ["limit exceeded", "slip", "split", "break", "fallback steps (worst)"]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for pair, s in summary["pairs"].items():
        cells = [pair, str(s["draws"]), *(_cell(s[k]) for _, k in TABLE_COLUMNS)]
        le = s["limit_exceeded"]
        cells.append(f"{le['count']} ({100 * le['fraction']:.0f} %)")
        cells += [str(s[k]["count"]) for k in TISSUE_EVENTS]
        cells.append(fmt(s["fallback_steps"]["worst"], 0))
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)


def lines(summary: dict[str, Any]) -> list[str]:
    """The paired ratio and the limit exceedances, one line each."""
    lim = summary["limits"]
    out = ["cells: median / p95 / worst over the draws; errors over the pulling phase"]
    p = summary["paired"]
    if p is not None:
        ratio = "-" if p["p95_ratio"] is None else f"{p['p95_ratio']:.3f}"
        out.append(
            f"paired: p95 of true F_p RMS, {p['challenger']} / {p['baseline']} = {ratio} "
            f"({p['challenger']} lower on {p['challenger_lower_draws']} of "
            f"{p['paired_draws']} same-seed draws)"
        )
    for r in summary.get("ratios", []):
        cells = ", ".join(
            f"{label} {'-' if r[k] is None else f'{r[k]:.3f}'}"
            for label, k in (
                ("F_p est. err.", "Fp_est_err_rms_N"),
                ("F_g est. err.", "Fg_est_err_rms_N"),
                ("true F_p", "Fp_track_true_rms_N"),
            )
        )
        out.append(f"p95 ratios (RMS), {r['pair']} / {r['against']}: {cells}")
    for pair, s in summary["pairs"].items():
        b = [s.get(k) for k in BOUND_METRICS]
        if all(x is not None for x in b):
            out.append(
                f"{pair}: the stated bound holds the true force in {100 * b[0]['mean']:.1f} % "
                f"of samples for F_g (worst draw {100 * b[0]['min']:.1f} %), "
                f"{100 * b[1]['mean']:.1f} % for F_p (worst {100 * b[1]['min']:.1f} %)"
            )
    exceed = ", ".join(
        f"{pair} {s['limit_exceeded']['count']}/{s['draws']}"
        for pair, s in summary["pairs"].items()
    )
    out.append(
        f"draws with a true force beyond its limit (F_g > {lim['Fg_max_N']:g} N or "
        f"F_p > {lim['Fp_max_N']:g} N): {exceed}"
    )
    return out


# ---------------------------------------------------------------------------- entry point
def run(
    out: str | Path,
    pairs: Sequence[str] | str | None = None,
    draws: int = DEFAULT_DRAWS,
    base_seed: int = DEFAULT_SEED,
    preset: str = "bench",
    duration_s: float | None = None,
    workers: int | None = None,
    progress: bool = True,
    executor=None,
) -> dict[str, Any]:
    """Run the study and write its outputs to ``out``; return the summary."""
    sp = specs(parse_pairs(pairs), draws, base_seed, preset, duration_s, str(out))
    results = run_specs(sp, workers, progress, desc=NAME, executor=executor)
    return summarize(results, out, base_seed, preset)


class RobustnessStudy(Study):
    """Once for all the pairs (option ``controllers``: comma-separated or listed; default
    :data:`DEFAULT_PAIRS`), ``draws`` draws from ``base_seed`` on ``preset``."""

    name = NAME
    title = "Robustness over the plant's seeded departures"
    per_controller = False
    in_compare = False
    nominal = False
    report_order = 50

    def specs(
        self,
        controller: str | None,
        out_dir: str | None = None,
        controllers: Sequence[str] | str | None = None,
        draws: int = DEFAULT_DRAWS,
        base_seed: int = DEFAULT_SEED,
        preset: str = "bench",
        duration_s: float | None = None,
    ) -> list[RunSpec]:
        return specs(parse_pairs(controllers), draws, base_seed, preset, duration_s, out_dir)

    def summarize(self, controller: str | None, results: list[dict], out_dir: Path) -> dict:
        # the base seed is the first draw's; the preset is in every run's spec
        return summarize(results, out_dir, None, results[0]["extra"]["preset"])

    def report(self, summary: dict[str, Any], out: Path) -> str:
        figs = [f"![{self.name} {f}]({self.name}/{self.name}_{f}.png)" for f in ("boxes", "ecdf")]
        items = [f"- {line}" for line in lines(summary)]
        return "\n".join([f"## {self.title}", "", table(summary), "", *items, "", *figs, ""])

    def cli_options(self, args) -> dict[str, Any]:
        return {
            "controllers": getattr(args, "controllers", None),
            "draws": parse_count(getattr(args, "draws", None)),
            "base_seed": parse_count(getattr(args, "seed", None), "--seed", DEFAULT_SEED, lo=0),
            "preset": getattr(args, "preset", None) or "bench",
        }

    def lines(self, controller: str, summary: dict, out: Path) -> list[str]:
        return [*super().lines(controller, summary, out), table(summary), *lines(summary)]


STUDY = RobustnessStudy()


#: names this module re-exported before issue 28, and where they live (deprecated here)
_MOVED = {
    "FIGURE_METRICS": "traction.studies.robustness_figures",
}


__getattr__ = moved_names(__name__, _MOVED)
