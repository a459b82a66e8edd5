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

#: the resection's longest run when no duration is given, s (on a device too, for now: a run
#: without a clock, ended by the procedure alone, is issue 17's)
RESECTION_MAX_S = 120.0
#: the longest run a spec may ask for, s (a day: beyond it, a typo, not an experiment)
MAX_DURATION_S = 86400.0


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

    def __post_init__(self) -> None:
        """Every field of the right kind: a one-line ``SettingsError`` naming it otherwise."""

        def bad(name: str, want: str) -> None:
            raise SettingsError(f"RigSpec.{name} = {getattr(self, name)!r}: expected {want}")

        if not isinstance(self.plant, str | PlantSettings):
            bad("plant", "a preset name or PlantSettings")
        if not isinstance(self.controller, str):
            bad("controller", "a controller name or a pair CONTROLLER+ESTIMATOR")
        for name in ("estimator", "resection"):
            if getattr(self, name) is not None and not isinstance(getattr(self, name), str):
                bad(name, "a name or None")
        ref = self.reference
        if not isinstance(ref, str) and not (
            callable(getattr(ref, "preview", None)) and hasattr(ref, "duration_s")
        ):
            bad("reference", "a profile name or a Reference")
        d = self.duration_s
        if d is not None and (
            isinstance(d, bool) or not isinstance(d, int | float) or not 0 < d <= MAX_DURATION_S
        ):
            bad("duration_s", f"None or a number of seconds in (0, {MAX_DURATION_S:g}]")
        s = self.seed
        if isinstance(s, bool) or not isinstance(s, int) or not 0 <= s < 2**32:
            bad("seed", "a whole number from 0 to 2**32 - 1")
        if self.schedule is not None and not isinstance(self.schedule, ModeSchedule):
            bad("schedule", "None or a ModeSchedule")
        if self.model is not None and not isinstance(self.model, ModelParams):
            bad("model", "None or ModelParams")
        for name in ("pid", "mpc", "estimator_settings", "supervisor", "resection_settings"):
            if not isinstance(getattr(self, name), Mapping):
                bad(name, "a table (mapping) of settings")
        if self.estimator is not None and "+" in self.controller:
            pair_est = self.controller.split("+", 1)[1].strip()
            if pair_est != self.estimator:
                raise SettingsError(
                    f"RigSpec: controller {self.controller!r} names the estimator "
                    f"{pair_est!r} but estimator = {self.estimator!r}: give it once"
                )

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
        if not isinstance(data, Mapping):
            raise SettingsError(f"rig spec: expected a table, got {type(data).__name__}")
        d = dict(data)
        for key in ("plant", "controller"):
            if d.get(key) is None:
                raise SettingsError(f"rig spec: no {key!r} recorded")
        known = {f.name for f in dataclasses.fields(RigSpec)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise SettingsError(f"rig spec: unknown key(s) {unknown}; known: {sorted(known)}")
        try:
            if isinstance(d.get("plant"), Mapping):
                d["plant"] = override(PlantSettings(), _tuples(d["plant"]), "plant")
            if isinstance(d.get("reference"), Mapping):
                d["reference"] = reference_from_dict(dict(d["reference"]))
            if d.get("schedule") is not None:
                d["schedule"] = ModeSchedule(tuple((float(t), str(m)) for t, m in d["schedule"]))
            if isinstance(d.get("model"), Mapping):
                d["model"] = override(ModelParams(), d["model"], "model")
        except SettingsError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            what = f"missing {exc}" if isinstance(exc, KeyError) else str(exc)
            raise SettingsError(f"rig spec: {what}") from None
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
    if not isinstance(spec, RigSpec):
        raise TypeError(f"assemble() takes a RigSpec, got {type(spec).__name__}")
    settings = spec.plant_settings()
    notes: list[str] = []
    plant = open_plant(spec) if plant is None else plant
    own = getattr(plant, "settings", None)
    if isinstance(own, PlantSettings) and own != settings:  # the log must say what ran
        check_period("the opened plant's", own.period_s, settings.period_s)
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
    T = settings.period_s
    check_period("the opened plant's", plant.period_s, T)
    _check_tables(spec, T)  # every table, used by this run or not: nonsense is never kept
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


def _check_tables(spec: RigSpec, period_s: float) -> None:
    """The PID's and the MPC's tables checked whichever controller runs (a lab file holds
    both), their period against the plant's."""
    from traction.mpc import MPCSettings
    from traction.pid_baseline import PIDSettings

    for name, cls in (("pid", PIDSettings), ("mpc", MPCSettings)):
        table = dict(getattr(spec, name))
        if "period_s" in table:
            check_period(f"[{name}]", table["period_s"], period_s)
        override(cls(), table, name)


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
