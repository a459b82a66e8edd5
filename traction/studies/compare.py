"""``traction compare``: every study for every controller x estimator pair, one report.

The unit compared is a pair ``CONTROLLER+ESTIMATOR`` (:mod:`traction.control.pairs`; a bare
controller name is the controller with its own estimator), so the report can tell the
estimator's contribution from the controller's. All runs of all studies and pairs go into one
process pool (reproducibly seeded, so the report does not depend on the number of workers);
each (study, pair) is summarized into ``OUT/NAME/STUDY/`` (NAME as given) and
``OUT/report.md`` puts the pairs side by side, the resection study (every strategy built on
the pairs' controllers) in ``OUT/resection/``, and every summary in ``OUT/summary.json``,
keyed by study and by the names as given.
"""

from __future__ import annotations

import datetime as _dt
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from traction._version import __version__
from traction.control.pairs import pair_name, parse_pair
from traction.resection import STRATEGIES
from traction.studies import STUDIES, get_study, resection
from traction.studies.base import fmt, run_specs

#: pairs compared by default: the baseline, the baseline on the MPCs' estimator (so the
#: estimator's and the controller's contributions separate), and the challengers
DEFAULT_CONTROLLERS = ("pid+paper", "pid+observer", "mpc+observer", "mpc-adaptive+observer")

#: the pairs the targets and the contributions table are about
BASELINE, BASELINE_OBSERVER, CHALLENGER, ADAPTIVE = DEFAULT_CONTROLLERS


def check_controllers(controllers: Sequence[str]) -> dict[str, tuple[str, str]]:
    """Each name as given -> its (controller, estimator); ``ValueError`` (one line) for a bad
    pair, a repeated name or none at all."""
    names = [c.strip() for c in controllers]
    if not names:
        raise ValueError("no controllers given")
    seen = {n for n in names if names.count(n) > 1}
    if seen:
        raise ValueError(f"controllers given twice: {sorted(seen)}")
    return {n: parse_pair(n) for n in names}


def resection_strategies(controllers: Sequence[str]) -> list[str]:
    """The resection strategies built on the pairs' controllers (the resection study gives
    every strategy the observer, whatever the pair's estimator)."""
    ctrls = {c for c, _ in check_controllers(controllers).values()}
    return [k for k, v in STRATEGIES.items() if v.controller in ctrls]


def resolve(keys, pair: str) -> str | None:
    """The key among ``keys`` that names ``pair``: the same name, else a name that parses to
    the same pair (``pid`` for ``pid+paper``); None if there is none."""
    keys = list(keys)
    if pair in keys:
        return pair
    want = pair_name(pair)
    for k in keys:
        try:
            if pair_name(k) == want:
                return k
        except ValueError:
            continue
    return None


def compare(
    out: str | Path,
    controllers: Sequence[str] = DEFAULT_CONTROLLERS,
    studies: Sequence[str] | None = None,
    workers: int | None = None,
    progress: bool = True,
    options: dict[str, dict[str, Any]] | None = None,
    resection_seeds: int = resection.DEFAULT_SEEDS,
    executor=None,
) -> dict[str, dict[str, dict[str, Any]]]:
    """Run the studies for the controllers (pairs ``CONTROLLER+ESTIMATOR`` or bare controller
    names), and the resection for every strategy built on their controllers (``"resection"``
    in ``studies``, with ``resection_seeds`` seeds per tissue); write the report; return
    summaries[study][name] with the names as given (and summaries["resection"] = its
    summary). All runs go through one pool (``executor``, or a local process pool)."""
    out = Path(out)
    controllers = list(check_controllers(controllers))  # a bad pair fails before any run
    names = list(studies or [*STUDIES, "resection"])
    options = options or {}
    jobs = []
    for name in names:
        if name == "resection":
            continue
        study = get_study(name)
        for ctrl in controllers:
            folder = out / ctrl / name
            jobs.append(
                (name, ctrl, folder, study.specs(ctrl, str(folder), **options.get(name, {})))
            )
    res_specs = []
    if "resection" in names:
        res_specs = resection.specs(
            resection_seeds,
            strategies=resection_strategies(controllers),
            out_dir=str(out / "resection"),
        )
    flat = [s for *_, specs in jobs for s in specs] + res_specs
    clock = _Clock()
    results = run_specs(flat, workers, progress, desc="compare", executor=executor)
    summaries: dict[str, dict[str, dict[str, Any]]] = {}
    i = 0
    for name, ctrl, folder, specs in jobs:
        chunk, i = results[i : i + len(specs)], i + len(specs)
        summaries.setdefault(name, {})[ctrl] = get_study(name).summarize(ctrl, chunk, folder)
    if res_specs:
        summaries["resection"] = resection.summarize(results[i:], out / "resection")
    timing = clock.read(len(flat), workers, executor is not None)
    write_report(out, summaries, controllers, timing)
    return summaries


class _Clock:
    """Wall and CPU time of the runs (this process and its reaped workers: a local pool's
    processes are reaped when it shuts down; an executor's elsewhere are not counted)."""

    def __init__(self) -> None:
        import time

        self._wall0 = time.perf_counter()
        self._cpu0 = self._cpu()

    @staticmethod
    def _cpu() -> float:
        import resource

        total = 0.0
        for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN):
            r = resource.getrusage(who)
            total += r.ru_utime + r.ru_stime
        return total

    def read(self, runs: int, workers: int | None, remote: bool) -> dict[str, Any]:
        import time

        from traction.studies.base import default_workers

        return {
            "runs": runs,
            "wall_s": round(time.perf_counter() - self._wall0, 1),
            # None where the runs' CPU is on another machine (a Dask cluster)
            "cpu_s": None if remote else round(self._cpu() - self._cpu0, 1),
            "workers": default_workers() if workers is None else workers,
        }


def timing_line(timing: dict[str, Any]) -> str:
    cpu = (
        "CPU time not measured (the runs' executor is elsewhere)"
        if timing.get("cpu_s") is None
        else f"{timing['cpu_s']:.0f} s of CPU ({timing['cpu_s'] / 60:.1f} CPU-minutes)"
    )
    return (
        f"{timing['runs']} runs in {timing['wall_s']:.0f} s of wall time on "
        f"{timing['workers']} workers, {cpu}"
    )


#: ``traction compare --quick``: a first look in under a minute (one theta, one repeat, short
#: fault scenarios, two resection seeds; the step study in full)
QUICK_STUDIES = ("step", "traction", "resection")
QUICK_OPTIONS: dict[str, dict[str, Any]] = {"traction": {"thetas": (30.0,), "seeds": (1,)}}
QUICK_SEEDS = 2


def _w(summary: dict, force: str, kind: str, stat: str) -> str:
    return fmt(summary["worst"][force][kind][stat])


def mismatch_table(summaries: dict, controllers: Sequence[str]) -> str:
    per = summaries["mismatch"]
    levels = list(per[controllers[0]]["steady_state_error_by_level_N"])
    lines = [
        "| controller | force | " + " | ".join(levels) + " |",
        "|---|---|" + "---|" * len(levels),
    ]
    for c in controllers:
        lv = per[c]["steady_state_error_by_level_N"]
        for ch in ("Fg", "Fp"):
            lines.append(f"| {c} | {ch} | " + " | ".join(fmt(lv[k][ch]) for k in levels) + " |")
    return "\n".join(lines) + "\n"


def headline_table(summaries: dict, controllers: Sequence[str]) -> str:
    """Traction profile, pulling phase, worst case over theta and repeats: one row per pair;
    true-force errors (F* - F_true) first, then against the pair's own estimate."""
    if "traction" not in summaries:
        return ""
    lines = [
        "| pair | F_p RMS, true (N) | F_p max, true (N) | F_g RMS, true (N) | "
        "F_g max, true (N) | F_p RMS tracking (N) | F_g max tracking (N) | "
        "F_p RMS estimation (N) | F_g RMS estimation (N) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for c in controllers:
        s = summaries["traction"][c]
        true = [_w(s, f, "tracking_true", st) for f in ("Fp", "Fg") for st in ("rms", "max")]
        lines.append(
            f"| {c} | " + " | ".join(true) + f" | {_w(s, 'Fp', 'tracking', 'rms')}"
            f" | {_w(s, 'Fg', 'tracking', 'max')} | "
            f"{_w(s, 'Fp', 'estimation', 'rms')} | {_w(s, 'Fg', 'estimation', 'rms')} |"
        )
    return "\n".join(lines) + "\n"


def _true(summary: dict, force: str, stat: str) -> float:
    return summary["worst"][force]["tracking_true"][stat]


#: (what changes, from pair, to pair): the estimator's step, the controller's, and both
CONTRIBUTIONS = (
    ("estimator: paper -> observer (PID)", BASELINE, BASELINE_OBSERVER),
    ("controller: PID -> MPC (observer)", BASELINE_OBSERVER, CHALLENGER),
    ("both (PID on the paper's -> MPC on the observer)", BASELINE, CHALLENGER),
)


def contributions(summaries: dict) -> list[dict]:
    """The traction profile's pulling-phase true F_p RMS and F_g max error (worst over theta
    and seeds) of each step of :data:`CONTRIBUTIONS`: from, to and the ratio to / from; a
    step whose pairs were not both compared names the missing one."""
    per = summaries.get("traction", {})
    rows = []
    for what, a, b in CONTRIBUTIONS:
        ka, kb = resolve(per, a), resolve(per, b)
        row: dict[str, Any] = {"change": what, "from": ka or a, "to": kb or b}
        missing = [p for p, k in ((a, ka), (b, kb)) if k is None]
        if missing:
            row["missing"] = missing
        else:
            for name, f, st in (("Fp_rms_true_N", "Fp", "rms"), ("Fg_max_true_N", "Fg", "max")):
                va, vb = _true(per[ka], f, st), _true(per[kb], f, st)
                row[name] = {"from": va, "to": vb, "ratio": vb / va if va else None}
        rows.append(row)
    return rows


def contributions_table(rows: list[dict]) -> str:
    lines = [
        "| change | pairs | F_p RMS, true (N) | ratio | F_g max, true (N) | ratio |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        pairs = f"{r['from']} -> {r['to']}"
        if "missing" in r:
            miss = f"not compared: no {', '.join(r['missing'])}"
            lines.append(f"| {r['change']} | {pairs} | {miss} | - | - | - |")
            continue
        cells = []
        for name in ("Fp_rms_true_N", "Fg_max_true_N"):
            v = r[name]
            cells += [f"{fmt(v['from'])} -> {fmt(v['to'])}", fmt(v["ratio"], 3)]
        lines.append(f"| {r['change']} | {pairs} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def study_table(name: str, summaries: dict, controllers: Sequence[str]) -> str:
    forces = {"grasp": ("Fg",), "pull": ("Fp",), "step": ("Fg", "Fp")}.get(name, ("Fg", "Fp"))
    head = ["controller"]
    for f in forces:
        head += [f"{f} mean", f"{f} RMS", f"{f} max"]
    if name == "pull":
        head.append("F_g coupling drift, worst (N)")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in controllers:
        s = summaries[name][c]
        row = [c] + [_w(s, f, "tracking", st) for f in forces for st in ("mean", "rms", "max")]
        if name == "pull":
            row.append(fmt(s["worst_coupling_drift_N"]))
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def step_table(summaries: dict, controllers: Sequence[str]) -> str:
    lines = [
        "| figure | paper | " + " | ".join(controllers) + " |",
        "|---|---|" + "---|" * len(controllers),
    ]
    names = {"rise_s": "rise 10-90 % (s)", "displacement_mm": "displacement (mm)"}
    first = summaries["step"][controllers[0]]
    for ch, figs in first["paper"].items():
        for key, ref in figs.items():
            vals = [fmt(summaries["step"][c]["step"][ch][key], 3) for c in controllers]
            lines.append(f"| {ch} step {names[key]} | {ref} | " + " | ".join(vals) + " |")
    return "\n".join(lines) + "\n"


def _grasp_max_at(summary: dict, freq: float) -> dict[float, float]:
    return {
        r["theta_deg"]: r["Fg"]["tracking"]["max"]
        for r in summary["runs"]
        if r.get("freq_hz") is not None and abs(r["freq_hz"] - freq) < 1e-9
    }


def targets(summaries: dict) -> list[dict]:
    """The issues' targets, measured from the summaries (same seeds for every pair).

    The traction targets compare ``mpc+observer`` with ``pid+paper`` and with
    ``pid+observer`` on the true forces (F* - F_true; pulling phase, worst over theta and
    seeds); the others compare it with ``pid+paper``. Pairs are found by :func:`resolve` (a
    bare ``pid`` key is ``pid+paper``, ``mpc`` is ``mpc+observer``). A target one of whose
    pairs was compared but not the other is listed with ``value`` None, ``met`` None and the
    ``missing`` pair."""
    rows: list[dict] = []
    keys: list[str] = []
    for n, per in summaries.items():
        if n != "resection":
            keys += [k for k in per if k not in keys]
    mpc = resolve(keys, CHALLENGER)

    def add(name, pairs, value, op, limit):
        """``value``: a function of the resolved keys, called only when all are present."""
        found = [resolve(keys, p) for p in pairs]
        if all(k is None for k in found):
            return
        row = {"target": name, "value": None, "op": op, "limit": limit, "met": None}
        missing = [p for p, k in zip(pairs, found, strict=True) if k is None]
        if missing:
            row["missing"] = missing
        else:
            v = value(*found)
            row["value"] = v
            row["met"] = v is not None and (v <= limit if op == "<=" else v == limit)
        rows.append(row)

    if "traction" in summaries:
        tr = summaries["traction"]

        def ratio(force, stat):
            return lambda a, b: _true(tr[a], force, stat) / _true(tr[b], force, stat)

        add(
            f"traction, pull phase: true F_p RMS, {CHALLENGER} / {BASELINE}",
            (CHALLENGER, BASELINE),
            ratio("Fp", "rms"),
            "<=",
            0.3,
        )
        add(
            f"traction, pull phase: true F_p RMS, {CHALLENGER} / {BASELINE_OBSERVER}",
            (CHALLENGER, BASELINE_OBSERVER),
            ratio("Fp", "rms"),
            "<=",
            0.5,
        )
        add(
            f"traction, pull phase: true F_g max error, {CHALLENGER} / {BASELINE}",
            (CHALLENGER, BASELINE),
            ratio("Fg", "max"),
            "<=",
            0.5,
        )
    if "grasp" in summaries:
        gr = summaries["grasp"]

        def grasp_ratio(a, b):
            ma, mb = _grasp_max_at(gr[a], 0.1), _grasp_max_at(gr[b], 0.1)
            common = [th for th in ma if th in mb]
            return max(ma[th] / mb[th] for th in common) if common else None

        add(
            f"grasp at 1/10 Hz: F_g max tracking, {CHALLENGER} / {BASELINE} (worst theta)",
            (CHALLENGER, BASELINE),
            grasp_ratio,
            "<=",
            0.25,
        )
    if mpc is not None:
        viol = sum(
            s[mpc]["limits"]["input_limit_violations"] + s[mpc]["limits"]["move_limit_violations"]
            for n, s in summaries.items()
            if n != "resection" and mpc in s
        )
        add(
            f"{CHALLENGER}: commands beyond the input or move limits, all runs",
            (CHALLENGER,),
            lambda _: viol,
            "==",
            0,
        )
    nominal = {
        n: per for n, per in summaries.items() if n not in ("resection", "faults", "robustness")
    }
    if any("runs_tissue_lost" in lim for per in nominal.values() for lim in _limits(per)):
        # every pair, every nominal study: a target can never read "yes" over a lost tissue
        def count(key):
            return lambda *_: sum(
                lim.get(key, 0) for per in nominal.values() for lim in _limits(per)
            )

        every = tuple(dict.fromkeys(k for per in nominal.values() for k in per))
        add(
            "nominal studies, every pair: runs that lost the tissue",
            every,
            count("runs_tissue_lost"),
            "==",
            0,
        )
        add(
            "nominal studies, every pair: MPC fallback steps",
            every,
            count("fallback_steps"),
            "==",
            0,
        )
    if "mismatch" in summaries and mpc in summaries["mismatch"]:
        lv = summaries["mismatch"][mpc]["steady_state_error_by_level_N"]
        worst = max(max(lv[k]["Fg"], lv[k]["Fp"]) for k in ("-50%", "+50%") if k in lv)
        add(
            f"mismatch +-50 %: steady-state error of the holds, {CHALLENGER} (N)",
            (CHALLENGER,),
            lambda _: worst,
            "<=",
            0.01,
        )
        ad = resolve(summaries["mismatch"], ADAPTIVE)
        if ad is not None:
            la = summaries["mismatch"][ad]["steady_state_error_by_level_N"]
            ratio = max(max(la[k]["Fg"] / lv[k]["Fg"], la[k]["Fp"] / lv[k]["Fp"]) for k in lv)
            add(
                "mismatch, every level: adaptive / plain MPC steady-state error (worst force)",
                (ADAPTIVE, CHALLENGER),
                lambda *_: ratio,
                "<=",
                1.0,
            )
            r50 = max(
                max(la[k]["Fg"] / lv[k]["Fg"], la[k]["Fp"] / lv[k]["Fp"])
                for k in ("-50%", "+50%")
                if k in lv
            )
            add(
                "mismatch +-50 %: adaptive / plain MPC steady-state error (worst force)",
                (ADAPTIVE, CHALLENGER),
                lambda *_: r50,
                "<=",
                0.999,
            )
            ra = summaries["mismatch"][ad].get("Fp_true_rms_by_level_N")
            rp = summaries["mismatch"][mpc].get("Fp_true_rms_by_level_N")
            if ra and rp:  # issue 14's figures: the pull's true F_p RMS, worst over theta
                ends = [k for k in ("-50%", "+50%") if k in ra and k in rp]
                worst_a, worst_p = max(ra[k] for k in ends), max(rp[k] for k in ends)
                add(
                    "mismatch +-50 %: adaptive / plain MPC true F_p RMS of the pull (worst)",
                    (ADAPTIVE, CHALLENGER),
                    lambda *_: worst_a / worst_p,
                    "<=",
                    0.7,
                )
                if "+0%" in ra:
                    add(
                        "mismatch +-50 %: adaptive MPC true F_p RMS, worst / its own at 0 %",
                        (ADAPTIVE,),
                        lambda *_: worst_a / ra["+0%"],
                        "<=",
                        1.2,
                    )
    return rows


def _limits(per: dict) -> list[dict]:
    return [s["limits"] for s in per.values() if isinstance(s, dict) and "limits" in s]


def targets_table(rows: list[dict]) -> str:
    lines = ["| target | measured | required | met |", "|---|---|---|---|"]
    for r in rows:
        v = r["value"]
        vs = f"{v:.3f}" if isinstance(v, float) else ("-" if v is None else str(v))
        if r.get("missing"):
            met = f"not measured: no {', '.join(r['missing'])}"
        else:
            met = "yes" if r["met"] else "**NO**"
        lines.append(f"| {r['target']} | {vs} | {r['op']} {r['limit']} | {met} |")
    return "\n".join(lines) + "\n"


def limits_table(summaries: dict, controllers: Sequence[str]) -> str:
    lines = [
        "| study | pair | input-limit violations | move-limit violations | "
        "fallback steps | runs that lost the tissue (slips/splits/breaks) | "
        "supervisor reactions | max true F_g (N) | max true F_p (N) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, per in summaries.items():
        if name == "resection":  # per tissue and strategy: its own table
            continue
        for c in controllers:
            lim = per[c]["limits"]
            lines.append(
                f"| {name} | {c} | {lim['input_limit_violations']} | "
                f"{lim['move_limit_violations']} | {lim['fallback_steps']} | "
                f"{_lost(lim)} | {lim.get('supervisor_reactions', '-')} | "
                f"{lim['Fg_true_max_N']:.3f} | {lim['Fp_true_max_N']:.3f} |"
            )
    return "\n".join(lines) + "\n"


#: studies whose own table (not only the worst case) belongs in the report
OWN_TABLES = ("estimation", "identification")


def _figures(out: Path, name: str, controllers: Sequence[str]) -> list[str]:
    """Markdown image links to every figure a study wrote, per pair."""
    lines: list[str] = []
    for c in controllers:
        folder = Path(c) / name
        pngs = sorted((out / folder).glob("*.png"))
        lines += [f"![{name} {c} {p.stem}]({(folder / p.name).as_posix()})" for p in pngs]
        lines.append("")
    return lines


def _lost(lim: dict) -> str:
    if "runs_tissue_lost" not in lim:  # a summary written before outcomes were counted
        return "-"
    return (
        f"{lim['runs_tissue_lost']} of {lim['runs']} "
        f"({lim['slips']}/{lim['splits']}/{lim['breaks']})"
    )


def write_report(
    out: Path, summaries: dict, controllers: Sequence[str], timing: dict | None = None
) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    pairs_text = ", ".join(
        c if c == pair_name(c) else f"{c} (= {pair_name(c)})" for c in controllers
    )
    now = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    parts = [
        "# traction: controller comparison on the simulated bench",
        "",
        f"traction {__version__}, {now}. Controller x estimator pairs: {pairs_text}. "
        "Same plant, seeds and control period (10 ms) for every pair. Errors in N: "
        "true = F* - F_true (the simulation's truth: what the tissue felt, whatever the "
        "estimator says), tracking = F* - F^e, estimation = F^e - F^r (reference sensors); "
        "worst case over runs.",
        "",
    ]
    contrib: list[dict] = []
    if "traction" in summaries:
        contrib = contributions(summaries)
        parts += [
            "## Headline: simultaneous traction, pulling phase (8-25 s)",
            "",
            headline_table(summaries, controllers),
            "### The estimator's part and the controller's",
            "",
            f"The step from {BASELINE} to {CHALLENGER} changes both the estimator and the "
            f"controller. {BASELINE_OBSERVER} (the PID on the MPC's estimator) splits it: "
            f"{BASELINE} -> {BASELINE_OBSERVER} is the estimator's contribution, "
            f"{BASELINE_OBSERVER} -> {CHALLENGER} the controller's. True-force errors, "
            "worst over theta and seeds; ratio = to / from (below 1: better).",
            "",
            contributions_table(contrib),
        ]
    rows = targets(summaries)
    if rows:
        parts += [
            f"## Targets ({CHALLENGER} against {BASELINE} and {BASELINE_OBSERVER})",
            "",
            targets_table(rows),
        ]
    parts += [
        "## Limits: commands against the drivers' limits, and the largest true forces",
        "",
        limits_table(summaries, controllers),
    ]
    if "mismatch" in summaries:
        parts += [
            "## Mismatch: steady-state error of the holds (N), worst over theta",
            "",
            mismatch_table(summaries, controllers),
        ]
    if "step" in summaries:
        parts += [
            "## Step responses (calibration of the bench)",
            "",
            step_table(summaries, controllers),
        ]
    if "faults" in summaries:
        from traction.studies.faults import FG_MAX_N, FP_MAX_N, scenarios_table

        fault_rows = [r for c in controllers for r in summaries["faults"][c]["scenarios"]]
        parts += [
            "## Fault campaign (supervisor in the loop)",
            "",
            f"Limits in force: F_g_max = {FG_MAX_N} N, F_p_max = {FP_MAX_N} N; true forces.",
            "",
            scenarios_table(fault_rows),
            "",
            *_figures(out, "faults", controllers),
        ]
    if "resection" in summaries:
        res = summaries["resection"]
        parts += [
            "## Automatic resection (Algorithm 1) on the bridge tissue",
            "",
            "Outcomes per tissue and strategy over the seeds (success: cut off and moved out "
            "with no slip, split or break); F_g drift: |F_g - F_g*| / F_g* at the end of each "
            "cut, mean; F_p overshoot: the largest true F_p above the algorithm's pull target "
            "F_p*(i), from each pull to the next (the same schedule for every strategy, "
            "whatever target its controller tracks meanwhile).",
            "",
            resection.table(res),
            "",
            "![outcomes](resection/outcomes.png)",
            "",
            *[f"![{t}](resection/resection_{t}.png)" for t in res["outcomes"]],
            "",
        ]
    titles = {n: s.title for n, s in STUDIES.items()}
    for name in [n for n in summaries if n not in ("faults", "resection")]:
        parts += [
            f"## {titles.get(name, name)}: tracking errors, worst case",
            "",
            study_table(name, summaries, controllers),
            "",
        ]
        if name == "mismatch":
            parts += [
                "The PID's gains do not use the tissue model, so its rows are the same at "
                "every level.",
                "",
            ]
        if name in OWN_TABLES:  # the study's own tables (estimators, identifiers) per pair
            for c in controllers:
                table = out / c / name / "table.md"
                if table.exists():
                    body = table.read_text().split("\n", 2)[-1].strip()
                    parts += [f"### {titles.get(name, name)}: {c}", "", body, ""]
        parts += _figures(out, name, controllers)
    if timing is not None:
        parts += ["## Run time", "", timing_line(timing) + ".", ""]
    (out / "report.md").write_text("\n".join(parts))
    payload = {"summaries": summaries, "targets": rows, "contributions": contrib}
    if timing is not None:
        payload["timing"] = timing
    (out / "summary.json").write_text(json.dumps(payload, indent=2, default=str) + "\n")
    return out / "report.md"
