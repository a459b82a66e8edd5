"""``traction compare``: every study for every controller, one report side by side.

All runs of all studies and controllers go into one process pool (reproducibly seeded, so the
report does not depend on the number of workers); each (study, controller) is summarized into
``OUT/CONTROLLER/STUDY/`` and ``OUT/report.md`` puts the controllers side by side, the
resection study (every strategy built on the controllers) in ``OUT/resection/``, and every
summary in ``OUT/summary.json``.
"""

from __future__ import annotations

import datetime as _dt
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from traction import __version__
from traction.control import default_estimator
from traction.resection import STRATEGIES
from traction.studies import STUDIES, get_study, resection
from traction.studies.base import fmt, run_specs

#: controllers compared by default: the baseline and, as they land, its challengers
DEFAULT_CONTROLLERS = ("pid", "mpc", "mpc-adaptive")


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
    """Run the studies for the controllers, and the resection for every strategy built on
    them (``"resection"`` in ``studies``, with ``resection_seeds`` seeds per tissue); write
    the report; return summaries[study][ctrl] (and summaries["resection"] = its summary).
    All runs go through one pool (``executor``, or a local process pool)."""
    out = Path(out)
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
        strategies = [k for k, v in STRATEGIES.items() if v.controller in controllers]
        res_specs = resection.specs(
            resection_seeds, strategies=strategies, out_dir=str(out / "resection")
        )
    flat = [s for *_, specs in jobs for s in specs] + res_specs
    results = run_specs(flat, workers, progress, desc="compare", executor=executor)
    summaries: dict[str, dict[str, dict[str, Any]]] = {}
    i = 0
    for name, ctrl, folder, specs in jobs:
        chunk, i = results[i : i + len(specs)], i + len(specs)
        summaries.setdefault(name, {})[ctrl] = get_study(name).summarize(ctrl, chunk, folder)
    if res_specs:
        summaries["resection"] = resection.summarize(results[i:], out / "resection")
    write_report(out, summaries, controllers)
    return summaries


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
    """Traction profile, pulling phase, worst case over theta and repeats."""
    if "traction" not in summaries:
        return ""
    lines = [
        "| controller | F_p RMS tracking (N) | F_p max tracking (N) | F_g RMS tracking (N) | "
        "F_g max tracking (N) | F_p RMS estimation (N) | F_g RMS estimation (N) |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in controllers:
        s = summaries["traction"][c]
        lines.append(
            f"| {c} | {_w(s, 'Fp', 'tracking', 'rms')} | {_w(s, 'Fp', 'tracking', 'max')}"
            f" | {_w(s, 'Fg', 'tracking', 'rms')} | {_w(s, 'Fg', 'tracking', 'max')} | "
            f"{_w(s, 'Fp', 'estimation', 'rms')} | {_w(s, 'Fg', 'estimation', 'rms')} |"
        )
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


def targets(summaries: dict, challenger: str = "mpc", baseline: str = "pid") -> list[dict]:
    """The MPC issue's targets, measured from the summaries (same seeds for both)."""
    rows: list[dict] = []

    def add(name, value, op, limit):
        ok = value is not None and (value <= limit if op == "<=" else value == limit)
        rows.append({"target": name, "value": value, "op": op, "limit": limit, "met": ok})

    have = {
        n: c for n, c in summaries.items() if n != "resection" and challenger in c and baseline in c
    }
    if "traction" in have:
        a, b = have["traction"][challenger]["worst"], have["traction"][baseline]["worst"]
        add(
            "traction, pull phase: F_p RMS tracking, MPC / PID",
            a["Fp"]["tracking"]["rms"] / b["Fp"]["tracking"]["rms"],
            "<=",
            0.2,
        )
        add(
            "traction, pull phase: F_g max tracking, MPC / PID",
            a["Fg"]["tracking"]["max"] / b["Fg"]["tracking"]["max"],
            "<=",
            0.5,
        )
    if "grasp" in have:
        a = _grasp_max_at(have["grasp"][challenger], 0.1)
        b = _grasp_max_at(have["grasp"][baseline], 0.1)
        if a and b:
            add(
                "grasp at 1/10 Hz: F_g max tracking, MPC / PID (worst theta)",
                max(a[th] / b[th] for th in a if th in b),
                "<=",
                0.25,
            )
    if challenger in next(iter(summaries.values()), {}):
        viol = sum(
            s[challenger]["limits"]["input_limit_violations"]
            + s[challenger]["limits"]["move_limit_violations"]
            for s in summaries.values()
            if challenger in s
        )
        add("MPC: commands beyond the input or move limits, all runs", viol, "==", 0)
    if "mismatch" in summaries and challenger in summaries["mismatch"]:
        lv = summaries["mismatch"][challenger]["steady_state_error_by_level_N"]
        worst = max(max(lv[k]["Fg"], lv[k]["Fp"]) for k in ("-50%", "+50%") if k in lv)
        add("mismatch +-50 %: steady-state error of the holds (N)", worst, "<=", 0.01)
        ad = summaries["mismatch"].get("mpc-adaptive")
        if ad is not None:
            la = ad["steady_state_error_by_level_N"]
            ratio = max(max(la[k]["Fg"] / lv[k]["Fg"], la[k]["Fp"] / lv[k]["Fp"]) for k in lv)
            add(
                "mismatch, every level: adaptive / plain MPC steady-state error (worst force)",
                ratio,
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
                r50,
                "<=",
                0.999,
            )
    return rows


def targets_table(rows: list[dict]) -> str:
    lines = ["| target | measured | required | met |", "|---|---|---|---|"]
    for r in rows:
        v = r["value"]
        vs = f"{v:.3f}" if isinstance(v, float) else str(v)
        lines.append(
            f"| {r['target']} | {vs} | {r['op']} {r['limit']} | {'yes' if r['met'] else '**NO**'} |"
        )
    return "\n".join(lines) + "\n"


def limits_table(summaries: dict, controllers: Sequence[str]) -> str:
    lines = [
        "| study | controller | input-limit violations | move-limit violations | "
        "fallback steps | max true F_g (N) | max true F_p (N) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, per in summaries.items():
        if name == "resection":  # per tissue and strategy: its own table
            continue
        for c in controllers:
            lim = per[c]["limits"]
            lines.append(
                f"| {name} | {c} | {lim['input_limit_violations']} | "
                f"{lim['move_limit_violations']} | {lim['fallback_steps']} | "
                f"{lim['Fg_true_max_N']:.3f} | {lim['Fp_true_max_N']:.3f} |"
            )
    return "\n".join(lines) + "\n"


def write_report(out: Path, summaries: dict, controllers: Sequence[str]) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    now = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    parts = [
        "# traction: controller comparison on the simulated bench",
        "",
        f"traction {__version__}, {now}. Controllers: {', '.join(controllers)}. "
        "Same plant, seeds and control period (10 ms) for every controller. Errors in N: "
        "tracking = F* - F^e, estimation = F^e - F^r (reference sensors); worst case over runs.",
        "",
    ]
    if "traction" in summaries:
        parts += [
            "## Headline: simultaneous traction, pulling phase (8-25 s)",
            "",
            headline_table(summaries, controllers),
        ]
    rows = targets(summaries)
    if rows:
        parts += ["## Targets (MPC against the PID baseline)", "", targets_table(rows)]
    estimators = ", ".join(f"{c}: {default_estimator(c)}" for c in controllers)
    parts += [
        "## Limits: commands against the drivers' limits, and the largest true forces",
        "",
        limits_table(summaries, controllers),
        f"Each controller's estimator: {estimators}. The `tracking_true` figures in the "
        "summaries (F* - F_true) compare the controllers whatever their estimators say.",
        "",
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

        rows = [r for c in controllers for r in summaries["faults"][c]["scenarios"]]
        parts += [
            "## Fault campaign (supervisor in the loop)",
            "",
            f"Limits in force: F_g_max = {FG_MAX_N} N, F_p_max = {FP_MAX_N} N; true forces.",
            "",
            scenarios_table(rows),
        ]
    if "resection" in summaries:
        res = summaries["resection"]
        parts += [
            "## Automatic resection (Algorithm 1) on the bridge tissue",
            "",
            "Outcomes per tissue and strategy over the seeds (success: cut off and moved out "
            "with no slip, split or break); F_g drift: |F_g - F_g*| / F_g* at the end of each "
            "cut, mean; F_p overshoot: the largest F_p above a pull target.",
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
        for c in controllers:
            folder = Path(c) / name
            pngs = sorted((out / folder).glob("*.png"))
            parts += [f"![{name} {c} {p.stem}]({(folder / p.name).as_posix()})" for p in pngs]
            parts.append("")
    (out / "report.md").write_text("\n".join(parts))
    payload = {"summaries": summaries, "targets": rows}
    (out / "summary.json").write_text(json.dumps(payload, indent=2, default=str) + "\n")
    return out / "report.md"
