"""A study's result, typed: what :func:`traction.studies.run_study` returns.

:class:`StudyResult` holds the study's summary exactly as ``summary.json`` holds it, with
typed fields for what every study has (its name, controller, folder, rows) and three views:
``to_dict()`` (the summary; ``json.dumps(r.to_dict(), indent=2) + "\\n"`` is ``summary.json``
byte for byte), ``to_pandas()`` (its rows, one a run, flattened: ``Fp.tracking.rms``) and
``plot()`` (its figure). It is the summary dict too (``r["worst"]``, ``json.dumps(r)``), as
``run_study`` returned before.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

#: the summary key of a study's rows, where it is not ``runs`` (a study's own table)
ROWS_KEY = {"calibration": "table"}


@dataclasses.dataclass(init=False, eq=False, repr=False)
class StudyResult(dict):
    """A study's result: the summary itself (a ``dict``, what ``summary.json`` holds and what
    ``run_study`` returned before: indexing, ``==`` with a dict, ``json.dumps`` work as they
    did), with the study's ``study`` name, ``controller`` (None for a study run once for
    all) and ``out`` folder as typed fields."""

    study: str
    controller: str | None
    out: Path

    def __init__(
        self, study: str, controller: str | None, out: str | Path, summary: Mapping[str, Any]
    ) -> None:
        super().__init__(summary)
        self.study, self.controller, self.out = study, controller, Path(out)

    def __repr__(self) -> str:
        return (
            f"StudyResult(study={self.study!r}, controller={self.controller!r}, "
            f"out={str(self.out)!r}, {len(self.rows)} rows)"
        )

    def __reduce__(self):  # a pickle (a result sent back from a worker) keeps the fields
        return (type(self), (self.study, self.controller, self.out, dict(self)))

    @property
    def summary(self) -> dict[str, Any]:
        """The summary as a plain dict (a shallow copy)."""
        return dict(self)

    @property
    def rows(self) -> list[dict[str, Any]]:
        """Its rows: one a run (``runs``), or the study's own table (calibration's figures)."""
        rows = self.get(ROWS_KEY.get(self.study, "runs"), [])
        return list(rows) if isinstance(rows, list) else []

    def to_dict(self) -> dict[str, Any]:
        """The summary as plain JSON data: ``summary.json``'s content (a copy)."""
        from traction.runlog import _jsonable

        return json.loads(json.dumps(_jsonable(dict(self))))

    def to_json(self) -> str:
        """The text of ``summary.json``."""
        return json.dumps(self.to_dict(), indent=2) + "\n"

    def to_pandas(self):
        """Its rows as a DataFrame, nested fields flattened (``Fp.tracking.rms``); pandas
        is in the ``export`` extra."""
        try:
            import pandas as pd
        except ImportError:
            from traction.extras import install_hint

            raise ImportError(
                f"StudyResult.to_pandas needs pandas: {install_hint('export')}"
            ) from None
        return pd.json_normalize(self.to_dict().get(ROWS_KEY.get(self.study, "runs"), []))

    def plot(self, path: str | Path | None = None):
        """Its figure: each row's true tracking error of F_g and F_p (RMS, N), or the
        study's own measure where it has no tracking (calibration: bench / paper). Written
        to ``path`` if given, else returned (a matplotlib Figure)."""
        from traction.plotting import subplots

        rows = self.rows
        labels, series, unit = _series(self.study, rows)
        fig, ax = subplots(figsize=(9, 0.9 + 0.28 * max(len(rows), 1)), constrained_layout=True)
        y = list(range(len(labels)))
        width = 0.8 / max(len(series), 1)
        for i, (name, values) in enumerate(series.items()):
            ax.barh([v + i * width for v in y], values, width, label=name)
        ax.set_yticks([v + width * (len(series) - 1) / 2 for v in y], labels, fontsize=7)
        ax.invert_yaxis()
        ax.set_xlabel(unit)
        who = f" ({self.controller})" if self.controller else ""
        ax.set_title(f"study {self.study}{who}: {len(rows)} rows", fontsize=9)
        if series:
            ax.legend(fontsize=7)
        if path is not None:
            fig.savefig(path, dpi=100)
        return fig


def _series(study: str, rows: list[dict]) -> tuple[list[str], dict[str, list[float]], str]:
    """(row labels, {series: values}, axis label) of the result's figure."""
    nan = float("nan")
    if study in ROWS_KEY:  # a table of figures: bench against the paper
        return (
            [str(r.get("figure", i)) for i, r in enumerate(rows)],
            {"bench / paper": [float(r.get("ratio") or nan) for r in rows]},
            "bench / paper (ratio)",
        )

    def rms(row: dict, f: str) -> float:
        if f"{f}_track_true_rms_N" in row:  # robustness' flat rows
            return float(row[f"{f}_track_true_rms_N"])
        m = row.get(f, {})
        t = m.get("tracking_true") or m.get("tracking") or {}
        v = t.get("rms")
        return nan if v is None else float(v)

    labels = [
        str(r.get("label", i)) + (f" [{r['pair']}]" if "pair" in r else "")
        for i, r in enumerate(rows)
    ]
    series = {f"{f} true tracking RMS": [rms(r, f) for r in rows] for f in ("Fg", "Fp")}
    return labels, series, "tracking error against the truth, RMS (N)"
