"""The paper's experiments as studies, and ``traction compare`` over every controller.

Every study is a :class:`~traction.studies.protocol.Study` in :data:`REGISTRY`: its runs
(``specs``), its summary (``summarize``) and its part of the compare report (``report``).
:func:`run_study` runs one and writes its run logs, figures, ``table.md`` and
``summary.json`` to a folder; ``traction study NAME`` and ``traction compare`` go through the
registry alone. Most studies run per controller (:data:`STUDIES`); the resection (every
strategy), the robustness (pairs x draws) and the calibration (``pid+paper``) run once for
all controllers (``per_controller = False``).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from traction.studies import (
    calibration,
    estimation,
    faults,
    grasp,
    identification,
    mismatch,
    pull,
    resection,
    robustness,
    step,
    traction_profile,
)
from traction.studies.base import (
    Interrupted,
    RunSpec,
    incomplete,
    mark_written,
    run_specs,
    signal_name,
    summarize_part,
    with_lab,
    with_marker,
)
from traction.studies.protocol import RunStudy, Study
from traction.studies.result import StudyResult

#: every study, by name (``traction study NAME``), in the order compare runs and reports them
REGISTRY: dict[str, Study] = {
    s.name: s
    for s in (
        step.STUDY,
        grasp.STUDY,
        pull.STUDY,
        traction_profile.STUDY,
        mismatch.STUDY,
        estimation.STUDY,
        identification.STUDY,
        faults.STUDY,
        resection.STUDY,
        robustness.STUDY,
        calibration.STUDY,
    )
}

#: the studies run once per controller (a pair)
STUDIES: dict[str, Study] = {n: s for n, s in REGISTRY.items() if s.per_controller}


def get_study(name: str) -> Study:
    try:
        return REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown study {name!r}; known: {sorted(REGISTRY)}") from None


def run_study(
    name: str,
    controller: str,
    out: str | Path,
    workers: int | None = None,
    progress: bool = True,
    executor=None,
    **options: Any,
) -> StudyResult:
    """Run study ``name`` for ``controller``; write its outputs to ``out``.

    Parameters
    ----------
    name : str
        A study of :data:`REGISTRY`.
    controller : str
        A controller or a pair ``CONTROLLER+ESTIMATOR``; not used by a study run once for all
        controllers (``per_controller = False``), which takes them as the option
        ``controllers``.
    out : str or Path
        The output folder: run logs, figures, ``table.md`` and ``summary.json``.
    workers : int, optional
        Processes (default: every core); the summary does not depend on it.
    progress : bool
        A progress bar on stderr.
    executor : concurrent.futures.Executor, optional
        Where the runs go (e.g. a Dask client's), instead of a local process pool.
    **options
        The study's own (``Study.specs``); ``preset=NAME`` runs a study of closed-loop runs
        on another plant preset; ``lab=TABLES`` (``traction.lab.for_studies``) gives every
        run a lab file's settings, under the study's own.

    Returns
    -------
    StudyResult
        The study's result: its summary (as in ``summary.json``; the result reads as that
        mapping too), ``to_dict()``, ``to_pandas()`` and ``plot()``.
    """
    study = get_study(name)
    out = Path(out)
    lab = options.pop("lab", None)
    specs = with_lab(study.specs(controller, str(out), **options), lab)
    desc = f"{name} ({controller})" if study.per_controller else name
    try:
        results = run_specs(specs, workers, progress, desc=desc, executor=executor)
    except Interrupted as stop:
        _write_incomplete(study, controller, out, specs, stop)
        raise
    since = time.time()
    try:
        summary = study.summarize(controller, results, out)
    except KeyboardInterrupt as exc:  # a signal once every run finished: their logs are kept
        # a summary the study wrote before the signal (its figures come after) is kept,
        # marked; else the marker alone
        marker = incomplete({"study": study.name}, signal_name(exc), len(results), len(specs))
        marker["incomplete"]["while"] = "summarizing"
        alone = StudyResult(study.name, controller, out, marker).to_json()
        edit = with_marker("incomplete", marker["incomplete"])
        mark_written(out / "summary.json", since, edit, alone)
        raise
    return StudyResult(name, controller if study.per_controller else None, out, summary)


def _write_incomplete(study: Study, controller: str, out: Path, specs: list, stop) -> None:
    """The summary of the runs that finished before a signal, marked incomplete, written to
    ``out/summary.json`` (a study that cannot summarize a part: the marker alone)."""
    summary = summarize_part(study, controller, stop.results, out, stop.signal)
    summary = summary or incomplete({"study": study.name}, stop.signal, 0, len(specs))
    out.mkdir(parents=True, exist_ok=True)
    result = StudyResult(study.name, controller, out, summary)
    (out / "summary.json").write_text(result.to_json())


__all__ = [
    "REGISTRY",
    "STUDIES",
    "RunSpec",
    "RunStudy",
    "Study",
    "StudyResult",
    "get_study",
    "run_specs",
    "run_study",
]
