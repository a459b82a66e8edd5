"""``traction compare``: every study for every controller x estimator pair, one report.

The unit compared is a pair ``CONTROLLER+ESTIMATOR`` (:mod:`traction.control.pairs`; a bare
controller name is the controller with its own estimator), so the report can tell the
estimator's contribution from the controller's. All runs of all studies and pairs go into one
process pool (reproducibly seeded, so the report does not depend on the number of workers).
Each study goes through the :class:`~traction.studies.protocol.Study` protocol alone: one
run per pair (``OUT/NAME/STUDY/``, NAME as given), or once for all pairs (``OUT/STUDY/``:
the resection, every strategy built on the pairs' controllers). ``OUT/report.md`` puts the
pairs side by side and every study's own section; ``OUT/summary.json`` holds every summary,
keyed by study and by the names as given.
"""

from __future__ import annotations

import datetime as _dt
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from traction._version import __version__
from traction.control.pairs import pair_name, parse_pair
from traction.deprecation import moved_names
from traction.studies import REGISTRY, get_study, resection
from traction.studies.base import (
    Interrupted,
    default_workers,
    mark_written,
    run_specs,
    signal_name,
    summarize_part,
    with_lab,
    with_marker,
)
from traction.studies.targets import (
    BASELINE,
    BASELINE_OBSERVER,
    CHALLENGER,
    DEFAULT_CONTROLLERS,
    HEADLINE,
    contributions,
    contributions_table,
    headline_table,
    per_pair,
    targets,
    targets_table,
)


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


def compare(
    out: str | Path,
    controllers: Sequence[str] = DEFAULT_CONTROLLERS,
    studies: Sequence[str] | None = None,
    workers: int | None = None,
    progress: bool = True,
    options: dict[str, dict[str, Any]] | None = None,
    resection_seeds: int = resection.DEFAULT_SEEDS,
    executor=None,
    lab: dict[str, Any] | None = None,
) -> dict[str, dict[str, dict[str, Any]]]:
    """Run the studies (default: every one with ``in_compare``) for the controllers (pairs
    ``CONTROLLER+ESTIMATOR`` or bare controller names), ``options[STUDY]`` given to each;
    a study for all controllers runs once, given them as the option ``controllers`` (the
    resection: every strategy built on their controllers, ``resection_seeds`` seeds per
    tissue). Write the report; return summaries[study][name] with the names as given (and
    summaries[study] = its summary for a study run once). All runs go through one pool
    (``executor``, or a local process pool). ``lab``: a lab file's tables
    (``traction.lab.for_studies``), the lab's defaults under every study's own settings."""
    out = Path(out)
    controllers = list(check_controllers(controllers))  # a bad pair fails before any run
    names = list(studies or [n for n, s in REGISTRY.items() if s.in_compare])
    chosen = list({n: get_study(n) for n in names}.values())  # an unknown name: before any run
    options = {n: dict(o) for n, o in (options or {}).items()}
    options.setdefault("resection", {}).setdefault("seeds", resection_seeds)  # --seeds
    # (study, pair or None, folder, specs): the studies per pair first, then those run once
    jobs: list[tuple[Any, str | None, Path, list]] = []
    for study in chosen:
        if study.per_controller:
            for ctrl in controllers:
                folder = out / ctrl / study.name
                opts = options.get(study.name, {})
                jobs.append((study, ctrl, folder, study.specs(ctrl, str(folder), **opts)))
    for study in chosen:
        if not study.per_controller:
            folder = out / study.name
            opts = {"controllers": controllers, **options.get(study.name, {})}
            specs = study.specs(None, str(folder), **opts)
            if specs:  # none (no strategy for these controllers): nothing to summarize
                jobs.append((study, None, folder, specs))
    jobs = [(st, c, f, with_lab(specs, lab)) for st, c, f, specs in jobs]
    flat = [s for *_, specs in jobs for s in specs]
    clock = _Clock()
    stop: Interrupted | None = None
    try:
        results: list = run_specs(flat, workers, progress, desc="compare", executor=executor)
    except Interrupted as exc:  # Ctrl-C, SIGTERM: the runs that finished, reported as such
        stop, results = exc, exc.results
    since = time.time()
    try:
        return _report(out, jobs, results, stop, controllers, clock, flat, workers, executor)
    except KeyboardInterrupt as exc:
        if exc is stop:
            raise
        # a signal while the summaries and the report were written (the runs had ended): a
        # report or summary written before it is kept, marked; else a short one says so
        done = len(flat) if stop is None else stop.done
        note = (
            f"INCOMPLETE: stopped by {signal_name(exc)} while writing the report, after "
            f"{done} of {len(flat)} runs finished (their logs are in the study folders)"
        )
        mark_written(out / "report.md", since, lambda text: _note_first(text, note), _stub(note))
        alone = json.dumps({"summaries": {}, "incomplete": note}, indent=2) + "\n"
        mark_written(out / "summary.json", since, with_marker("incomplete", note), alone)
        raise


def _stub(note: str) -> str:
    """A report of nothing but ``note``: what an incomplete comparison writes where it has
    no report."""
    return f"# traction: controller comparison\n\n{note}.\n"


def _note_first(report: str, note: str) -> str:
    """``report`` with ``note`` under its title, where :func:`write_report` puts one."""
    title, _, rest = report.partition("\n")
    return f"{title}\n\n**{note}.**\n{rest}"


def _report(out, jobs, results, stop, controllers, clock, flat, workers, executor):
    """The studies' summaries and the report, of every run or (``stop``) of those that
    finished before a signal, which is raised again once the report is written."""
    summaries: dict[str, Any] = {}
    i = 0
    for study, ctrl, folder, specs in jobs:
        chunk, i = results[i : i + len(specs)], i + len(specs)
        if stop is None:
            summary = study.summarize(ctrl, chunk, folder)
        else:
            summary = summarize_part(study, ctrl, chunk, folder, stop.signal)
            if summary is None:
                continue
        if ctrl is None:
            summaries[study.name] = summary
        else:
            summaries.setdefault(study.name, {})[ctrl] = summary
    timing = clock.read(len(flat) if stop is None else stop.done, workers, executor is not None)
    if stop is None:
        write_report(out, summaries, controllers, timing)
        return summaries
    note = (
        f"INCOMPLETE: stopped by {stop.signal} after {stop.done} of {len(flat)} runs; the "
        "sections below are of the runs that finished"
    )
    try:
        write_report(out, summaries, controllers, timing, note=note)
    except Exception:  # noqa: BLE001 - a part need not make every table: say what there is
        out.mkdir(parents=True, exist_ok=True)
        (out / "report.md").write_text(
            _stub(note)
            + "\nStudies with finished runs: "
            + (", ".join(sorted(summaries)) or "none")
            + ".\n"
        )
        payload = {"summaries": summaries, "incomplete": note, "timing": timing}
        (out / "summary.json").write_text(json.dumps(payload, indent=2, default=str) + "\n")
    raise stop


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


def limits_table(summaries: dict, controllers: Sequence[str]) -> str:
    """Markdown: per study run per pair, and pair, the commands beyond the drivers' limits,
    the fallbacks, the tissue's outcomes and the largest true forces (a study run once for
    all pairs has its own table)."""
    lines = [
        "| study | pair | input-limit violations | move-limit violations | "
        "fallback steps | runs that lost the tissue (slips/splits/breaks) | "
        "supervisor reactions | max true F_g (N) | max true F_p (N) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, per in per_pair(summaries).items():
        for c in controllers:
            lim = per[c]["limits"]
            lines.append(
                f"| {name} | {c} | {lim['input_limit_violations']} | "
                f"{lim['move_limit_violations']} | {lim['fallback_steps']} | "
                f"{_lost(lim)} | {lim.get('supervisor_reactions', '-')} | "
                f"{lim['Fg_true_max_N']:.3f} | {lim['Fp_true_max_N']:.3f} |"
            )
    return "\n".join(lines) + "\n"


def _lost(lim: dict) -> str:
    if "runs_tissue_lost" not in lim:  # a summary written before outcomes were counted
        return "-"
    return (
        f"{lim['runs_tissue_lost']} of {lim['runs']} "
        f"({lim['slips']}/{lim['splits']}/{lim['breaks']})"
    )


def write_report(
    out: Path,
    summaries: dict,
    controllers: Sequence[str],
    timing: dict | None = None,
    note: str | None = None,
) -> Path:
    """``out/report.md``: the headline, the targets, the limits, then every study's own
    section (in its ``report_order``) and its tracking errors per pair (in the order run);
    ``out/summary.json``: every summary, the targets, the contributions and the run time."""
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
    if note:  # an incomplete comparison says so first
        parts[1:1] = ["", f"**{note}.**"]
    contrib: list[dict] = []
    if HEADLINE in summaries:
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
    ran = [(get_study(name), summary) for name, summary in summaries.items()]
    for study, summary in sorted(ran, key=lambda x: x[0].report_order):
        parts += [text for text in [study.report(summary, out)] if text]
    for study, summary in ran:
        if study.per_controller:
            parts += [text for text in [study.errors_report(summary, out)] if text]
    if timing is not None:
        parts += ["## Run time", "", timing_line(timing) + ".", ""]
    (out / "report.md").write_text("\n".join(parts))
    payload = {"summaries": summaries, "targets": rows, "contributions": contrib}
    if note:
        payload["incomplete"] = note
    if timing is not None:
        payload["timing"] = timing
    (out / "summary.json").write_text(json.dumps(payload, indent=2, default=str) + "\n")
    return out / "report.md"


#: names this module re-exported before issue 28, and where they live (deprecated here)
_MOVED = {
    "ADAPTIVE": "traction.studies.targets",
    "CONTRIBUTIONS": "traction.studies.targets",
    "resolve": "traction.studies.targets",
}


__getattr__ = moved_names(__name__, _MOVED)
