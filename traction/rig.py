"""The composition root: one :class:`RigSpec` -> one assembled run (:class:`Rig`).

Every closed-loop run in traction is put together here, and only here: ``traction simulate``
and ``traction run``, every study (the fault campaign and the resection included), the
benchmarks and the tests. A spec names the plant (settings, a preset, or a plant already
opened, e.g. a serial device), the controller and its estimator, the supervisor's settings,
the reference, and optionally the resection (Algorithm 1 drives the run).

The limits and the period have one owner. The plant's settings give the control period and
the drivers' limits (:func:`limits`); on a device its HELLO does, each value capped by the
configured one (a device can narrow a limit, never widen it). The supervisor enforces those
limits; the MPC plans inside them (:func:`traction.registry.mpc_overrides`: its input, move
and force limits are the supervisor's, a configured one may only be tighter); a generated MPC
library built for other force limits is refused when it loads (:mod:`traction.mpc.codegen`);
a controller or plant with another period is a :class:`~traction.settings.SettingsError`
naming both values.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from traction.contracts import Controller, Estimator, Plant, Reference
from traction.control.modes import ModeSchedule
from traction.control.pairs import parse_pair
from traction.estimation import make_estimator
from traction.io.sim_settings import PlantSettings, preset
from traction.model.params import ModelParams
from traction.reference import from_dict as reference_from_dict
from traction.reference import make_profile
from traction.registry import check_period, make_controller
from traction.settings import SettingsError, override, to_dict
from traction.supervisor import Supervisor, SupervisorSettings

#: the resection's longest run on the simulated plant when no duration is given, s (a device
#: runs until the procedure ends)
RESECTION_MAX_S = 120.0


@dataclasses.dataclass(frozen=True)
class RigSpec:
    """Everything one closed-loop run is made of (frozen, picklable, JSON round-trip).

    Parameters
    ----------
    plant : PlantSettings or str
        The simulated plant's settings, or a preset name (``"bench"``, ``"chicken"``, ...).
        With an opened device (:func:`assemble`'s ``plant``) it is the model's base.
    controller : str
        A controller name or a pair ``CONTROLLER+ESTIMATOR`` (``"mpc+paper"``).
    estimator : str, optional
        The estimator; default the pair's, else the controller's own.
    reference : Reference or str
        A target profile (``traction.reference``) or a profile name.
    duration_s : float, optional
        Default: the reference's duration (the resection's: :data:`RESECTION_MAX_S`).
    seed : int
        The simulated plant's seed.
    schedule : ModeSchedule, optional
        Modes over time for the controllers that have modes (default: joint).
    model : ModelParams, optional
        The controller's and estimator's model; default the plant's forceps and tissue.
    pid, mpc, estimator_settings, supervisor : mapping
        Fields of ``PIDSettings``, ``MPCSettings``, the estimator's settings and
        ``SupervisorSettings`` (only those that differ from the defaults). The controller
        that runs takes its own table (a lab file holds both the PID's and the MPC's).
    resection : str, optional
        A resection strategy (``traction.resection.STRATEGIES``): Algorithm 1 drives the run.
    resection_settings : mapping
        ``ResectionSettings`` fields, over the tissue's own (``ResectionSettings.for_tissue``).
    """

    plant: PlantSettings | str = "bench"
    controller: str = "pid"
    estimator: str | None = None
    reference: Reference | str = "traction"
    duration_s: float | None = None
    seed: int = 0
    schedule: ModeSchedule | None = None
    model: ModelParams | None = None
    pid: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    mpc: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    estimator_settings: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    supervisor: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    resection: str | None = None
    resection_settings: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def plant_settings(self) -> PlantSettings:
        """The plant's settings (a preset name resolved)."""
        return preset(self.plant) if isinstance(self.plant, str) else self.plant

    def pair(self) -> tuple[str, str]:
        """(controller, estimator) as this spec runs them: a resection runs its strategy's
        controller (``controller`` is then not used), with the observer by default."""
        if self.resection is not None:
            from traction.resection import STRATEGIES

            if self.resection not in STRATEGIES:
                raise ValueError(
                    f"unknown resection strategy {self.resection!r}; known: {list(STRATEGIES)}"
                )
            return STRATEGIES[self.resection].controller, self.estimator or "observer"
        ctrl, est = parse_pair(self.controller)
        return ctrl, est if self.estimator is None else self.estimator

    def replace(self, **changes: Any) -> RigSpec:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The spec as plain data (every setting resolved: the plant's in full), what a run's
        ``meta.json`` stores under ``"rig"``; :meth:`from_dict` rebuilds it."""
        ref = self.reference
        return {
            "plant": to_dict(self.plant_settings()),
            "controller": self.controller,
            "estimator": self.estimator,
            "reference": ref if isinstance(ref, str) else ref.describe(),
            "duration_s": self.duration_s,
            "seed": self.seed,
            "schedule": None if self.schedule is None else self.schedule.describe(),
            "model": None if self.model is None else dataclasses.asdict(self.model),
            "pid": dict(self.pid),
            "mpc": dict(self.mpc),
            "estimator_settings": dict(self.estimator_settings),
            "supervisor": dict(self.supervisor),
            "resection": self.resection,
            "resection_settings": dict(self.resection_settings),
        }

    @staticmethod
    def from_dict(data: Mapping[str, Any]) -> RigSpec:
        """A spec from :meth:`to_dict`'s data (e.g. ``meta.json["rig"]``)."""
        d = dict(data)
        known = {f.name for f in dataclasses.fields(RigSpec)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise SettingsError(f"rig spec: unknown key(s) {unknown}; known: {sorted(known)}")
        if isinstance(d.get("plant"), Mapping):
            d["plant"] = override(PlantSettings(), _tuples(d["plant"]), "plant")
        if isinstance(d.get("reference"), Mapping):
            d["reference"] = reference_from_dict(dict(d["reference"]))
        if d.get("schedule") is not None:
            d["schedule"] = ModeSchedule(tuple((float(t), str(m)) for t, m in d["schedule"]))
        if d.get("model") is not None:
            d["model"] = override(ModelParams(), d["model"], "model")
        return RigSpec(**d)


def _tuples(data: Any) -> Any:
    """JSON's lists back to the tuples settings hold."""
    if isinstance(data, Mapping):
        return {k: _tuples(v) for k, v in data.items()}
    if isinstance(data, list):
        return tuple(_tuples(v) for v in data)
    if data in ("inf", "-inf"):
        return float(data)
    return data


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
        the period (a step must fit in its period on the wall clock).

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
    if hello is None:
        return override(SupervisorSettings.from_plant(settings), table, "supervisor")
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
    stop: Callable[[], bool] | None = None
    notes: list[str] = dataclasses.field(default_factory=list)

    def meta(self) -> dict[str, Any]:
        """What the run's ``meta.json`` records of its assembly (``"rig"``: the spec, every
        setting resolved, so ``traction run --from RUN_DIR`` repeats it)."""
        return {"rig": self.spec.to_dict(), "estimator": self.spec.pair()[1]}

    def run(
        self,
        out_dir: str | Path | None = None,
        progress: Callable[[float], None] | None = None,
        pacer: Any = None,
        meta: Mapping[str, Any] | None = None,
    ):
        """Run the closed loop (:func:`traction.loop.run_closed_loop`) and return its
        :class:`~traction.io.runlog.RunLog`; ``out_dir`` streams the log as it goes."""
        from traction.loop import run_closed_loop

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
        )


def open_plant(spec: RigSpec) -> Plant:
    """The simulated plant a spec asks for: the bridge tissue (cut by the simulated operator)
    for a resection, else the plant on the spec's preset, seeded."""
    settings = spec.plant_settings()
    if spec.resection is not None:
        from traction.io.bridge import BridgePlant

        return BridgePlant(settings, seed=spec.seed)
    from traction.io.simulated import SimulatedPlant

    return SimulatedPlant(settings, seed=spec.seed)


def assemble(spec: RigSpec, plant: Plant | None = None, operator: Any = None) -> Rig:
    """One run from one spec.

    Parameters
    ----------
    spec : RigSpec
    plant : Plant, optional
        An opened plant (a :class:`~traction.io.serial_plant.SerialPlant`, a wrapped
        simulated plant); default :func:`open_plant`. A device's HELLO sets the limits
        (capped by the configured) and its spring constant the model's.
    operator : optional
        The resection's operator; default the simulated one on a simulated plant, else the
        terminal.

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
    settings = spec.plant_settings()
    notes: list[str] = []
    plant = open_plant(spec) if plant is None else plant
    hello = getattr(plant, "hello", None)
    if hello is not None and abs(hello.ks_N_per_mm - settings.forceps.ks_N_per_mm) > 1e-6:
        notes.append(
            f"the device's spring is {hello.ks_N_per_mm} N/mm, the model's "
            f"{settings.forceps.ks_N_per_mm}; using the device's"
        )
        settings = override(settings, {"forceps": {"ks_N_per_mm": hello.ks_N_per_mm}})
    T = settings.period_s
    check_period("plant", plant.period_s, T)
    lim = limits(settings, spec.supervisor, hello)
    model = spec.model or settings.forceps
    if hello is not None and spec.model is not None:
        model = model.with_(ks_N_per_mm=settings.forceps.ks_N_per_mm)
    ctrl_name, est_name = spec.pair()
    stop = None
    if spec.resection is not None:
        from traction.resection import ResectionSettings, SimulatedOperator, TerminalOperator
        from traction.resection import build as build_resection

        if operator is None:
            operator = (
                SimulatedOperator(plant) if hasattr(plant, "begin_cut") else TerminalOperator()
            )
        rs = override(
            ResectionSettings.for_tissue(settings.preset), spec.resection_settings, "resection"
        )
        controller, reference = build_resection(
            spec.resection, model, T, operator, rs, plant=settings, limits=lim, mpc=spec.mpc
        )
        duration = RESECTION_MAX_S if spec.duration_s is None else spec.duration_s

        def stop() -> bool:  # the procedure ended, or the tissue left the jaws
            return controller.finished or not getattr(plant, "_attached", True)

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
    estimator = make_estimator(est_name, model, spec.estimator_settings)
    supervisor = Supervisor(lim, T, model.ks_N_per_mm, model.kt_N_per_mm)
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
    )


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
    spec = (spec or RigSpec()).replace(**fields) if fields else (spec or RigSpec())
    rig = assemble(spec)
    with rig.plant:
        return rig.run(out_dir=out_dir)


__all__ = ["RESECTION_MAX_S", "Rig", "RigSpec", "assemble", "limits", "open_plant", "simulate"]
