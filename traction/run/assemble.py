"""One spec -> one assembled run: the limits derived once, every part built, checked."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from traction.contracts import Controller, Estimator, Plant, Reference
from traction.estimation import make_estimator
from traction.model.params import ModelParams
from traction.operator.controls import (
    ActionOperator,
    Controls,
    Operated,
    OperatorSettings,
    SteeredReference,
)
from traction.plant.sim.settings import PlantSettings
from traction.reference import make_profile
from traction.registry import check_period, check_tables, make_controller
from traction.run.spec import RESECTION_MAX_S, RigSpec
from traction.settings import SettingsError, override
from traction.supervisor import Supervisor, SupervisorSettings, make_supervisor


def limits(
    settings: PlantSettings, configured: Mapping[str, Any] | None = None, hello: Any = None
) -> SupervisorSettings:
    """The run's limits: the one owner of the drivers' and the forces' limits.

    Parameters
    ----------
    settings : PlantSettings
        The simulated plant's drivers, travel, spring range and gauge.
    configured : mapping, optional
        ``SupervisorSettings`` fields from the settings file or the command line.
    hello : Hello, optional
        A device's HELLO: its limits, each capped by the configured one; the deadline is then
        the period (a step must fit in its period on the wall clock). Without one, the
        simulated plant's drivers, travel and gauge are the device's: a configured limit can
        narrow them, never widen them.

    Returns
    -------
    SupervisorSettings

    Raises
    ------
    SettingsError
        A configured field unknown or out of range.
    ValueError
        A device's HELLO with an implausible limit.
    """
    table = dict(configured or {})
    override(SupervisorSettings(), table, "supervisor")  # name the bad field first
    if hello is None:  # the simulated drivers are the device: a limit only narrows theirs
        own = SupervisorSettings.from_plant(settings)
        return SupervisorSettings.from_hello(own, **{"cable_mm_per_N": own.cable_mm_per_N, **table})
    return SupervisorSettings.from_hello(hello, **{"deadline_s": settings.period_s, **table})


@dataclasses.dataclass
class Rig:
    """An assembled run: call :meth:`run`. Its parts may be wrapped before (fault injection
    wraps ``plant`` and ``controller``)."""

    spec: RigSpec
    plant: Plant
    settings: PlantSettings
    limits: SupervisorSettings
    model: ModelParams
    estimator: Estimator
    controller: Controller
    supervisor: Supervisor
    reference: Reference
    duration_s: float
    stop: Callable[[], bool | str] | None = None
    notes: list[str] = dataclasses.field(default_factory=list)
    calibration: Any = None  # traction.calibration.Calibration, where one was used

    def meta(self) -> dict[str, Any]:
        """What the run's ``meta.json`` records of its assembly (``"rig"``: the spec, every
        setting resolved, so ``traction run --from RUN_DIR`` repeats it; ``"calibration"``:
        the instrument's calibration the estimator ran on, its values in full)."""
        rig = self.spec.to_dict()
        out: dict[str, Any] = {"rig": rig, "estimator": self.spec.pair()[1]}
        if self.calibration is not None:
            out["calibration"] = self.calibration.to_meta()
            if self.spec.calibration not in (None, "auto"):
                # a file's values, kept whole: the repeat needs the file no more; "auto"
                # stays "auto" so a repeat on another seed calibrates that instrument
                rig["calibration"] = out["calibration"]
        return out

    def run(
        self,
        out_dir: str | Path | None = None,
        progress: Callable[[float], None] | None = None,
        pacer: Any = None,
        meta: Mapping[str, Any] | None = None,
        taps: list[Any] | None = None,
    ):
        """Run the closed loop (:func:`traction.run.loop.run_closed_loop`) and return its
        :class:`~traction.runlog.RunLog`; ``out_dir`` streams the log as it goes, ``taps``
        read its rows as they complete (the console's feed)."""
        from traction.run.loop import run_closed_loop

        return run_closed_loop(
            self.plant,
            self.estimator,
            self.controller,
            self.reference,
            self.duration_s,
            seed=self.spec.seed,
            meta={**self.meta(), **(meta or {})},
            progress=progress,
            out_dir=out_dir,
            supervisor=self.supervisor,
            pacer=pacer,
            stop=self.stop,
            taps=taps,
        )


def open_plant(spec: RigSpec) -> Plant:
    """The simulated plant a spec asks for: the bridge tissue (cut by the simulated operator)
    for a resection, else the plant on the spec's preset, seeded."""
    settings = spec.plant_settings()
    if spec.resection is not None:
        from traction.plant.sim.bridge import BridgePlant

        return BridgePlant(settings, seed=spec.seed)
    from traction.plant.sim.simulated import SimulatedPlant

    return SimulatedPlant(settings, seed=spec.seed)


def assemble(
    spec: RigSpec, plant: Plant | None = None, operator: Any = None, controls: Any = None
) -> Rig:
    """One run from one spec.

    Parameters
    ----------
    spec : RigSpec
    plant : Plant, optional
        An opened plant (a :class:`~traction.plant.serial.plant.SerialPlant`, a wrapped
        simulated plant); default :func:`open_plant`. A device's HELLO sets the limits
        (capped by the configured) and its spring constant the model's.
    operator : optional
        The resection's operator; default the simulated one on a simulated plant, else the
        person at the terminal (through ``controls``).
    controls : traction.operator.controls.Controls, optional
        The operator's controls (the console, the terminal): the controller is wrapped in
        :class:`~traction.operator.controls.Operated` (pause, resume, abort, new targets; in
        a resection cut done and cut off, the simulated plant's cuts made on "cut done").
        A resection with a person in it (controls, or a device) has no duration unless the
        spec gives one: it runs until the procedure ends (done, failed, aborted).

    Returns
    -------
    Rig

    Raises
    ------
    SettingsError
        A setting out of range, unknown, or disagreeing with the one owner (a period other
        than the plant's, an MPC limit beyond the supervisor's).
    ValueError
        An unknown controller, estimator, profile or strategy.
    """
    if not isinstance(spec, RigSpec):
        raise TypeError(f"assemble() takes a RigSpec, got {type(spec).__name__}")
    settings = spec.plant_settings()
    notes: list[str] = []
    plant = open_plant(spec) if plant is None else plant
    own = getattr(plant, "settings", None)
    if spec.supervisor.get("enabled") is False and not isinstance(own, PlantSettings):
        plant.close()
        raise SettingsError(
            "the supervisor cannot be switched off on a device (enabled = false is for a "
            "simulated plant only)"
        )
    if not isinstance(own, PlantSettings) and spec.supervisor.get("enabled") is not False:
        try:
            weak = override(SupervisorSettings(), spec.supervisor, "supervisor").weakened()
        except (TypeError, SettingsError):
            weak = []  # (an unknown or bad setting is refused below, by its own check)
        if weak:
            plant.close()
            raise SettingsError(
                f"the supervisor cannot be weakened on a device: {'; '.join(weak)} (more than "
                "10x looser than its default; WEAKEN_FACTOR in traction.supervisor.settings)"
            )
    check_period("the opened plant's", plant.period_s, settings.period_s)  # the plant's rules
    if isinstance(own, PlantSettings) and own != settings:  # the log must say what ran
        raise SettingsError(
            f"the opened plant's settings (preset {own.preset!r}) are not the spec's (preset "
            f"{settings.preset!r}): give the spec the plant's, RigSpec(plant=plant.settings)"
        )
    hello = getattr(plant, "hello", None)
    if hello is not None and abs(hello.ks_N_per_mm - settings.forceps.ks_N_per_mm) > 1e-6:
        notes.append(
            f"the device's spring is {hello.ks_N_per_mm} N/mm, the model's "
            f"{settings.forceps.ks_N_per_mm}; using the device's"
        )
        settings = override(settings, {"forceps": {"ks_N_per_mm": hello.ks_N_per_mm}})
    T = plant.period_s  # the one owner: every part is given the plant's period
    check_tables(T, spec.pid, spec.mpc)  # every table, used by this run or not
    lim = limits(settings, spec.supervisor, hello)
    model = spec.model or settings.forceps
    if hello is not None and spec.model is not None:
        model = model.with_(ks_N_per_mm=settings.forceps.ks_N_per_mm)
    ctrl_name, est_name = spec.pair()
    stop = None
    person = False  # a person answers the resection: it runs until the procedure ends
    if spec.resection is not None:
        from traction.resection import ResectionSettings, SimulatedOperator, TerminalOperator
        from traction.resection import build as build_resection

        if operator is None and controls is None and not hasattr(plant, "begin_cut"):
            controls = Controls()  # a device: the person at the terminal
            controls.sources.append(TerminalOperator())
        if operator is None:
            person = controls is not None
            operator = ActionOperator(plant) if person else SimulatedOperator(plant)
        rs = override(
            ResectionSettings.for_tissue(settings.preset), spec.resection_settings, "resection"
        )
        mpc_strategy = ctrl_name in ("mpc", "mpc-adaptive")  # the strategy's own table
        controller, reference = build_resection(
            spec.resection,
            model,
            T,
            operator,
            rs,
            plant=settings,
            limits=lim,
            mpc=dict(spec.mpc) if mpc_strategy and spec.mpc else None,
            pid=dict(spec.pid) if ctrl_name == "pid" and spec.pid else None,
        )
        duration = spec.duration_s
        if duration is None:
            duration = math.inf if person else RESECTION_MAX_S
        machine = controller

        def stop() -> bool:  # the procedure ended, or the tissue left the jaws
            return machine.finished or not getattr(plant, "_attached", True)

    else:
        reference = (
            make_profile(spec.reference) if isinstance(spec.reference, str) else spec.reference
        )
        # a lab file holds both controllers' tables: the one that runs takes its own
        controller = make_controller(
            ctrl_name,
            model,
            T,
            spec.schedule,
            mpc=dict(spec.mpc) if ctrl_name in ("mpc", "mpc-adaptive") and spec.mpc else None,
            plant=settings,
            limits=lim,
            pid=dict(spec.pid) if ctrl_name == "pid" and spec.pid else None,
        )
        duration = reference.duration_s if spec.duration_s is None else spec.duration_s
    calibration = resolve_calibration(spec, plant, settings, est_name, notes)
    estimator = make_estimator(
        est_name,
        model,
        spec.estimator_settings,
        calibration=None if calibration is None else calibration.params,
    )
    if spec.resection is not None and hasattr(estimator, "tare_begin"):
        machine.tarer = estimator  # the tare before the approach
    supervisor = make_supervisor(lim, T, model.ks_N_per_mm, model.kt_N_per_mm)
    if controls is not None:
        controller = Operated(
            controller,
            controls,
            supervisor,
            lim,
            operator if isinstance(operator, ActionOperator) else None,
            settings=override(OperatorSettings(), spec.operator, "operator"),
            period_s=T,
        )
        if spec.resection is None:
            reference = SteeredReference(reference)
        stop = _operated_stop(controller, stop)
    return Rig(
        spec,
        plant,
        settings,
        lim,
        model,
        estimator,
        controller,
        supervisor,
        reference,
        duration,
        stop,
        notes,
        calibration,
    )


#: the estimators that read the instrument's calibration
CALIBRATED_ESTIMATORS = ("transmission",)


def resolve_calibration(
    spec: RigSpec, plant: Plant, settings: PlantSettings, est_name: str, notes: list[str]
) -> Any:
    """The calibration a run uses: the spec's file or values (checked against the plant's
    instrument and grasping angle), or, where the estimator needs one and none is given, the
    simulated instrument calibrated on the rig; a device without a file runs on the drawings,
    with a note."""
    from traction.calibration import Calibration, check_instrument, for_simulated, instrument_id
    from traction.calibration import read as read_calibration

    given = spec.calibration
    if est_name not in CALIBRATED_ESTIMATORS and given in (None, "auto", "nominal"):
        return None  # nothing reads it: a file given is still checked (below)
    if given == "nominal":
        from traction.model.transmission import TransmissionParams

        th = settings.forceps.theta_deg
        return Calibration(
            TransmissionParams.nominal(spec.model or settings.forceps, th), "", source="nominal"
        )
    device = getattr(plant, "hello", None) is not None
    if given is None or given == "auto":
        if not device:
            seed = int(getattr(plant, "seed", spec.seed))
            cal = for_simulated(settings, seed)
            notes.append(
                f"the transmission estimator runs on the simulated instrument's calibration "
                f"(seed {seed}, {cal.source})"
            )
            return cal
        notes.append(
            "no calibration given for this device: the transmission estimator runs on the "
            "drawings (calibrate it: traction calibrate --port ...)"
        )
        return None
    cal = read_calibration(given) if isinstance(given, str) else Calibration.from_mapping(given)
    check_instrument(cal, instrument_id(plant))
    th = settings.forceps.theta_deg
    if abs(cal.params.theta_deg - th) > 0.5:
        raise SettingsError(
            f"{cal.source or 'the calibration'} was made at theta {cal.params.theta_deg:g} deg; "
            f"this run grasps at {th:g} deg: calibrate at the run's angle"
        )
    return cal


def _operated_stop(operated: Operated, inner: Callable[[], bool] | None):
    """The run's stop: the abort done ('aborted'); while aborting, nothing else (the tissue
    leaving the opened jaws is the point of it); else the run's own condition."""

    def stop() -> bool | str:
        if operated.ended:
            return operated.ended
        if operated.phase in ("release", "move_out", "ease"):
            return False
        return inner is not None and inner()

    return stop


def simulate(spec: RigSpec | None = None, out_dir: str | Path | None = None, **fields: Any):
    """Assemble a spec and run it on the simulated plant.

    Parameters
    ----------
    spec : RigSpec, optional
        The run (default: ``RigSpec()``, the PID on the bench's traction profile).
    out_dir : str or Path, optional
        Stream the log to this folder as the run goes.
    **fields
        :class:`RigSpec` fields replacing the spec's: ``simulate(controller="mpc")`` is
        ``simulate(RigSpec(controller="mpc"))``.

    Returns
    -------
    RunLog
        The run's log (``.metrics()``, ``.plot()``, ``.to_pandas()``).

    Raises
    ------
    SettingsError, ValueError
        As :func:`assemble`; ``LoopError`` (with the partial log) if the loop failed.
    """
    spec = spec or RigSpec()
    if fields:
        spec = spec.replace(**fields)
    rig = assemble(spec)
    with rig.plant:
        return rig.run(out_dir=out_dir)
