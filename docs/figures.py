"""The figures the docs state, written by this script rather than retyped (issue 28).

A figure in a docs page stands between two markers, inline or over lines:

    G(10, 30, 50 deg) = <!-- fig:G -->0.041, 0.075, 0.099<!-- /fig -->

and this script writes what stands there:

    python docs/figures.py            # rewrite every figure in docs/*.md and README.md
    python docs/figures.py --check    # exit 1 naming each figure that is stale (a test runs it)

Two kinds of figure:

- **live**: computed here from the code in a second or so (the model's G(theta), the fault
  campaign's scenarios, the settings' defaults), so ``--check`` recomputes them;
- **recorded**: a measurement too long for a test (a benchmark on the wall clock), saved as
  JSON under ``docs/figures/`` by the command named in the figure's table (a benchmark's
  ``--json``); the figure is that record rendered here, so the text cannot drift from the
  measurement, and ``--check`` renders the record again.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
RECORDS = DOCS / "figures"
PAGES = (*sorted(DOCS.glob("*.md")), ROOT / "README.md")
MARK = re.compile(r"<!-- fig:([A-Za-z0-9_-]+) -->(.*?)<!-- /fig -->", re.S)


# ---- live figures ------------------------------------------------------------------------


def fig_G() -> str:
    """The grasp ratio G(theta) of the bench's forceps at 10, 30 and 50 deg."""
    from traction.model.geometry import grasp_ratio
    from traction.plant import preset

    p = preset("bench").forceps
    return ", ".join(f"{grasp_ratio(p, t):.3f}" for t in (10.0, 30.0, 50.0))


def fig_fault_scenarios() -> str:
    """How many scenarios the fault campaign has, and how many run on the serial link."""
    from traction.studies.fault_injection import SCENARIOS

    link = sum(1 for s in SCENARIOS.values() if s.link)
    return f"{len(SCENARIOS)} scenarios, {link} of them on the serial link"


def fig_fault_scenarios_every() -> str:
    """How many of the campaign's scenarios apply to every controller."""
    from traction.studies.fault_injection import SCENARIOS

    return str(sum(1 for s in SCENARIOS.values() if s.controllers is None))


def fig_twin_scenarios() -> str:
    """How many fault scenarios hold the compiled supervisor to the reference step by step
    (``FAULTS`` in ``tests/supervisor/test_supervisor_compiled.py``)."""
    import ast

    tree = ast.parse((ROOT / "tests" / "supervisor" / "test_supervisor_compiled.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "FAULTS":
            return str(len(ast.literal_eval(node.value)))
    raise SystemExit("tests/supervisor/test_supervisor_compiled.py has no FAULTS list")


def fig_defaults() -> str:
    """The run's period and limits by default, and who owns each (a table)."""
    from traction.contracts import FG_MAX_N, FP_MAX_N, PERIOD_S
    from traction.supervisor import SupervisorSettings

    s = SupervisorSettings()
    rows = [
        ("control period", "`period_s`", f"{PERIOD_S} s", "the plant (`[plant] period_s`)"),
        ("F_g limit", "`Fg_max_N`", f"{FG_MAX_N} N", "`[supervisor]`, `--Fg-max-N`"),
        ("F_p limit", "`Fp_max_N`", f"{FP_MAX_N} N", "`[supervisor]`, `--Fp-max-N`"),
        ("lower driver speed", "`v1_max_mm_s`", f"{s.v1_max_mm_s} mm/s", "the plant's drivers"),
        ("upper driver speed", "`v2_max_mm_s`", f"{s.v2_max_mm_s} mm/s", "the plant's drivers"),
    ]
    head = "| quantity | name | default | set by |\n|---|---|---|---|\n"
    return "\n\n" + head + "".join(f"| {a} | {b} | {c} | {d} |\n" for a, b, c, d in rows)


# ---- recorded figures --------------------------------------------------------------------


def _record(name: str) -> dict:
    path = RECORDS / f"{name}.json"
    if not path.exists():
        raise SystemExit(f"{path.relative_to(ROOT)} is missing: record it (see its figure)")
    return json.loads(path.read_text())


def fig_log_cost(record: str = "log_cost") -> str:
    """Issue 28's measurement of the log rows' formatting (the C formatter against Python in
    the loop's thread and in its spare time): ``docs/figures/log_cost.json``, made by
    ``benchmarks/log_cost.py`` at the commit the record names (and issue 32's of the spill
    every 50 ms against the writer threads' every second: ``log_spill.json``)."""
    r = _record(record)
    names = {
        "memory": "in memory",
        "streamed": "streamed, rows in Python in the spare time",
        "streamed_c": "streamed, rows in C in the spare time (retired)",
        "streamed_python": "streamed, rows in Python in the cycle",
        "streamed_python_idle": "streamed, rows in Python in the spare time (kept)",
        "streamed_1s": "streamed, written out by the writer threads every second (before)",
    }
    out = [
        "",
        "",
        f"`{r['command']}` at commit {r.get('commit', '?')} ({r['machine']}, {r['date']}; medians"
        f" over {r['rounds']} rounds of {r['seconds']:g} s at 1 kHz, misses summed):",
        "",
        "| log | busy p50 (µs) | busy p99 (µs) | supervisor + log p50 (µs) | misses "
        "| busy p50 less the round's in-memory run (µs) |",
        "|---|---|---|---|---|---|",
    ]
    for kind, m in r["summary"].items():
        each = ", ".join(f"{x:+.0f}" for x in m["cost_each_us"])
        more = "-" if kind == "memory" else f"{m['cost_us']:+.1f} (rounds: {each})"
        out.append(
            f"| {names.get(kind, kind)} | {m['busy_p50_us']:.1f} | {m['busy_p99_us']:.1f} "
            f"| {m['other_p50_us']:.1f} | {m['misses']} | {more} |"
        )
    f = r["format_per_row"]
    parts = [f"{f['python_us']:.1f} µs in Python"]
    if "c_us" in f:
        parts.insert(0, f"{f['c_us']:.1f} µs in C")
    out += ["", f"Formatting a row, one at a time, on {f['rows']} of its rows: " + ", ".join(parts)]
    return "\n".join(out) + ".\n"


def fig_calibration() -> str:
    """The calibration study's table (bench against the paper's hardware): the study's
    ``summary.json`` as ``traction study calibration --seeds 5 --out DIR`` wrote it, copied to
    ``docs/figures/calibration.json``, rendered by the study's own table."""
    from traction.studies.calibration import table

    return "\n\n" + table(_record("calibration")).rstrip("\n") + "\n\n"


def fig_robustness() -> str:
    """The robustness study's table and lines as it prints them (``traction study robustness
    --controllers pid+paper,pid+observer,pid+transmission,mpc+observer``, 50 draws): its
    ``summary.json``, the per-run rows dropped, is ``docs/figures/robustness.json``."""
    from traction.studies import REGISTRY

    lines = REGISTRY["robustness"].lines(None, _record("robustness"), RECORDS)[1:]
    text = "\n".join(lines).splitlines()
    table = [x for x in text if x.startswith("|")]
    notes = [f"- {x}" for x in text if not x.startswith("|")]
    return "\n\n" + "\n".join(table) + "\n\n" + "\n".join(notes) + "\n\n"


def fig_calibration_coverage() -> str:
    """The calibration's coverage over drawn instruments: ``python
    benchmarks/calibration_coverage.py --json docs/figures/calibration_coverage.json`` (21
    draws, minutes), rendered by the benchmark's own table."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from calibration_coverage import table

    return "\n" + table(_record("calibration_coverage")) + "\n"


def fig_identifiers() -> str:
    """The three identifiers on the identification study's no-cut runs: seconds of pulling
    until k_t stays within 10 % ("-" never) and the median relative error, from
    ``docs/figures/identifiers.json`` (its command and commit inside)."""
    r = _record("identifiers")
    out = [
        "",
        "",
        f"`{r['command']}` at commit {r['commit']}:",
        "",
        "| run | input | viscoelastic RLS | Kelvin-Voigt RLS | EKF on the law |",
        "|---|---|---|---|---|",
    ]
    for key, sources in r["runs"].items():
        controller, label = key.split("/", 1)
        for source, methods in sources.items():
            cells = []
            for method in ("viscoelastic", "kelvin_voigt", "ekf"):
                f = methods[method]
                conv = "-" if f["kt_converge_s"] is None else f"{f['kt_converge_s']:.2f} s"
                cells.append(f"{conv}, {f['kt_rel_err']:.3f}")
            run = f"{controller} {label.removesuffix('_nocut')}"
            out.append(f"| {run} | {source} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n\n"


def fig_drift() -> str:
    """The drift monitor's margins on nominal runs and its campaign, from
    ``docs/figures/drift.json`` (``benchmarks/drift.py``; its command and commit inside)."""
    from traction.studies.fault_injection import TOLERANCE

    r = _record("drift")
    m, lim = r["margins"], r["limits"]
    tol = 1 + TOLERANCE
    out = [
        "",
        "",
        f"`{r['command']}` at commit {r['commit']} ({r['date']}):",
        "",
        f"Margins over {m['runs']} nominal runs (no fault; {len(m['false_alarms'])} false alarms):",
        "",
        "| check | largest nominal value | where | threshold |",
        "|---|---|---|---|",
    ]
    for stat, c in m["checks"].items():
        out.append(
            f"| {stat} | {c['nominal_max']:.3f} | {c['where']} | "
            f"`{c['setting']}` = {c['threshold']:g} |"
        )
    out += [
        "",
        f"The campaign's gauge drifts (limits F_g {lim['Fg_max_N']} N, F_p {lim['Fp_max_N']} N; "
        "a row is over when a true force passes its limit by more than 2 %):",
        "",
        "| pair | detected | bounded | missed | over the limit |",
        "|---|---|---|---|---|",
    ]
    for pair, rows in r["campaign"].items():
        n = {
            k: sum(1 for x in rows if x["outcome"] == k) for k in ("detected", "bounded", "missed")
        }
        over = [
            f"{x['scenario']} ({x['Fp_peak_N']:.2f} N)"
            for x in rows
            if x["Fp_peak_N"] > tol * lim["Fp_max_N"] or x["Fg_peak_N"] > tol * lim["Fg_max_N"]
        ]
        out.append(
            f"| {pair} | {n['detected']} | {n['bounded']} | {n['missed']} | "
            f"{', '.join(over) or 'none'} |"
        )
    return "\n".join(out) + "\n\n"


def fig_mutation() -> str:
    """mutmut's record per target, from ``docs/figures/mutation.json``
    (``benchmarks/mutation.py``; each target's commit inside)."""
    r = _record("mutation")
    out = [
        "",
        "",
        f"`{r['command']}`:",
        "",
        "| target | commit | mutants | killed | survived | justified | score | minutes |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, t in r["targets"].items():
        out.append(
            f"| {name} | {t['commit']} ({t['date']}) | {t['mutants']} | {t['killed']} | "
            f"{t['survived']} | {t['justified']} | {t['score']:.1%} | {t['minutes'] or '-'} |"
        )
    tot = r["total"]
    out.append(
        f"| all | | {tot['mutants']} | {tot['killed']} | {tot['survived']} | "
        f"{tot['justified']} | {tot['score']:.1%} | |"
    )
    left = [
        f"`{s['function']}`: `{s['line']}`"
        for t in r["targets"].values()
        for s in t["survivors"]
        if not s["why"]
    ]
    if left:
        out += ["", f"{len(left)} survivors are neither killed nor justified:", ""]
        out += [f"- {x}" for x in left[:60]]
        if len(left) > 60:
            out.append(f"- and {len(left) - 60} more (the record lists them)")
    return "\n".join(out) + "\n\n"


def fig_solvers() -> str:
    """One MPC step, several solvers, on the same recorded steps (``docs/figures/solvers.json``,
    its command and commit inside): median, p99, max and the ratio to the generated step."""
    r = _record("solvers")
    out = [
        "",
        "",
        f"`{r['command']}` at commit {r['commit']} ({r['machine']}, {r['date']}; N = {r['N']}, "
        f"{r['steps']} recorded steps):",
        "",
        "| solver | median (µs) | p99 (µs) | max (µs) | median / generated "
        "| first move's largest difference from the Python MPC (mm/s) |",
        "|---|---|---|---|---|---|",
    ]
    for k, v in r["solvers"].items():
        d = r["max_first_move_difference_mm_s"][k]
        out.append(
            f"| {k} | {v['median_us']:.1f} | {v['p99_us']:.1f} | {v['max_us']:.1f} "
            f"| {r['ratios_to_generated'][k]:.1f} | {d:.2g} |"
        )
    return "\n".join(out) + "\n\n"


def fig_osqp_ratio() -> str:
    """How many times the generated step is faster than the Python MPC's osqp step."""
    return f"{_record('solvers')['ratios_to_generated']['osqp']:.1f}x"


def fig_compare_time() -> str:
    """``traction compare``'s run time from a fresh clone (``docs/figures/compare_time.json``:
    the README's command timed, and compare's own ``timing`` from its ``summary.json``)."""
    r = _record("compare_time")
    t = r["timing"]
    m, sec = divmod(round(r["install_and_compare_wall_s"]), 60)
    return (
        f"{m} min {sec} s for the README's command (`{r['command']}`, the install and the "
        f"first builds of the compiled steps included; commit {r['commit']}, {r['date']}), of "
        f"which the {t['runs']} runs took {t['wall_s']:.0f} s and {t['cpu_s'] / 60:.1f} "
        f"CPU-minutes on {t['workers']} workers, as `compare` itself reports at the end"
    )


def fig_loop_limit() -> str:
    """``python benchmarks/loop_limit.py --json docs/figures/loop_limit.json`` (60 s each,
    back to back, not pinned): misses and busy time of each loop at 1 kHz."""
    r = _record("loop_limit")
    out = [
        "",
        "",
        f"`{r['command']}` at commit {r['commit']} ({r['machine']}, {r['date']}):",
        "",
        "| run | misses | of cycles | misses (%) | busy p50 (µs) | busy p99 (µs) |",
        "|---|---|---|---|---|---|",
    ]
    names = {
        "bare": "bare loop (first)",
        "pid": "PID",
        "mpc": "generated MPC",
        "serial": "PID over the pty",
        "bare_again": "bare loop (last)",
    }
    for k, label in names.items():
        if k not in r:
            continue
        x = r[k]
        busy = f"{x['busy_p50_us']:.1f} | {x['busy_p99_us']:.1f}" if "busy_p50_us" in x else "- | -"
        out.append(f"| {label} | {x['misses']} | {x['cycles']} | {x['misses_pct']:.3f} | {busy} |")
    m = r["mpc"]
    out += [
        "",
        f"The generated MPC's step p50 {m['step_p50_us']:.1f} µs (p99 {m['step_p99_us']:.1f}); "
        f"its cycle's busy p50 is {m['busy_p50_us'] / m['step_p50_us']:.1f}x the step. Per "
        "phase, p50 (µs): PID "
        + ", ".join(f"{k} {v:.1f}" for k, v in r["pid"]["phases_p50_us"].items())
        + "; MPC "
        + ", ".join(f"{k} {v:.1f}" for k, v in m["phases_p50_us"].items())
        + ".",
        "",
    ]
    return "\n".join(out)


FIGURES: dict[str, Callable[[], str]] = {
    "G": fig_G,
    "fault-scenarios": fig_fault_scenarios,
    "fault-scenarios-every": fig_fault_scenarios_every,
    "twin-scenarios": fig_twin_scenarios,
    "defaults": fig_defaults,
    "log-cost": fig_log_cost,
    "log-spill": lambda: fig_log_cost("log_spill"),
    "calibration": fig_calibration,
    "robustness": fig_robustness,
    "calibration-coverage": fig_calibration_coverage,
    "identifiers": fig_identifiers,
    "drift": fig_drift,
    "mutation": fig_mutation,
    "solvers": fig_solvers,
    "osqp-ratio": fig_osqp_ratio,
    "compare-time": fig_compare_time,
    "loop-limit": fig_loop_limit,
}


COMMENT = re.compile(r"<!--(.*?)-->", re.S)
OPEN, CLOSE = re.compile(r" fig:[A-Za-z0-9_-]+ "), " /fig "


def check_markers(text: str, page: str) -> None:
    """Every comment that names a figure is exactly an opening ``<!-- fig:NAME -->`` or a
    closing ``<!-- /fig -->``, and they alternate: a misspelt or unclosed marker is an
    error naming its line, never a figure silently skipped or text swallowed."""
    opened = None
    for m in COMMENT.finditer(text):
        body, line = m.group(1), text.count("\n", 0, m.start()) + 1
        if "fig" not in body:
            continue
        if OPEN.fullmatch(body):
            if opened is not None:
                raise SystemExit(f"{page}:{opened}: a figure opened here is not closed")
            opened = line
        elif body == CLOSE:
            if opened is None:
                raise SystemExit(f"{page}:{line}: <!-- /fig --> closes no figure")
            opened = None
        else:
            raise SystemExit(
                f"{page}:{line}: <!--{body}--> is not a figure marker: write "
                "<!-- fig:NAME --> and <!-- /fig --> (one space inside each end)"
            )
    if opened is not None:
        raise SystemExit(f"{page}:{opened}: a figure opened here is not closed")


def render(text: str, page: str, cache: dict[str, str]) -> tuple[str, list[str]]:
    """``text`` with each figure written; and the figures that were stale."""
    check_markers(text, page)
    stale: list[str] = []

    def one(m: re.Match) -> str:
        name = m.group(1)
        if name not in FIGURES:
            raise SystemExit(f"{page}: unknown figure {name!r}; known: {sorted(FIGURES)}")
        if name not in cache:
            cache[name] = FIGURES[name]()
        if m.group(2) != cache[name]:
            stale.append(f"{page}: {name}")
        return f"<!-- fig:{name} -->{cache[name]}<!-- /fig -->"

    return MARK.sub(one, text), stale


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="only say which figures are stale")
    args = ap.parse_args(argv)
    cache: dict[str, str] = {}
    stale: list[str] = []
    for path in PAGES:
        text = path.read_text()
        new, bad = render(text, str(path.relative_to(ROOT)), cache)
        stale += bad
        if new != text and not args.check:
            path.write_text(new)
    if args.check and stale:
        print("stale figures (python docs/figures.py rewrites them):", file=sys.stderr)
        print("\n".join(f"  {s}" for s in stale), file=sys.stderr)
        return 1
    if not args.check:
        print(f"{len(cache)} figures written" + (f"; {len(stale)} were stale" if stale else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
