"""One lab settings file: every setting of a run, validated, -> a :class:`~traction.run.RigSpec`.

``traction run|simulate --config lab.toml`` reads these tables (each optional)::

    [run]         controller (a name or a pair), estimator, duration_s, seed
    [plant]       preset, then any PlantSettings field (period_s, forceps.theta_deg, ...)
    [pid]         PIDSettings (gains; period_s, if given, must be the plant's)
    [mpc]         MPCSettings (weights, horizon, solver; limits only tighter than the
                  supervisor's; period_s, if given, the plant's)
    [estimator]   name, then the estimator's own settings (ObserverSettings, ...)
    [supervisor]  SupervisorSettings (force limits, thresholds; on a device its HELLO caps
                  the drivers' limits)
    [resection]   strategy, then ResectionSettings (over the tissue's own)
    [reference]   profile = NAME, or csv = PATH (t_s,Fg_N,Fp_N; relative to the file), or
                  knots times_s = [...], Fg_N = [...], Fp_N = [...] (name optional)
    [realtime]    ``traction run``'s real-time runner: enabled (as --realtime), then
                  RealtimeSettings (clock, spin_s, cpu, fifo_priority, ...; the rate is the
                  plant's period)
    [serial]      ``traction run --plant serial``: port, baud, watchdog_ms, lockstep,
                  reconnect_s

Every value is checked when the file is read: an unknown table or key, a wrong type or a
value out of range is a :class:`~traction.settings.SettingsError` naming the file, the table,
the field, the value and the allowed range. ``docs/lab.toml`` is an example a test runs.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from traction.run.spec import MAX_DURATION_S
from traction.settings import SettingsError, load_toml, override

SECTIONS = (
    "run",
    "plant",
    "pid",
    "mpc",
    "estimator",
    "supervisor",
    "resection",
    "reference",
    "realtime",
    "serial",
    "calibration",
    "operator",
)
#: [serial] key -> (type, description, check)
SERIAL_KEYS = {
    "port": (str, "a device path", lambda v: bool(v)),
    "baud": (int, "a whole number > 0", lambda v: v > 0),
    "watchdog_ms": (int, "a whole number > 0, ms", lambda v: v > 0),
    "lockstep": (bool, "true or false", lambda v: True),
    "reconnect_s": (float, "a number >= 0, s", lambda v: math.isfinite(v) and v >= 0),
}
#: [run] key -> (type, description, check)
RUN_KEYS = {
    "controller": (str, "a controller or a pair CONTROLLER+ESTIMATOR", lambda v: True),
    "estimator": (str, "an estimator name", lambda v: True),
    "duration_s": (
        float,
        f"a duration > 0 and at most a week ({MAX_DURATION_S:g}), s",
        lambda v: math.isfinite(v) and 0 < v <= MAX_DURATION_S,
    ),
    "seed": (int, "a whole number from 0 to 2**32 - 1", lambda v: 0 <= v < 2**32),
}


def _check_keys(section: str, table: Mapping[str, Any], keys: Mapping[str, tuple]) -> None:
    """A table of plain values (not a settings class): each key known, of its type (a float
    takes an int; a bool is never a number), passing its check."""
    for key, value in table.items():
        if key not in keys:
            raise SettingsError(f"[{section}] unknown setting {key!r}; known: {sorted(keys)}")
        kind, text, ok = keys[key]
        if kind is float:
            good = isinstance(value, int | float) and not isinstance(value, bool)
        elif kind is bool:
            good = isinstance(value, bool)
        else:
            good = isinstance(value, kind) and not isinstance(value, bool)
        if not (good and ok(value)):
            raise SettingsError(f"[{section}] {key} = {value!r}: expected {text}")


def load(path: str | Path) -> dict[str, dict[str, Any]]:
    """Read and check a lab settings file; returns its tables (a CSV reference's path made
    absolute).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    dict
        Table name -> its settings, each checked.

    Raises
    ------
    SettingsError
        The file unreadable or not TOML, an unknown table or key, a value of the wrong type
        or out of range: the message names the file, table, field, value and range.
    """
    path = Path(path)
    data = load_toml(path)
    check(data, str(path), base_dir=path.parent)
    ref = data.get("reference", {})
    if "csv" in ref:
        data["reference"] = {**ref, "csv": str((path.parent / ref["csv"]).resolve())}
    cal = data.get("calibration", {})
    if cal.get("file") not in (None, *CALIBRATION_MODES):
        data["calibration"] = {"file": str((path.parent / cal["file"]).resolve())}
    return data


#: [calibration] file = one of these, or a calibration.toml path (relative to the lab file)
CALIBRATION_MODES = ("auto", "nominal")


def _check_calibration(table: Mapping[str, Any], base_dir: Path | None) -> None:
    unknown = sorted(set(table) - {"file"})
    if unknown:
        raise SettingsError(f"[calibration] unknown key(s) {unknown}; known: ['file']")
    f = table.get("file")
    if f is None:
        return
    if not isinstance(f, str) or not f.strip():
        raise SettingsError(
            f"[calibration] file = {f!r}: expected a calibration.toml path, 'auto' or 'nominal'"
        )
    if f not in CALIBRATION_MODES:
        from traction.calibration import read

        read(Path(base_dir or ".") / f)


def check(data: Mapping[str, Any], where: str = "settings", base_dir: Path | None = None) -> None:
    """Check every table of ``data`` (see the module docstring); raises ``SettingsError``."""
    unknown = sorted(set(data) - set(SECTIONS))
    if unknown:
        raise SettingsError(f"{where}: unknown table(s) {unknown}; known: {list(SECTIONS)}")
    for name in SECTIONS:
        if not isinstance(data.get(name, {}), Mapping):
            raise SettingsError(f"{where}: [{name}] must be a table of settings")
    try:
        _check_tables(data, base_dir)
    except SettingsError as exc:
        raise SettingsError(f"{where}: {exc}") from None
    except ValueError as exc:  # an unknown name (preset, estimator, strategy, profile)
        raise SettingsError(f"{where}: {exc}") from None


def _check_tables(data: Mapping[str, Any], base_dir: Path | None) -> None:
    from traction.control.pairs import parse_pair
    from traction.estimation import ESTIMATORS, make_estimator
    from traction.model.params import ModelParams
    from traction.mpc import MPCSettings
    from traction.operator.controls import OperatorSettings
    from traction.pid_baseline import PIDSettings
    from traction.plant.sim.settings import PRESETS, preset
    from traction.resection import STRATEGIES, ResectionSettings
    from traction.supervisor import SupervisorSettings

    run = dict(data.get("run", {}))
    _check_keys("run", run, RUN_KEYS)
    if "controller" in run:
        parse_pair(run["controller"])
    if "estimator" in run and run["estimator"] not in ESTIMATORS:
        raise SettingsError(f"[run] estimator = {run['estimator']!r}; known: {list(ESTIMATORS)}")
    plant = dict(data.get("plant", {}))
    name = plant.pop("preset", "bench")
    if not isinstance(name, str) or name not in PRESETS:
        raise SettingsError(f"[plant] preset = {name!r} is not a preset; known: {sorted(PRESETS)}")
    override(preset(name), plant, "plant")
    override(PIDSettings(), data.get("pid", {}), "pid")
    override(MPCSettings(), data.get("mpc", {}), "mpc")
    if "enabled" in data.get("supervisor", {}):  # it switched the supervisor off, silently
        raise SettingsError(
            "[supervisor] enabled: a settings file does not switch the supervisor off; "
            "traction simulate --without-supervisor runs a simulation without it (said in a "
            "banner, an event and meta.json), never a device"
        )
    override(SupervisorSettings(), data.get("supervisor", {}), "supervisor")
    override(OperatorSettings(), data.get("operator", {}), "operator")
    est = dict(data.get("estimator", {}))
    est_name = est.pop("name", None)
    if est_name is not None:
        if est_name not in ESTIMATORS:
            raise SettingsError(f"[estimator] name = {est_name!r}; known: {list(ESTIMATORS)}")
        make_estimator(est_name, ModelParams(), est)
    elif est:
        raise SettingsError("[estimator] settings need the estimator's name (name = ...)")
    res = dict(data.get("resection", {}))
    strategy = res.pop("strategy", None)
    if strategy is not None and strategy not in STRATEGIES:
        raise SettingsError(f"[resection] strategy = {strategy!r}; known: {list(STRATEGIES)}")
    override(ResectionSettings(), res, "resection")
    reference(data.get("reference", {}), base_dir)
    _check_calibration(data.get("calibration", {}), base_dir)
    rt = dict(data.get("realtime", {}))
    enabled = rt.pop("enabled", False)
    if not isinstance(enabled, bool):
        raise SettingsError(f"[realtime] enabled = {enabled!r}: expected true or false")
    if "rate_hz" in rt:
        raise SettingsError("[realtime] rate_hz: the rate is the plant's ([plant] period_s)")
    from traction.run.realtime import RealtimeSettings

    override(RealtimeSettings(), rt, "realtime")
    _check_keys("serial", data.get("serial", {}), SERIAL_KEYS)


def reference(table: Mapping[str, Any], base_dir: Path | None = None):
    """The [reference] table as a Reference (``None`` when the table is empty)."""
    from traction.reference import PiecewiseLinear, from_csv, make_profile

    t = dict(table)
    forms = [k for k in ("profile", "csv", "times_s") if k in t]
    if not t:
        return None
    if len(forms) != 1:
        raise SettingsError(
            "[reference] give one of: profile = NAME, csv = PATH, or the knots times_s, "
            f"Fg_N, Fp_N (got {sorted(t)})"
        )
    form = forms[0]
    if form in ("profile", "csv") and not isinstance(t[form], str):
        raise SettingsError(f"[reference] {form} = {t[form]!r}: expected a string")
    allowed = {
        "profile": {"profile"},
        "csv": {"csv"},
        "times_s": {"times_s", "Fg_N", "Fp_N", "name"},
    }
    extra = sorted(set(t) - allowed[form])
    if extra:
        raise SettingsError(f"[reference] unknown setting(s) {extra} with {form}")
    if form == "profile":
        return make_profile(t["profile"])
    if form == "csv":
        p = Path(t["csv"])
        return from_csv(p if p.is_absolute() or base_dir is None else base_dir / p)
    for k in ("times_s", "Fg_N", "Fp_N"):
        v = t.get(k)
        if (
            not isinstance(v, list)
            or not v
            or any(isinstance(x, bool) or not isinstance(x, int | float) for x in v)
        ):
            raise SettingsError(f"[reference] {k} = {v!r}: expected a list of numbers")
    if not len(t["times_s"]) == len(t["Fg_N"]) == len(t["Fp_N"]):
        raise SettingsError("[reference] times_s, Fg_N and Fp_N must have the same length")
    from traction.reference import check_targets

    try:
        check_targets(t["Fg_N"], t["Fp_N"])
    except ValueError as exc:
        raise SettingsError(f"[reference] {exc}") from None
    try:
        return PiecewiseLinear(
            tuple(map(float, t["times_s"])),
            tuple(map(float, t["Fg_N"])),
            tuple(map(float, t["Fp_N"])),
            name=str(t.get("name", "lab")),
        )
    except ValueError as exc:
        raise SettingsError(f"[reference] {exc}") from None


def plant_settings(data: Mapping[str, Any]):
    """The [plant] table as PlantSettings (its preset, then its fields)."""
    from traction.plant.sim.settings import preset

    return plant_overrides(preset(data.get("plant", {}).get("preset", "bench")), data)


def load_spec(path: str | Path):
    """A lab settings file as a run spec: :func:`load` then :func:`spec`.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    RigSpec

    Raises
    ------
    SettingsError
        As :func:`load`.
    """
    return spec(load(path), checked=True)


def spec(data: Mapping[str, Any], checked: bool = False):
    """A lab file's tables as a run spec.

    Parameters
    ----------
    data : mapping
        The tables (as :func:`load` returns them, or built by hand).
    checked : bool
        True when ``data`` comes from :func:`load`, which checked it already (a CSV
        reference read once more, not twice).

    Returns
    -------
    RigSpec
        Its fields from the tables; what the file leaves out keeps ``RigSpec``'s default.

    Raises
    ------
    SettingsError
        A table the file did not pass through :func:`load` and that is wrong.
    """
    from traction.run import RigSpec

    if not checked:
        check(data)
    run = data.get("run", {})
    est = dict(data.get("estimator", {}))
    est_name = est.pop("name", None) or run.get("estimator")
    res = dict(data.get("resection", {}))
    strategy = res.pop("strategy", None)
    ref = reference(data.get("reference", {}))
    fields: dict[str, Any] = {
        "plant": plant_settings(data),
        "controller": run.get("controller", "pid"),
        "estimator": est_name,
        "duration_s": float(run["duration_s"]) if "duration_s" in run else None,
        "seed": int(run.get("seed", 0)),
        "pid": dict(data.get("pid", {})),
        "mpc": dict(data.get("mpc", {})),
        "estimator_settings": est,
        "supervisor": dict(data.get("supervisor", {})),
        "resection": strategy,
        "resection_settings": res,
        "operator": dict(data.get("operator", {})),
    }
    if ref is not None:
        fields["reference"] = ref
    if data.get("calibration", {}).get("file"):
        fields["calibration"] = data["calibration"]["file"]
    return RigSpec(**fields)


def plant_overrides(settings, tables: Mapping[str, Any]):
    """``settings`` with the [plant] table's fields (not its preset: a study runs its own)."""
    plant = dict(tables.get("plant", {}))
    plant.pop("preset", None)
    return override(settings, plant, "plant") if plant else settings


def apply(spec, tables: Mapping[str, Any]):
    """A study's run with a lab file's tables under the study's own settings: [pid], [mpc]
    and [supervisor] fields, [estimator]'s settings where the run uses that estimator,
    [resection]'s on a resection ([plant]: :func:`plant_overrides`, applied by the study
    before its own overrides). The study's own settings win: they are its experiment."""
    if not tables:
        return spec
    est = dict(tables.get("estimator", {}))
    name = est.pop("name", None)
    res = dict(tables.get("resection", {}))
    res.pop("strategy", None)
    changes: dict[str, Any] = {
        "pid": {**tables.get("pid", {}), **spec.pid},
        "mpc": {**tables.get("mpc", {}), **spec.mpc},
        "supervisor": {**tables.get("supervisor", {}), **spec.supervisor},
        "resection_settings": {**res, **spec.resection_settings},
    }
    if name is not None and spec.pair()[1] == name:
        changes["estimator_settings"] = {**est, **spec.estimator_settings}
    if spec.calibration is None and tables.get("calibration", {}).get("file"):
        changes["calibration"] = tables["calibration"]["file"]
    return spec.replace(**changes)


#: what a study takes from a lab file (it sets its own runs, targets and presets)
STUDY_SECTIONS = ("plant", "pid", "mpc", "estimator", "supervisor", "resection", "calibration")


def for_studies(path, note=None) -> dict[str, dict[str, Any]]:
    """A lab file for ``traction study|compare --config``: checked, whole; a study takes its
    [plant] fields (not the preset: a study runs its own; --preset runs it on another),
    [pid] [mpc] [estimator] [supervisor] [resection]. What it leaves out ([run],
    [reference], [realtime], [serial], the preset) is named to ``note`` (a callable)."""
    tables = load(path)
    left = [f"[{t}]" for t in tables if t not in STUDY_SECTIONS]
    plant = dict(tables.get("plant", {}))
    if "preset" in plant:
        left.append("[plant] preset")
        plant.pop("preset")
    out = {t: v for t, v in tables.items() if t in STUDY_SECTIONS}
    if plant:
        out["plant"] = plant
    else:
        out.pop("plant", None)
    if left and note is not None:
        note(f"{path}: {', '.join(left)} left out: a study sets its own runs, targets and presets")
    return out


__all__ = [
    "RUN_KEYS",
    "STUDY_SECTIONS",
    "load_spec",
    "SECTIONS",
    "apply",
    "check",
    "for_studies",
    "load",
    "plant_overrides",
    "plant_settings",
    "reference",
    "spec",
]
