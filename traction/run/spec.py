"""The run spec: everything one closed-loop run is made of, checked, JSON round-trip."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from traction.contracts import Reference
from traction.control.modes import ModeSchedule
from traction.control.pairs import parse_pair
from traction.model.params import ModelParams
from traction.plant.sim.settings import PlantSettings, preset
from traction.reference import from_dict as reference_from_dict
from traction.settings import SettingsError, override, to_dict

#: the resection's longest run when no duration is given and the simulated operator cuts, s
#: (with a person in it, on a device or at the console, it runs until the procedure ends)
RESECTION_MAX_S = 120.0

#: the longest run a spec may ask for, s (a week: beyond it, a typo, not an experiment)
MAX_DURATION_S = 604800.0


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
        Default: the reference's duration (the resection's: until the procedure ends with a
        person operating, :data:`RESECTION_MAX_S` with the simulated operator).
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
    operator : mapping
        ``OperatorSettings`` fields: the abort's release and watched move out (a run with
        the operator's controls).
    calibration : str or mapping, optional
        The instrument's calibration (:mod:`traction.calibration`): a ``calibration.toml``
        path, ``"auto"`` (a simulated instrument calibrated on the rig, cached), or its
        values (``Calibration.to_meta``'s form). Default: ``"auto"`` where an estimator reads
        it (``transmission``), else none.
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
    calibration: str | Mapping[str, Any] | None = None
    operator: Mapping[str, Any] = dataclasses.field(default_factory=dict)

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
        tables = ("pid", "mpc", "estimator_settings", "supervisor", "resection_settings")
        for name in (*tables, "operator"):
            if not isinstance(getattr(self, name), Mapping):
                bad(name, "a table (mapping) of settings")
        if self.calibration is not None and not isinstance(self.calibration, str | Mapping):
            bad("calibration", "None, a calibration.toml path, 'auto' or a table of values")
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
            "calibration": (
                dict(self.calibration)
                if isinstance(self.calibration, Mapping)
                else self.calibration
            ),
            "operator": dict(self.operator),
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
