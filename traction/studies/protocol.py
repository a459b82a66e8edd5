"""The study protocol: all that :func:`traction.studies.run_study`, ``traction study NAME``
and ``traction compare`` know of a study, so that none of them special-cases one.

A :class:`Study` has a ``name`` and a ``title``, makes its runs (``specs``: objects with a
``run()``, executed by :func:`traction.studies.base.run_specs`), summarizes their results
(``summarize``: the summary dict, written with its tables and figures to a folder) and gives
its part of the compare report (``report``, ``errors_report``). One attribute says how it
meets the controllers: ``per_controller = True`` runs it once per controller (a pair); False
runs it once for all of them, given as the option ``controllers`` (the resection's strategies,
the robustness' pairs; calibration runs its own), the ``controller`` argument unused.

:class:`RunStudy` is the study of closed-loop runs (:class:`~traction.studies.base.RunSpec`)
per controller that most study modules define from their ``specs`` and ``summarize``.
"""

from __future__ import annotations

import abc
import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from traction.studies.base import RunSpec, fit_to_grip
from traction.studies.summary import fmt, worst_lines


class Study(abc.ABC):
    """A named study: its runs, its summary, its part of the compare report.

    In compare a per-controller study's summary is ``{PAIR: summary}`` (the pairs in the
    order given; its folders ``OUT/PAIR/NAME``), a study for all controllers has one summary
    (its folder ``OUT/NAME``); ``report`` and ``errors_report`` take that ``summary`` and
    compare's folder ``out``.
    """

    name: str
    title: str
    #: True: specs and summarize once per controller; False: once, for every controller
    per_controller: bool = True
    #: compare runs it when no ``--studies`` are given
    in_compare: bool = True
    #: its runs count in compare's targets on the nominal studies (the faults' do not)
    nominal: bool = True
    #: where its own section (``report``) stands in compare's report: lower first
    report_order: int = 100

    @abc.abstractmethod
    def specs(self, controller: str | None, out_dir: str | None = None, **options: Any) -> list:
        """Its runs (each with ``run()``), logs saved under ``out_dir`` if given."""

    @abc.abstractmethod
    def summarize(
        self, controller: str | None, results: list[dict[str, Any]], out_dir: Path
    ) -> dict[str, Any]:
        """The summary of the runs' results (in spec order), written to ``out_dir``."""

    def report(self, summary: Any, out: Path) -> str:
        """Its own section of compare's report (its tables and figures); "" for none."""
        return ""

    def errors_report(self, summary: Any, out: Path) -> str:
        """Its section of compare's tracking errors, worst case, per pair; "" for none."""
        return ""

    def cli_options(self, args: Any) -> dict[str, Any]:
        """The options ``traction study NAME`` gives it from its flags (``args``: parsed)."""
        return {}

    def lines(self, controller: str, summary: dict[str, Any], out: Path) -> list[str]:
        """What ``traction study NAME`` prints once the study has run."""
        return [f"study {self.name}: {len(summary['runs'])} runs -> {out / 'summary.json'}"]


@dataclasses.dataclass(frozen=True)
class RunStudy(Study):
    """A study of closed-loop runs per controller: ``make_specs(controller, out_dir,
    **options)`` and ``make_summary(controller, results, out_dir)`` (its module's functions).
    Every such study takes the option ``preset``: the same runs on another plant preset,
    their F_p* within the tissue's grip (:func:`~traction.studies.base.fit_to_grip`), unless
    it runs presets of its own (``own_presets``: which, for the error)."""

    name: str
    title: str
    make_specs: Callable[..., list[RunSpec]]
    make_summary: Callable[[str, list[dict[str, Any]], Path], dict[str, Any]]
    #: the forces of its tracking-error table in the report, and (heading, summary key)
    #: columns after them
    forces: tuple[str, ...] = ("Fg", "Fp")
    error_columns: tuple[tuple[str, str], ...] = ()
    #: a paragraph under that table
    note: str = ""
    #: its own ``table.md`` per pair, under that table
    own_table: bool = False
    own_presets: str = ""
    nominal: bool = True
    report_order: int = 100

    def specs(
        self,
        controller: str | None,
        out_dir: str | None = None,
        preset: str | None = None,
        **options: Any,
    ) -> list[RunSpec]:
        if preset is not None and self.own_presets:
            raise ValueError(
                f"the {self.name} study runs its own presets ({self.own_presets}): "
                "--preset does not apply to it"
            )
        specs = self.make_specs(controller, out_dir, **options)
        if preset is not None:  # the same experiment on another tissue, within its grip
            specs = [fit_to_grip(dataclasses.replace(s, preset=preset)) for s in specs]
        return specs

    def summarize(
        self, controller: str | None, results: list[dict[str, Any]], out_dir: Path
    ) -> dict[str, Any]:
        return self.make_summary(controller, results, out_dir)

    def errors_report(self, summary: dict[str, dict], out: Path) -> str:
        parts = [
            f"## {self.title}: tracking errors, worst case",
            "",
            errors_table(summary, self.forces, self.error_columns),
            "",
        ]
        if self.note:
            parts += [self.note, ""]
        if self.own_table:  # the study's own tables (estimators, identifiers) per pair
            for c in summary:
                table = out / c / self.name / "table.md"
                if table.exists():
                    body = table.read_text().split("\n", 2)[-1].strip()
                    parts += [f"### {self.title}: {c}", "", body, ""]
        parts += figure_links(out, self.name, list(summary))
        return "\n".join(parts)

    def cli_options(self, args: Any) -> dict[str, Any]:
        # no --preset: the study's own plants (the identification study runs four presets;
        # before, the default "bench" silently replaced its chicken and beef)
        preset = getattr(args, "preset", None)
        return {} if preset is None else {"preset": preset}

    def lines(self, controller: str, summary: dict[str, Any], out: Path) -> list[str]:
        head = (
            f"study {self.name} ({controller}): {len(summary['runs'])} runs -> "
            f"{out / 'summary.json'}, {out / 'table.md'}, figures in {out}"
        )
        return [head, *self.summary_lines(summary)]

    def summary_lines(self, summary: dict[str, Any]) -> list[str]:
        """The figures ``lines`` prints under its first line: the worst case, the outcomes."""
        return worst_lines(summary)


def errors_table(
    per: dict[str, dict],
    forces: Sequence[str] = ("Fg", "Fp"),
    columns: Sequence[tuple[str, str]] = (),
) -> str:
    """Markdown: one row per pair, the worst tracking error's mean, RMS and max of each
    force, then ``columns`` ((heading, summary key))."""
    head = ["controller"]
    for f in forces:
        head += [f"{f} mean", f"{f} RMS", f"{f} max"]
    head += [h for h, _ in columns]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c, s in per.items():
        w = s["worst"]
        row = [c] + [fmt(w[f]["tracking"][st]) for f in forces for st in ("mean", "rms", "max")]
        row += [fmt(s[key]) for _, key in columns]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def figure_links(out: Path, name: str, controllers: Sequence[str]) -> list[str]:
    """Markdown image links to every figure a study wrote, per pair."""
    lines: list[str] = []
    for c in controllers:
        folder = Path(c) / name
        pngs = sorted((out / folder).glob("*.png"))
        lines += [f"![{name} {c} {p.stem}]({(folder / p.name).as_posix()})" for p in pngs]
        lines.append("")
    return lines
