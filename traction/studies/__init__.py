"""The paper's experiments as studies, and ``traction compare`` over every controller.

Each study module defines its runs and its summary; :func:`run_study` executes one study for
one controller and writes run logs, figures, ``table.md`` and ``summary.json`` to a folder.
``resection`` and ``robustness`` (controller x estimator pairs over seeded draws) are not
in :data:`STUDIES` (one controller each, all run by ``traction compare``): each has its own
``run`` and CLI branch.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from traction.studies import (
    estimation,
    faults,
    grasp,
    identification,
    mismatch,
    pull,
    step,
    traction_profile,
)
from traction.studies.base import RunSpec, Study, fit_to_grip, run_specs

STUDIES: dict[str, Study] = {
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
    )
}


def get_study(name: str) -> Study:
    try:
        return STUDIES[name]
    except KeyError:
        raise ValueError(f"unknown study {name!r}; known: {sorted(STUDIES)}") from None


def run_study(
    name: str,
    controller: str,
    out: str | Path,
    workers: int | None = None,
    progress: bool = True,
    **options: Any,
) -> dict[str, Any]:
    """Run study ``name`` for ``controller``; write its outputs to ``out``.

    Parameters
    ----------
    name : str
        A study of :data:`STUDIES`.
    controller : str
        A controller or a pair ``CONTROLLER+ESTIMATOR``.
    out : str or Path
        The study's folder: run logs, figures, ``table.md``, ``summary.json``.
    workers : int, optional
        Processes (default: every core); the results do not depend on it.
    progress : bool
        A progress bar on stderr.
    **options
        The study's own options; ``preset=NAME`` (every study but identification takes it)
        runs it on another plant preset, F_p* scaled to half the tissue's grip.

    Returns
    -------
    dict
        The summary (also in ``out/summary.json``).

    Raises
    ------
    ValueError
        An unknown study, controller or option.
    """
    import dataclasses

    study = get_study(name)
    out = Path(out)
    plant = options.pop("preset", None)
    if plant is not None and name == "identification":
        raise ValueError(
            "the identification study runs its own presets (bench_kv, bench, chicken, beef): "
            "--preset does not apply to it"
        )
    specs = study.specs(controller, str(out), **options)
    if plant is not None:  # the same experiment on another tissue, within its grip
        specs = [fit_to_grip(dataclasses.replace(s, preset=plant)) for s in specs]
    results = run_specs(specs, workers, progress, desc=f"{name} ({controller})")
    return study.summarize(controller, results, out)


__all__ = ["STUDIES", "RunSpec", "Study", "get_study", "run_specs", "run_study"]
