"""Study ``resection``: Algorithm 1 on the bridge tissue, every strategy, many seeds.

Per tissue (``chicken``, ``beef``) and strategy (:data:`traction.resection.STRATEGIES`), each
seed is one resection on a tissue drawn from that seed (stiffness, strength, cut depths; see
:mod:`traction.plant.sim.bridge`), with the simulated operator cutting 0.8 s after each hold begins.
A run ends when the machine is done or has failed, when the tissue has left the jaws (slip,
break), or after ``max_duration_s``. Every strategy reads the ``observer``'s forces (one
estimator for all, so the comparison is of control strategies; the paper estimator's
F_p during a fast grasp set off the supervisor's force-jump and grasp-lost checks on beef).

Per run: the outcome (``success``: the piece cut off and moved out with no slip, split or
break; else the first of ``slip``, ``split``, ``break``; else ``incomplete``), the cuts made,
the duration, the F_g deviation from its target at the end of each cut (relative, mean over
the cuts: ``Fg_drift_after_cuts_rel``, which also holds how far an estimate's bias keeps F_g
off its target), F_g's fall over each cut, from its start to its report (relative to F_g*,
mean over the cuts: ``Fg_fall_per_cut_rel``, what the cut itself does to the grasp), and the
largest F_p overshoot over the pull targets. ``summary.json`` holds
``{"outcomes": {TISSUE: {STRATEGY: {runs, success, slip, split, break, incomplete,
cuts_mean, duration_s_mean, Fg_drift_after_cuts_rel, Fg_fall_per_cut_rel,
Fp_overshoot_max_N}}}, "runs": [...]}``.
Figures: for the first seed of each strategy and tissue, F_g, F_p and d_p over time with the
cuts marked (``resection_TISSUE.png``), and the outcome counts as bars (``outcomes.png``).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from traction.control.pairs import parse_pair
from traction.lab import apply as lab_apply
from traction.lab import plant_overrides as lab_plant
from traction.plant.sim.settings import preset
from traction.resection import STRATEGIES
from traction.run import RigSpec, assemble
from traction.studies.base import StudyRun, limit_check, run_specs
from traction.studies.protocol import Study
from traction.studies.summary import fmt

TISSUES = ("chicken", "beef")
OUTCOMES = ("success", "slip", "split", "break", "incomplete")
FAILURE_EVENTS = ("slip", "split", "break")
DEFAULT_SEEDS = 8
TRACE = (
    "t_s",
    "Fg_true_N",
    "Fp_true_N",
    "Fg_est_N",
    "Fp_est_N",
    "Fg_target_N",
    "Fp_target_N",
    "dp_true_mm",
)


@dataclasses.dataclass(frozen=True)
class ResectionSpec(StudyRun):
    """One resection run (picklable; ``run`` executes it in any process)."""

    tissue: str
    strategy: str
    seed: int
    max_duration_s: float = 120.0
    estimator: str = "observer"
    out_dir: str | None = None
    keep_trace: bool = False
    #: a lab settings file's tables (traction.lab): the lab's defaults under the study's own
    lab: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def label(self) -> str:
        return f"{self.tissue}-{self.strategy}-seed{self.seed}"

    def rig_spec(self) -> RigSpec:
        """Algorithm 1 with its strategy on the tissue preset, a lab file's settings under it."""
        rs = RigSpec(
            plant=lab_plant(preset(self.tissue), self.lab),
            estimator=self.estimator,
            resection=self.strategy,
            duration_s=self.max_duration_s,
            seed=self.seed,
        )
        return lab_apply(rs, self.lab)

    def run(self) -> dict[str, Any]:
        return execute(self)


def execute(spec: ResectionSpec) -> dict[str, Any]:
    rig = assemble(spec.rig_spec())  # a resection's plant: the bridge tissue
    plant, machine, settings = rig.plant, rig.controller, rig.settings
    rs = machine.settings
    log = rig.run(meta={"study": "resection", "tissue": spec.tissue, "strategy": spec.strategy})
    if spec.out_dir is not None:
        log.save(Path(spec.out_dir) / "runs" / spec.label, compress=True)
    failures = [e.kind for e in log.events if e.source == "plant" and e.kind in FAILURE_EVENTS]
    cut_off = plant.truth().tissue_state == "cut_off"
    if failures:
        outcome = failures[0]
    elif machine.state == "done" and cut_off:
        outcome = "success"
    else:
        outcome = "incomplete"
    t = log["t_s"]
    Fg_rel = []
    for tc in machine.cut_times:
        k = min(int(np.searchsorted(t, tc)), len(t) - 1)
        Fg_rel.append(abs(log["Fg_true_N"][k] - rs.Fg_target_N) / rs.Fg_target_N)
    # what a cut does to the grasp: F_g's fall from the cut's start to its report (relative
    # to F_g*; > 0: it fell), apart from how far F_g sat from its target (an estimate's bias)
    Fg_fall = []
    starts = [e.time_s for e in log.events if e.source == "plant" and e.kind == "cut_start"]
    for ts, tc in zip(starts, machine.cut_times, strict=False):
        k0 = min(int(np.searchsorted(t, ts)), len(t) - 1)
        k1 = min(int(np.searchsorted(t, tc)), len(t) - 1)
        Fg_fall.append((log["Fg_true_N"][k0] - log["Fg_true_N"][k1]) / rs.Fg_target_N)
    pulls = [e for e in log.events if e.source == "resection" and e.kind == "pull"]
    overshoot = 0.0
    for i, e in enumerate(pulls):
        end = pulls[i + 1].time_s if i + 1 < len(pulls) else t[-1] + 1.0
        m = (t >= e.time_s) & (t < end)
        if np.any(m):
            target = machine.targets[i] if i < len(machine.targets) else rs.Fp0_N
            overshoot = max(overshoot, float(np.max(log["Fp_true_N"][m] - target)))
    result = {
        "tissue": spec.tissue,
        "strategy": spec.strategy,
        "seed": spec.seed,
        "outcome": outcome,
        "final_state": machine.state,
        "cuts": machine.cuts,
        "duration_s": float(t[-1]),
        "Fg_drift_after_cuts_rel": float(np.mean(Fg_rel)) if Fg_rel else None,
        "Fg_fall_per_cut_rel": float(np.mean(Fg_fall)) if Fg_fall else None,
        "Fp_overshoot_max_N": overshoot,
        "limit_hit": machine.limit_hit,
        "limits": limit_check(log, settings),
        "cut_times_s": list(machine.cut_times),
        "events": [
            (e.time_s, e.source, e.kind, e.message)
            for e in log.events
            if e.source in ("resection", "plant")
        ],
    }
    if spec.keep_trace:
        result["trace"] = {c: log[c] for c in TRACE}
    return result


def specs(
    seeds: int = DEFAULT_SEEDS,
    tissues: Sequence[str] = TISSUES,
    strategies: Sequence[str] = tuple(STRATEGIES),
    out_dir: str | None = None,
) -> list[ResectionSpec]:
    if seeds < 1:
        raise ValueError(f"seeds = {seeds} must be >= 1")
    for s in strategies:
        if s not in STRATEGIES:
            raise ValueError(f"unknown resection strategy {s!r}; known: {list(STRATEGIES)}")
    for t in tissues:
        if t not in TISSUES:
            raise ValueError(f"unknown resection tissue {t!r}; known: {list(TISSUES)}")
    return [
        ResectionSpec(t, s, seed, out_dir=out_dir, keep_trace=(seed == 0))
        for t in tissues
        for s in strategies
        for seed in range(seeds)
    ]


def _mean(xs) -> float | None:
    xs = [x for x in xs if x is not None]
    return float(np.mean(xs)) if xs else None


def outcomes(results: Sequence[dict[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for r in results:
        out.setdefault(r["tissue"], {}).setdefault(r["strategy"], []).append(r)  # type: ignore[arg-type]
    table: dict[str, dict[str, dict[str, Any]]] = {}
    for tissue, per in out.items():
        for strategy, runs in per.items():
            row: dict[str, Any] = {"runs": len(runs)}
            for o in OUTCOMES:
                row[o] = sum(r["outcome"] == o for r in runs)
            row["cuts_mean"] = _mean([r["cuts"] for r in runs])
            row["duration_s_mean"] = _mean([r["duration_s"] for r in runs])
            row["Fg_drift_after_cuts_rel"] = _mean([r["Fg_drift_after_cuts_rel"] for r in runs])
            row["Fg_fall_per_cut_rel"] = _mean([r.get("Fg_fall_per_cut_rel") for r in runs])
            row["Fp_overshoot_max_N"] = max(r["Fp_overshoot_max_N"] for r in runs)
            table.setdefault(tissue, {})[strategy] = row
    return table


def summarize(results: Sequence[dict[str, Any]], out: str | Path | None = None) -> dict:
    results = sorted(results, key=lambda r: (r["tissue"], r["strategy"], r["seed"]))
    summary = {
        "study": "resection",
        "outcomes": outcomes(results),
        "runs": [{k: v for k, v in r.items() if k not in ("trace", "events")} for r in results],
    }
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        (out / "table.md").write_text(table(summary) + "\n")
        plot_outcomes(summary, out / "outcomes.png")
        for tissue in summary["outcomes"]:
            traced = [r for r in results if r["tissue"] == tissue and "trace" in r]
            if traced:
                plot_runs(traced, out / f"resection_{tissue}.png")
    return summary


def table(summary: dict) -> str:
    lines = [
        "| tissue | strategy | runs | success | slip | split | break | incomplete | cuts (mean) "
        "| duration (s, mean) | F_g drift after cuts (rel.) | F_g fall per cut (rel.) "
        "| F_p overshoot max (N) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for tissue, per in summary["outcomes"].items():
        for strategy, r in per.items():
            lines.append(
                f"| {tissue} | {strategy} | {r['runs']} | {r['success']} | {r['slip']} | "
                f"{r['split']} | {r['break']} | {r['incomplete']} | {fmt(r['cuts_mean'], 1)} | "
                f"{fmt(r['duration_s_mean'], 1)} | {fmt(r['Fg_drift_after_cuts_rel'], 3)} | "
                f"{fmt(r.get('Fg_fall_per_cut_rel'), 3)} | "
                f"{fmt(r['Fp_overshoot_max_N'], 3)} |"
            )
    return "\n".join(lines)


def plot_outcomes(summary: dict, path: Path) -> None:

    from traction.plotting import subplots

    tissues = list(summary["outcomes"])
    fig, axes = subplots(1, len(tissues), figsize=(6 * len(tissues), 4), squeeze=False)
    colors = {"success": "tab:green", "slip": "tab:orange", "split": "tab:red",
              "break": "tab:purple", "incomplete": "tab:gray"}  # fmt: skip
    for ax, tissue in zip(axes[0], tissues, strict=True):
        per = summary["outcomes"][tissue]
        names = list(per)
        bottom = np.zeros(len(names))
        for o in OUTCOMES:
            vals = np.array([per[n][o] for n in names], dtype=float)
            ax.bar(names, vals, bottom=bottom, color=colors[o], label=o)
            bottom += vals
        ax.set_title(f"{tissue}: outcomes over {per[names[0]]['runs']} seeds")
        ax.set_ylabel("runs")
        ax.tick_params(axis="x", rotation=20)
    axes[0][-1].legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def plot_runs(results: Sequence[dict[str, Any]], path: Path) -> None:
    """F_g and F_p (truth, estimate, target) and d_p over time, one column per strategy,
    time and each row's scale shared, cuts marked, one legend. The target is drawn thin and
    behind: the MPC strategies' F_p target follows their estimate and is noisy."""

    from traction.plotting import subplots

    n = len(results)
    fig, axes = subplots(
        3, n, figsize=(3.6 * n, 7.5), sharex=True, sharey="row", squeeze=False,
        constrained_layout=True,
    )  # fmt: skip
    for j, r in enumerate(results):
        tr = r["trace"]
        t = tr["t_s"]
        rows = (("F_g (N)", "Fg"), ("F_p (N)", "Fp"), ("d_p (mm)", None))
        for i, (name, ch) in enumerate(rows):
            ax = axes[i][j]
            if ch is None:
                ax.plot(t, tr["dp_true_mm"], color="C3", lw=1, label="truth")
            else:
                ax.plot(t, tr[f"{ch}_target_N"], color="0.5", lw=0.7, ls="--", label="target")
                if f"{ch}_est_N" in tr:
                    ax.plot(t, tr[f"{ch}_est_N"], color="C0", lw=0.7, label="estimate")
                ax.plot(t, tr[f"{ch}_true_N"], color="C3", lw=1.1, label="truth")
            for tc in r["cut_times_s"]:
                ax.axvline(tc, color="k", lw=0.6, alpha=0.4)
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_ylabel(name)
            if i == 0:
                ax.set_title(f"{r['strategy']}: {r['outcome']}", fontsize=9)
        axes[-1][j].set_xlabel("t (s)")
    handles, labels = axes[1][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=8)
    fig.suptitle(f"resection on {results[0]['tissue']}, seed {results[0]['seed']} (cuts: lines)")
    fig.savefig(path, dpi=100)


def run(
    out: str | Path,
    seeds: int = DEFAULT_SEEDS,
    tissues: Sequence[str] = TISSUES,
    strategies: Sequence[str] = tuple(STRATEGIES),
    workers: int | None = None,
    progress: bool = True,
    executor=None,
) -> dict:
    sp = specs(seeds, tissues, strategies, str(out))
    results = run_specs(sp, workers, progress, desc="resection", executor=executor)
    return summarize(results, out)


def strategies_for(controllers: Sequence[str]) -> list[str]:
    """The strategies built on the controllers of ``controllers`` (pairs or bare names; every
    strategy reads the observer, whatever a pair's estimator)."""
    ctrls = {parse_pair(c)[0] for c in controllers}
    return [k for k, v in STRATEGIES.items() if v.controller in ctrls]


class ResectionStudy(Study):
    """Once for all controllers: every strategy built on theirs (option ``controllers``; none
    given: every strategy), on each tissue, over ``seeds`` seeds."""

    name = "resection"
    title = "Automatic resection (Algorithm 1) on the bridge tissue"
    per_controller = False
    report_order = 40

    def specs(
        self,
        controller: str | None,
        out_dir: str | None = None,
        controllers: Sequence[str] | None = None,
        seeds: int = DEFAULT_SEEDS,
        tissues: Sequence[str] = TISSUES,
        strategies: Sequence[str] | None = None,
    ) -> list[ResectionSpec]:
        if strategies is None:
            strategies = tuple(STRATEGIES) if controllers is None else strategies_for(controllers)
        return specs(seeds, tissues, strategies, out_dir)

    def summarize(self, controller: str | None, results: list[dict], out_dir: Path) -> dict:
        return summarize(results, out_dir)

    def report(self, summary: dict, out: Path) -> str:
        return "\n".join(
            [
                f"## {self.title}",
                "",
                "Outcomes per tissue and strategy over the seeds (success: cut off and moved "
                "out with no slip, split or break); F_g drift: |F_g - F_g*| / F_g* at the end "
                "of each cut, mean; F_p overshoot: the largest true F_p above the algorithm's "
                "pull target F_p*(i), from each pull to the next (the same schedule for every "
                "strategy, whatever target its controller tracks meanwhile).",
                "",
                table(summary),
                "",
                f"![outcomes]({self.name}/outcomes.png)",
                "",
                *[f"![{t}]({self.name}/resection_{t}.png)" for t in summary["outcomes"]],
                "",
            ]
        )

    def cli_options(self, args) -> dict:
        seeds = getattr(args, "seeds", None)
        return {} if seeds is None else {"seeds": seeds}

    def lines(self, controller: str, summary: dict, out: Path) -> list[str]:
        return [*super().lines(controller, summary, out), table(summary)]


STUDY = ResectionStudy()
