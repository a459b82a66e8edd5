"""The closed loop: read -> estimate -> control -> write, on the plant's clock.

One row per control period: the measurement at t_k, the estimate, the targets at t_k, the
command sent for [t_k, t_k+1), and, where the plant knows it, the truth at t_k.
"""

from __future__ import annotations

import datetime as _dt
import itertools
import logging
import math
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from traction._version import __version__
from traction.contracts import Command, Estimator, Event, Plant
from traction.control.base import Controller
from traction.reference import Reference
from traction.run.spec import MAX_DURATION_S
from traction.runlog import Recorder, RunLog
from traction.signals import Terminated, sigterm_handler  # noqa: F401 - their old home
from traction.supervisor import MODE_CODES, NOT_ADMITTED, Supervisor

NAN = math.nan


class LoopError(RuntimeError):
    """The loop stopped early; ``.runlog`` holds everything recorded up to the failure.

    ``write_error`` is set when the log itself could not be written (disk full, folder
    gone): ``.runlog`` is then what could be read back, or the rows still in memory.
    """

    def __init__(self, message: str, runlog: RunLog, write_error: OSError | None = None) -> None:
        super().__init__(message)
        self.runlog = runlog
        self.write_error = write_error


def _finish(rec: Recorder, status: str) -> RunLog:
    log = rec.finish(status)
    if rec.write_error is not None:
        raise LoopError(f"closed loop ended ({status}) but {rec.write_error}", log, rec.write_error)
    return log


def pulls(controller: Any) -> bool:
    """Whether the controller pulls on a held tissue now (False: moving a cut-off piece out,
    an abort's move out): the supervisor's ``pulls_tissue``."""
    return bool(getattr(controller, "pulls_tissue", True))


def _fallback(part: Any) -> str | None:
    """Why ``part`` (or the part it wraps) runs its Python reference where its compiled
    form was asked for by ``auto`` (``engine_fallback``), or None."""
    for _ in range(4):  # wrappers: Operated, a fault campaign's, a plant bridge
        why = getattr(part, "engine_fallback", None)
        if isinstance(why, str) and why:
            return " ".join(why.split())  # one line: a compiler's message spans several
        part = getattr(part, "inner", None)
        if part is None:
            return None
    return None


def run_closed_loop(
    plant: Plant,
    estimator: Estimator,
    controller: Controller,
    reference: Reference,
    duration_s: float | None = None,
    seed: int | None = None,
    meta: dict[str, Any] | None = None,
    progress: Callable[[float], None] | None = None,
    out_dir: str | Path | None = None,
    supervisor: Supervisor | None = None,
    pacer=None,
    stop: Callable[[], bool | str] | None = None,
    taps: list[Any] | None = None,
) -> RunLog:
    """Run one closed-loop experiment and return its log.

    ``duration_s`` defaults to the reference's duration; ``progress`` is called with the
    fraction done about once a simulated second (NaN in a run without a duration). A failure
    inside the loop is recorded as a ``loop_error`` event and raised as :class:`LoopError`
    carrying the partial log. With ``out_dir`` the log is written as the run goes (flushed at
    least every second, metadata first), so a crash or a kill loses at most the last second;
    Ctrl-C finishes the log with status ``interrupted`` and re-raises (:class:`Terminated`, a
    SIGTERM turned into an exception by the caller: status ``terminated``). A log that cannot be
    written stops the run: :class:`LoopError` with ``write_error`` set. A ``duration_s`` shorter
    than one period is an error (no 0-row runs).

    Every command passes the :class:`~traction.supervisor.Supervisor` (default: the default
    settings, i.e. the bench's drivers); it also catches a controller's exceptions. The log
    keeps the controller's own command (``u*_ctrl_mm_s``), the one sent (``u*_mm_s``), the
    supervisor's mode (``sup_mode``: 0 normal, 1 hold, 2 back off, 3 release, 4 stop) and the
    compute time of estimate + control (``compute_s``).

    ``pacer`` (a :class:`traction.run.realtime.Pacer`) puts each cycle on an absolute deadline
    and records its timing. ``stop`` (called after each period) ends the run early when it
    returns True (the log's status says ``stopped``) or a string (the status, e.g.
    ``aborted``). ``duration_s = math.inf`` runs until ``stop`` ends it (a procedure with a
    person in it: the resection on a device); it needs a ``stop``.

    The row's ``t_unix_ns`` is the host's wall clock when its cycle began (``time.time_ns``):
    on a simulated plant faster than real time it says when the row was computed, not the
    plant's time (that is ``t_s``).

    Most callers want :func:`traction.run.assemble` (one spec -> plant, estimator,
    controller, supervisor and reference, the limits derived once) and ``Rig.run``.

    Parameters
    ----------
    plant : Plant
    estimator : Estimator
    controller : Controller
    reference : Reference
    duration_s : float, optional
    seed : int, optional
    meta : dict, optional
        Added to the log's ``meta.json``.
    progress, out_dir, supervisor, pacer, stop
        As above.
    taps : list, optional
        Readers of each completed row and the events (:attr:`Recorder.taps`; the console's
        feed).

    Returns
    -------
    RunLog

    Raises
    ------
    LoopError
        The loop failed or its log could not be written (``.runlog``: the partial log).
    ValueError
        A duration that is not positive or shorter than one period.
    KeyboardInterrupt
        Ctrl-C (or :class:`Terminated`), after the log was finished.
    """
    params = getattr(estimator, "params", None)
    sup = supervisor or Supervisor(
        period_s=plant.period_s,
        ks_N_per_mm=params.ks_N_per_mm if params else 2.5,
        kt_N_per_mm=params.kt_N_per_mm if params else 0.25,
    )
    duration = reference.duration_s if duration_s is None else duration_s
    unbounded = duration == math.inf and stop is not None  # until stop() ends it
    if not unbounded and not (math.isfinite(duration) and duration > 0):
        raise ValueError(
            f"duration_s = {duration!r} must be a positive number of seconds"
            + (" (math.inf needs a stop condition)" if duration == math.inf else "")
        )
    if not unbounded and duration > MAX_DURATION_S:  # a reference whose last knot is far
        raise ValueError(
            f"the run would last {duration:g} s (its reference's or the asked duration): at "
            f"most a week ({MAX_DURATION_S:g} s); give duration_s"
        )
    paced_off = pacer is not None and abs(pacer.T - plant.period_s) > 1e-12
    n = None if unbounded else round(duration / plant.period_s)
    if n is not None and n < 1:
        raise ValueError(
            f"duration_s = {duration!r} is shorter than one control period ({plant.period_s} s)"
        )
    rec = Recorder(
        out_dir=out_dir,
        meta={
            "traction_version": __version__,
            "python": platform.python_version(),
            "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "seed": seed,
            "period_s": plant.period_s,
            "duration_s": None if n is None else n * plant.period_s,
            "estimator": getattr(estimator, "name", type(estimator).__name__),
            "controller": controller.describe(),
            "supervisor": sup.describe(),
            "supervisor_enabled": bool(sup.settings.enabled),
            "supervisor_weakened": sup.settings.weakened() if sup.settings.enabled else [],
            "reference": reference.describe(),
            "plant": plant.describe(),
            **(meta or {}),
        },
    )
    rec.taps = list(taps or [])
    every = max(1, round(1.0 / plant.period_s))
    # a simulation writes its log out in the loop's thread each simulated second (a failed
    # write then stops it within that second, however fast it runs); a run on the wall clock
    # leaves it to the writer threads
    sync = pacer is None and not getattr(plant, "paced", False)
    try:
        meas = plant.reset(seed)
        estimator.reset()
        controller.reset()
        sup.reset()
        rec.add_events(plant.pop_events())
        if paced_off:  # faster or slower than real time on the wall clock: never silently
            why = (
                f"the loop is paced at {1.0 / pacer.T:g} Hz, the plant's period is "
                f"{plant.period_s:g} s: {plant.period_s / pacer.T:.3g}x real time"
            )
            logging.getLogger("traction").warning(why)
            rec.add_events([Event(0.0, "loop", "pacer_rate", why)])
        for part in (plant, estimator, controller, sup):  # a C part that fell back: said
            why = _fallback(part)
            if why:
                rec.add_events([Event(0.0, "loop", "engine_fallback", why)])
        if not sup.settings.enabled:
            why = (
                "the supervisor is OFF: no speed, travel or force limit is enforced and no "
                "fault is reacted to"
            )
            logging.getLogger("traction").warning(why)
            rec.add_events([Event(0.0, "supervisor", "supervisor_off", why)])
        elif weak := sup.settings.weakened():  # on: but a protection off or out of reach
            why = f"the supervisor is WEAKENED: {'; '.join(weak)}"
            logging.getLogger("traction").warning(why)
            rec.add_events([Event(0.0, "supervisor", "supervisor_weakened", why)])
        if pacer is not None:
            if getattr(plant, "paced", None) is not None:
                plant.paced = False  # one clock: the pacer's deadlines, not the plant's sleep
            pacer.begin(n)
            pacer.idle = rec.idle if rec.streaming else None
        rows_t, last_est = -plant.period_s, None  # the last row's time and estimate
        hook = getattr(controller, "command_sent", None)  # anti-windup, if it listens
        drift = getattr(sup, "drift", None) if sup.settings.enabled else None
        for k in range(n) if n is not None else itertools.count():
            if pacer is not None:
                pacer.wait(k)
            t0 = time.perf_counter()
            wall_ns = time.time_ns()
            admitted = sup.admit(meas)
            # what the estimator and the log see: the reading with any field that is not a
            # number made NaN (the supervisor, given the raw one, judges the garbage)
            clean = sup.sanitized(meas)
            if admitted:
                t = clean.time_s
                est = estimator.update(clean)
                t_est = time.perf_counter()
                fg_t, fp_t = reference.at(t)
                if drift is not None:  # the gauge against the tissue, before the step
                    drift.update(t, clean, est, fp_t, sup, pulls(controller))
                try:
                    raw = controller(t, est, reference)
                except Exception as exc:  # the supervisor reacts; the run goes on
                    raw = exc
            else:
                # a clock the supervisor refuses reaches neither the estimator nor the
                # controller; the row carries the host's time (the device's is in the event)
                t = rows_t + plant.period_s
                est = last_est if last_est is not None else estimator.update(clean)
                t_est = time.perf_counter()
                fg_t, fp_t = reference.at(t)
                raw = NOT_ADMITTED
            t_ctrl = time.perf_counter()
            compute = t_ctrl - t0
            cmd = sup.step(
                t,
                meas,
                est,
                raw,
                compute,
                getattr(controller, "status", 0),
                pulls(controller),
            )
            if hook is not None:
                hook(cmd, sup.limited)
            cmd = Command(cmd.u1_mm_s, cmd.u2_mm_s, k)  # (dataclasses.replace: 3x the time)
            rows_t, last_est = t, est
            ok = isinstance(raw, Command) and raw.is_finite()  # garbage is logged as NaN
            tr = plant.truth()
            rec.add(
                {
                    "t_s": t,
                    "Fg_target_N": fg_t,
                    "Fp_target_N": fp_t,
                    "Fg_est_N": est.Fg_N,
                    "Fp_est_N": est.Fp_N,
                    "Fg_ref_N": clean.Fg_ref_N,
                    "Fp_ref_N": clean.Fp_ref_N,
                    "Fg_true_N": tr.Fg_N if tr else NAN,
                    "Fp_true_N": tr.Fp_N if tr else NAN,
                    "Fd_N": clean.Fd_N,
                    "ts_mm": clean.ts_mm,
                    "dl_mm": clean.dl_mm,
                    "du_mm": clean.du_mm,
                    "u1_mm_s": cmd.u1_mm_s,
                    "u2_mm_s": cmd.u2_mm_s,
                    "u1_applied_mm_s": NAN,
                    "u2_applied_mm_s": NAN,
                    "seq": clean.seq,
                    "cam_frame_id": clean.cam_frame_id,
                    "cam_age_s": clean.camera_age_s,
                    "flags": clean.flags,
                    "est_healthy": float(est.healthy),
                    "Fd_true_N": tr.Fd_N if tr else NAN,
                    "ts_true_mm": tr.ts_mm if tr else NAN,
                    "dp_true_mm": tr.dp_mm if tr else NAN,
                    "ctrl_status": float(getattr(controller, "status", 0)),
                    "u1_ctrl_mm_s": raw.u1_mm_s if ok else NAN,
                    "u2_ctrl_mm_s": raw.u2_mm_s if ok else NAN,
                    "sup_mode": float(MODE_CODES[sup.mode]),
                    "compute_s": compute,
                    "t_unix_ns": wall_ns,
                    "dp_est_mm": est.dp_mm,
                    "Fg_bound_N": est.Fg_bound_N,
                    "Fp_bound_N": est.Fp_bound_N,
                }
            )
            rec.add_events(controller.pop_events())
            rec.add_events(sup.pop_events())
            t_other = time.perf_counter()
            plant.write(cmd)
            meas = plant.read()
            if pacer is not None:
                pacer.done(k, t_est, t_ctrl, t_other, time.perf_counter())
            # the device reports the command it executed over [t_k, t_k+1)
            # (the next cycle's supervisor judges these; the log takes them as numbers)
            rec.set_last(u1_applied_mm_s=meas.u1_applied_mm_s, u2_applied_mm_s=meas.u2_applied_mm_s)
            rec.add_events(plant.pop_events())
            if (k + 1) % every == 0:
                rec.flush(wait=sync)
                if progress is not None:
                    progress(math.nan if n is None else (k + 1) / n)
            if stop is not None and (why := stop()):
                if pacer is not None:
                    pacer.end()
                return _finish(rec, why if isinstance(why, str) else "stopped")
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM (Terminated)
        if pacer is not None:
            pacer.end()
        _drain(rec, controller, sup, plant)
        kind = "terminated" if isinstance(exc, Terminated) else "interrupted"
        rec.add_events([Event(rec.last_time(), "loop", kind, str(exc) or "Ctrl-C")])
        rec.finish(kind)
        raise
    except Exception as exc:  # record, keep what we have, re-raise with the partial log
        if pacer is not None:
            pacer.end()
        _drain(rec, controller, sup, plant)  # what they said on the way out (a STOP sent)
        rec.add_events(
            [Event(rec.last_time(), "loop", "loop_error", f"{type(exc).__name__}: {exc}")]
        )
        # a row whose command was never applied keeps NaN in the applied columns
        log = rec.finish(f"error: {type(exc).__name__}: {exc}")
        raise LoopError(f"closed loop stopped: {exc}", log, rec.write_error) from exc
    if pacer is not None:
        pacer.end()
    return _finish(rec, "complete")


def _drain(rec, *parts) -> None:
    """The events the parts still hold when the loop ends by an exception: a serial plant's
    ``stop_sent`` comes with the error that ends the run, and was lost with it."""
    for part in parts:
        try:
            rec.add_events(part.pop_events())
        except Exception as exc:  # noqa: BLE001 - the error that ended the loop is the one raised
            log = logging.getLogger(__name__)
            log.warning("%s's last events lost: %s", type(part).__name__, exc)
