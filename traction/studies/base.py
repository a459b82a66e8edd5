"""Study machinery: run specifications and a reproducible parallel runner.

A study (:class:`traction.studies.protocol.Study`) is a list of specs (one run each, fully
described, seeded) and a summarizer. :func:`execute` runs one spec in any process;
:func:`run_specs` runs many in a process pool with a progress bar and returns results in spec
order, so the same specs give the same summary whatever the number of workers. The summaries'
helpers are :mod:`traction.studies.summary`'s (their old names here are deprecated).
"""

from __future__ import annotations

import abc
import dataclasses
import json
import math
import os
import sys
from collections.abc import Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

from traction.control.modes import ModeSchedule
from traction.deprecation import moved_names
from traction.lab import apply as lab_apply
from traction.lab import plant_overrides as lab_plant
from traction.metrics import run_metrics, solver_steps, tissue_outcomes
from traction.model.params import ModelParams
from traction.plant import SimulatedPlant, preset
from traction.reference import Reference, Scaled
from traction.run import RigSpec, assemble
from traction.settings import override

#: log columns a worker sends back for figures and study-specific figures
TRACE_COLUMNS = (
    "t_s",
    "Fg_bound_N",
    "Fp_bound_N",
    "Fg_target_N",
    "Fp_target_N",
    "Fg_est_N",
    "Fp_est_N",
    "Fg_ref_N",
    "Fp_ref_N",
    "Fg_true_N",
    "Fp_true_N",
    "dl_mm",
    "du_mm",
    "dp_true_mm",
    "ts_true_mm",
    "u1_mm_s",
    "u2_mm_s",
    "u1_applied_mm_s",
    "u2_applied_mm_s",
    "ctrl_status",
    # the measurement itself, so estimators can be replayed on the same data
    "seq",
    "Fd_N",
    "ts_mm",
    "cam_frame_id",
    "cam_age_s",
    "flags",
)


class StudyRun(abc.ABC):
    """One run of a study: the family every study's runs belong to (issue 28).

    What runs is a :class:`~traction.run.RigSpec` (:meth:`rig_spec`: the composition root
    builds it, as for ``traction simulate``); the rest is how the study reads it: its
    ``label``, ``out_dir`` (its log is saved under ``out_dir/runs/label``) and ``lab`` (a lab
    file's tables, under the study's own). :meth:`run` executes it in any process (a spec is
    picklable) and returns the study's result dict. :class:`RunSpec` (a closed-loop run),
    its fault-campaign form and the resection's run are its members.
    """

    label: str
    out_dir: str | None
    lab: dict[str, Any]

    @abc.abstractmethod
    def rig_spec(self) -> RigSpec:
        """The run as the composition root takes it."""

    @abc.abstractmethod
    def run(self) -> dict[str, Any]:
        """Execute this run: its result dict."""


@dataclasses.dataclass(frozen=True)
class RunSpec(StudyRun):
    """One closed-loop run of a study, fully described (picklable)."""

    study: str
    controller: str
    label: str
    theta_deg: float
    seed: int
    reference: Reference
    schedule: ModeSchedule
    duration_s: float
    window: tuple[float | None, float | None] = (None, None)
    preset: str = "bench"
    freq_hz: float | None = None
    plant_overrides: dict[str, Any] = dataclasses.field(default_factory=dict)
    extra: dict[str, Any] = dataclasses.field(default_factory=dict)
    out_dir: str | None = None
    estimator: str | None = None  # default: the controller's own (control.default_estimator)
    controller_options: dict[str, Any] = dataclasses.field(default_factory=dict)
    #: a lab settings file's tables (traction.lab): the lab's defaults under the study's own
    lab: dict[str, Any] = dataclasses.field(default_factory=dict)
    #: the instrument's calibration (RigSpec.calibration): None = auto where it is read
    calibration: str | None = None

    def run(self) -> dict[str, Any]:
        """Execute this run (in any process): its result dict."""
        return execute_run(self)

    def plant_settings(self):
        """The preset, the lab file's [plant] fields, the study's own overrides, theta."""
        s = lab_plant(preset(self.preset), self.lab)
        s = override(s, self.plant_overrides, "plant") if self.plant_overrides else s
        return override(s, {"forceps": {"theta_deg": self.theta_deg}}, "plant")

    def model(self) -> ModelParams:
        """The controller's model: the plant's forceps and tissue, or as the spec's
        ``controller_options`` set it (``model_params``; ``model_scale``: factors on the
        plant preset's own)."""
        model = self.plant_settings().forceps
        if self.controller_options.get("model_params"):
            model = model.with_(**self.controller_options["model_params"])
        if self.controller_options.get("model_scale"):
            scale = self.controller_options["model_scale"]
            model = model.with_(**{k: f * getattr(model, k) for k, f in scale.items()})
        return model

    def rig_spec(self) -> RigSpec:
        """The run as the composition root takes it (``controller`` may be a pair)."""
        spec = RigSpec(
            plant=self.plant_settings(),
            controller=self.controller,
            estimator=self.estimator,
            reference=self.reference,
            duration_s=self.duration_s,
            seed=self.seed,
            schedule=self.schedule,
            model=self.model(),
            calibration=self.calibration,
        )
        return lab_apply(spec, self.lab)


#: a study's pull on a tissue preset stays below this fraction of the grip at its F_g*: the
#: true F_g lags its target and falls with F_p (the coupling: up to 0.12 N on the paper's
#: hardware), and the grip falls with it
GRIP_MARGIN = 0.5


def with_lab(specs: Sequence[Any], lab: dict[str, Any] | None) -> list[Any]:
    """The specs with a lab file's tables (every spec type has a ``lab`` field)."""
    if not lab:
        return list(specs)
    out = []
    for s in specs:
        if not hasattr(s, "lab"):
            raise ValueError(f"{type(s).__name__} takes no lab settings file")
        out.append(dataclasses.replace(s, lab=dict(lab)))
    return out


def fit_to_grip(spec: RunSpec, margin: float = GRIP_MARGIN) -> RunSpec:
    """The spec with its F_p* scaled down, if needed, so that it never exceeds ``margin`` of
    the grip its preset's tissue gives at F_g* (slip: F_p > F0 + mu F_g): the bench's
    experiments (a 2 N pull at a 0.2 N grasp) ask more than chicken or beef can hold, and a
    slip there is the experiment's, not the controller's. The scale is recorded in
    ``extra["Fp_scale"]``; on a tissue that cannot slip (the bench) nothing changes."""
    tis = spec.plant_settings().tissue
    if not math.isfinite(tis.slip_F0_N):
        return spec
    t = np.arange(0.0, spec.duration_s + 1e-9, spec.plant_settings().period_s)
    fg, fp = spec.reference.preview(t).T
    pulls = fp > 1e-9
    if not pulls.any():
        return spec
    grip = margin * (tis.slip_F0_N + tis.slip_mu * np.maximum(fg[pulls], 0.0))
    scale = float(min(1.0, np.min(grip / fp[pulls])))
    if not scale > 0.0:
        raise ValueError(
            f"{spec.label}: the tissue holds no pull where F_g* = 0 (slip_F0_N = "
            f"{tis.slip_F0_N}): this experiment cannot run on it"
        )
    if scale >= 1.0:
        return spec
    return dataclasses.replace(
        spec,
        reference=Scaled(spec.reference, Fp_scale=scale),
        extra={**spec.extra, "Fp_scale": scale},
    )


def execute(spec) -> dict[str, Any]:
    """Run one spec in this process: every spec runs itself (``spec.run()``: a
    :class:`RunSpec` by :func:`execute_run`, a fault-campaign or a resection spec by its own
    study)."""
    return spec.run()


def execute_run(spec: RunSpec) -> dict[str, Any]:
    """Run one spec; save its log under ``out_dir/runs/label``; return metrics and traces."""
    rig = assemble(spec.rig_spec(), plant=_plant(spec))
    settings = rig.settings
    meta = {
        "study": spec.study,
        "label": spec.label,
        "theta_deg": spec.theta_deg,
        "freq_hz": spec.freq_hz,
        "schedule": spec.schedule.describe(),
        "controller_model": dataclasses.asdict(rig.model),
    }
    log = rig.run(meta=meta)
    if spec.out_dir is not None:
        log.save(Path(spec.out_dir) / "runs" / spec.label, compress=True)
    return {
        "limits": limit_check(log, settings),
        "label": spec.label,
        "theta_deg": spec.theta_deg,
        "freq_hz": spec.freq_hz,
        "seed": spec.seed,
        "metrics": run_metrics(log.columns, *spec.window),
        "trace": {c: log[c] for c in TRACE_COLUMNS},
        "events": [(e.time_s, e.kind, e.message) for e in log.events],
        "extra": spec.extra,
    }


def _plant(spec: RunSpec):
    """The spec's simulated plant; with scripted stiffness changes where it asks for them."""
    plant = SimulatedPlant(spec.plant_settings(), seed=spec.seed)
    if spec.extra.get("stiffness_events"):
        plant = _ScheduledStiffness(plant, spec.extra["stiffness_events"])
    return plant


class _ScheduledStiffness(SimulatedPlant):
    """A simulated plant whose tissue stiffness changes at scripted times (cuts)."""

    def __init__(self, inner: SimulatedPlant, events) -> None:
        self.__dict__.update(inner.__dict__)
        self._script = sorted(events)

    def reset(self, seed=None):
        self._todo = list(self._script)
        return super().reset(seed)

    def write(self, cmd) -> None:
        super().write(cmd)
        while self._todo and self.read().time_s >= self._todo[0][0] - 1e-9:
            self.scale_stiffness(self._todo.pop(0)[1])


def limit_check(log, settings, peaks: dict[str, float] | None = None) -> dict[str, Any]:
    """Commands beyond the drivers' speed limits or moves beyond their acceleration limits
    (per control period), read from the run log; and the largest true forces (from the log's
    truth, or ``peaks`` where the truth is elsewhere, e.g. in an emulator)."""
    T = settings.period_s
    out: dict[str, Any] = {}
    bad_u = bad_du = 0
    for i, drv in ((1, settings.lower), (2, settings.upper)):
        u = log[f"u{i}_mm_s"]
        bad_u += int(np.sum(np.abs(u) > drv.v_max_mm_s + 1e-9))
        du = np.abs(np.diff(np.concatenate([[0.0], u])))
        bad_du += int(np.sum(du > drv.a_max_mm_s2 * T + 1e-9))
    out["input_limit_violations"] = bad_u
    out["move_limit_violations"] = bad_du
    if peaks is None:
        peaks = {
            "Fg_N": float(np.nanmax(log["Fg_true_N"])),
            "Fp_N": float(np.nanmax(log["Fp_true_N"])),
        }
    out["Fg_true_max_N"] = peaks["Fg_N"]
    out["Fp_true_max_N"] = peaks["Fp_N"]
    out.update(solver_steps(log["ctrl_status"]))
    out.update(tissue_outcomes(log.events))
    # the supervisor's reactions (its events, each once: not the "cleared" that ends one, nor
    # the note that the estimator tracks no zero, which is about the setup, not the run)
    out["supervisor_reactions"] = sum(
        1
        for e in log.events
        if e.source == "supervisor"
        and not e.kind.endswith("_cleared")
        and e.kind != "zero_untrusted"
    )
    return out


def default_workers() -> int:
    return max(1, os.cpu_count() or 1)


class Interrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM while a study's runs ran (a ``KeyboardInterrupt``, so the command
    still exits 130 or 143): the workers are stopped, ``results`` holds each spec's result or
    None where it did not finish, and ``signal`` says which it was."""

    def __init__(self, results: list, signal: str) -> None:
        super().__init__(signal)
        self.results, self.signal = results, signal

    @property
    def done(self) -> int:
        return sum(r is not None for r in self.results)


def _ignore_sigint() -> None:
    """A pool worker's initializer: Ctrl-C reaches the whole process group, and the parent
    alone decides (it stops the workers); a worker that raised it would break the pool."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # and the parent's SIGTERM handler (forked in) gone: terminate() ends a worker at once
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def run_specs(
    specs: Sequence[RunSpec],
    workers: int | None = None,
    progress: bool = True,
    desc: str = "runs",
    executor: Executor | None = None,
) -> list[dict[str, Any]]:
    """Execute specs, results in spec order: in ``executor`` (any
    ``concurrent.futures.Executor``, e.g. a Dask client's) if given, else in a local process
    pool when ``workers`` > 1, else in this process. Every run is seeded by its spec, so the
    results do not depend on where or in which order they ran.

    Ctrl-C or SIGTERM (a ``KeyboardInterrupt``) stops it: the pending runs are cancelled, a
    local pool's workers terminated (none is left behind), and :class:`Interrupted` raised
    with the results so far."""
    from tqdm import tqdm

    workers = default_workers() if workers is None else workers
    if workers < 1:
        raise ValueError(f"workers = {workers} must be >= 1")
    bar = tqdm(total=len(specs), desc=desc, unit="run", disable=not progress, file=sys.stderr)
    results: list[dict[str, Any] | None] = [None] * len(specs)
    futures: dict = {}
    pool = None
    try:
        try:
            if executor is not None:
                futures = {executor.submit(execute, s): i for i, s in enumerate(specs)}
                for fut in as_completed(futures):
                    results[futures[fut]] = fut.result()
                    bar.update()
            elif workers == 1 or len(specs) == 1:
                for i, s in enumerate(specs):
                    results[i] = execute(s)
                    bar.update()
            else:
                pool = ProcessPoolExecutor(
                    max_workers=min(workers, len(specs)), initializer=_ignore_sigint
                )
                futures = {pool.submit(execute, s): i for i, s in enumerate(specs)}
                for fut in as_completed(futures):
                    results[futures[fut]] = fut.result()
                    bar.update()
        except KeyboardInterrupt as exc:
            for fut, i in futures.items():
                fut.cancel()
                # a run that finished as the signal came (its result not yet taken): kept
                if results[i] is None and fut.done() and not fut.cancelled():
                    if fut.exception() is None:
                        results[i] = fut.result()
            _terminate(pool)  # a run in progress ends now; its result is not waited for
            raise Interrupted(results, signal_name(exc)) from None
        finally:
            bar.close()
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)
    except KeyboardInterrupt as exc:
        if isinstance(exc, Interrupted):
            raise
        # a signal while the pool shut down (every run had ended): the same partial result
        _terminate(pool)
        raise Interrupted(results, signal_name(exc)) from None
    return [r for r in results if r is not None]


def _terminate(pool) -> None:
    """End a local pool's worker processes now (none, or no pool: nothing)."""
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        proc.terminate()


def signal_name(exc: BaseException) -> str:
    """The signal behind a ``KeyboardInterrupt``: ``SIGTERM`` (the CLI's handler raises
    :class:`traction.signals.Terminated`) or ``SIGINT``; an :class:`Interrupted` says."""
    from traction.signals import Terminated

    if isinstance(exc, Interrupted):
        return exc.signal
    return "SIGTERM" if isinstance(exc, Terminated) else "SIGINT"


def incomplete(summary: Any, signal: str, done: int, total: int) -> dict[str, Any]:
    """A summary of the runs that finished, marked ``incomplete`` (what stopped it, how many
    of the runs finished); a study that cannot summarize a part gets this marker alone."""
    out = dict(summary) if isinstance(summary, dict) else {}
    out["incomplete"] = {"stopped_by": signal, "runs_done": done, "runs_total": total}
    return out


def mark_written(path: Path, since: float, edit, alone: str) -> None:
    """After a signal that stopped a study's summary or compare's report being written: the
    file at ``path``, if it was written since ``since`` (``time.time()``; a file made before
    the signal is kept, its text passed through ``edit``), else ``alone``. Written whole
    (a temporary file renamed over it), and an error writing it is said on stderr, never
    raised: the signal goes on to end the command."""
    try:
        fresh = path.is_file() and path.stat().st_mtime >= since
        text = edit(path.read_text()) if fresh else alone
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".part")
        tmp.write_text(text)
        os.replace(tmp, path)
    except (OSError, ValueError) as exc:  # (ValueError: a summary that is not JSON)
        print(f"traction: could not mark {path} incomplete: {exc}", file=sys.stderr)


def with_marker(key: str, value: Any):
    """An ``edit`` for :func:`mark_written`: a JSON object with ``key`` set to ``value``."""

    def edit(text: str) -> str:
        data = json.loads(text)
        if not isinstance(data, dict):
            raise ValueError("not a JSON object")
        data[key] = value
        return json.dumps(data, indent=2, default=str) + "\n"

    return edit


def summarize_part(study: Any, controller: str | None, results: list, folder, signal: str):
    """A study's summary of the runs that finished before ``signal`` (None where a run did
    not), marked incomplete; None if none finished."""
    done = [r for r in results if r is not None]
    if not done:
        return None
    try:
        summary = study.summarize(controller, done, folder)
    except Exception:  # noqa: BLE001 - a part of a study need not summarize
        summary = {"study": study.name}
    return incomplete(summary, signal, len(done), len(results))


#: names this module re-exported before issue 28, and where they live (deprecated here)
_MOVED = {
    "TISSUE_EVENTS": "traction.metrics",
    "base_summary": "traction.studies.summary",
    "finite": "traction.studies.summary",
    "fmt": "traction.studies.summary",
    "metrics_table": "traction.studies.summary",
    "run_entry": "traction.studies.summary",
    "tissue_lost": "traction.studies.summary",
    "write_outputs": "traction.studies.summary",
}


__getattr__ = moved_names(__name__, _MOVED)
