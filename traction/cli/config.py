"""The command line's settings: a run's spec from ``--from``, ``--config`` and the flags."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from traction.settings import SettingsError, load_json, override


class _DefaultPreset(str):
    """``--preset``'s default, told apart from the same name given on the command line."""


def _config(args: argparse.Namespace) -> dict:
    """The ``--config`` lab settings file (read and checked once: traction.lab)."""
    if not getattr(args, "config", None):
        return {}
    if getattr(args, "_config_data", None) is None:
        import traction.lab as lab

        args._config_data = lab.load(args.config)
    return args._config_data


def _from_run(args: argparse.Namespace):
    """``--from RUN_DIR``: the spec its ``meta.json`` recorded (``"rig"``), or None."""
    run_dir = getattr(args, "from_run", None)
    if run_dir is None:
        return None
    if not run_dir.strip():
        raise SettingsError("--from: give the run folder to repeat")
    from traction._version import __version__
    from traction.run import RigSpec

    if getattr(args, "out", None) and Path(args.out).resolve() == Path(run_dir).resolve():
        raise SettingsError(f"--from {run_dir} --out {args.out}: the repeat would overwrite it")
    meta = Path(run_dir) / "meta.json"
    try:
        data = load_json(meta, "the run's meta.json")
    except SettingsError as exc:
        raise SettingsError(f"--from {run_dir}: {exc}") from None
    if isinstance(data, dict) and data.get("scenario") is not None:
        raise SettingsError(
            f"--from {run_dir}: a fault-campaign run ({data['scenario']}): its faults are the "
            "study's, not a run spec's; repeat it with traction study faults"
        )
    if not isinstance(data, dict) or not isinstance(data.get("rig"), dict):
        raise SettingsError(
            f'--from {run_dir}: {meta} records no run spec ("rig"): a log from before '
            "traction recorded its settings cannot be repeated"
        )
    try:
        spec = RigSpec.from_dict(data["rig"])
    except (SettingsError, ValueError, TypeError, KeyError) as exc:
        raise SettingsError(f"--from {run_dir}: {meta}: {exc}") from None
    version = data.get("traction_version")
    if version != __version__:
        print(
            f"note: {run_dir} was run by traction {version}, this is {__version__}: a default "
            "that changed in between changes the repeat",
            file=sys.stderr,
        )
    return spec


def _plant_settings(args: argparse.Namespace, base=None):
    """The plant's settings: ``base`` (a ``--from`` run's) or the ``--config`` [plant] table
    on its preset, then the flags given (--preset, --theta, --paper-model, --rate)."""
    from traction.plant.sim.settings import preset

    explicit = not isinstance(args.preset, _DefaultPreset)
    if base is not None:
        if explicit:
            raise SettingsError(f"--preset {args.preset} with --from: the run's plant is its own")
        settings = base
    else:
        import traction.lab as lab

        want = _config(args).get("plant", {}).get("preset")
        if want is not None and explicit and args.preset != want:
            raise SettingsError(
                f"{args.config}: [plant] preset = {want!r} but --preset {args.preset}: give one"
            )
        settings = lab.plant_overrides(preset(want or args.preset), _config(args))
    if args.theta is not None:
        settings = override(settings, {"forceps": {"theta_deg": args.theta}}, "plant")
    if getattr(args, "paper_model", False):
        settings = settings.paper_model()
    rate = getattr(args, "rate", None)
    if rate is not None:
        if not rate > 0:
            raise ValueError(f"--rate {rate}: must be a positive loop rate in Hz")
        settings = override(settings, {"period_s": 1.0 / rate}, "plant")
    return settings


def _supervisor_table(args: argparse.Namespace, base: dict | None = None) -> dict:
    """The supervisor's settings: ``base`` (the file's or the run's), then the
    ``--Fg-max-N``/``--Fp-max-N`` flags (they win), checked now: before any run or port."""
    from traction.supervisor import SupervisorSettings

    table = dict(base or {})
    off = getattr(args, "without_supervisor", False)
    if table.get("enabled") is False and not off:
        raise SettingsError(
            "the run repeated had its supervisor off: repeat it with --without-supervisor "
            "(traction simulate only), or without the supervisor's switch"
        )
    if off:
        table["enabled"] = False
    for key in ("Fg_max_N", "Fp_max_N"):
        value = getattr(args, key, None)
        if value is not None:
            try:
                override(SupervisorSettings(), {key: value}, "supervisor")
            except SettingsError as exc:
                raise SettingsError(f"--{key.replace('_', '-')} {value}: {exc}") from None
            table[key] = value
    return table


def _spec(args: argparse.Namespace):
    """The run's :class:`~traction.run.RigSpec`: ``--from RUN_DIR``'s, else the ``--config``
    file's (traction.lab), else the defaults; then every flag given on the command line."""
    import traction.lab as lab
    from traction.run import RigSpec

    if getattr(args, "from_run", None) is not None and getattr(args, "config", None):
        raise SettingsError("give --from RUN_DIR or --config FILE, not both")
    base = _from_run(args)
    if base is None:
        base = lab.spec(_config(args), checked=True) if getattr(args, "config", None) else RigSpec()
        plant = _plant_settings(args)
    else:
        plant = _plant_settings(args, base.plant_settings())
    changes: dict = {"plant": plant, "supervisor": _supervisor_table(args, base.supervisor)}
    for flag, key in (("controller", "controller"), ("seed", "seed"), ("duration", "duration_s")):
        if getattr(args, flag, None) is not None:
            changes[key] = getattr(args, flag)
    if "+" in (getattr(args, "controller", None) or ""):
        changes["estimator"] = None  # the flag's pair names its estimator: it wins
    if getattr(args, "resection", None):
        changes["resection"] = args.resection
    if getattr(args, "calibration", None):
        changes["calibration"] = calibration_arg(args.calibration)
    if changes.get("resection") or base.resection:
        given = [f"--{f}" for f in ("controller", "profile") if getattr(args, f, None) is not None]
        if given:
            raise SettingsError(
                f"{' and '.join(given)} with a resection: its strategy chooses the controller "
                "and sets the targets"
            )
    if getattr(args, "profile", None) is not None:
        if args.profile.lower().endswith(".csv"):  # one's own targets: t_s,Fg_N,Fp_N
            from traction.reference import from_csv

            changes["reference"] = from_csv(args.profile)
        else:
            changes["reference"] = args.profile
    mpc = _mpc_overrides(args)
    spec = base.replace(**changes)
    ctrl = spec.pair()[0]  # an unknown controller, estimator or strategy: an error now
    if mpc:
        if ctrl not in ("mpc", "mpc-adaptive"):
            raise ValueError(f"MPC settings {sorted(mpc)} given for controller {ctrl!r}")
        spec = spec.replace(mpc={**base.mpc, **mpc})
    return spec


def calibration_arg(text: str) -> str:
    """``--calibration auto|nominal|FILE``: a file is read and checked now (one line if bad),
    and kept as an absolute path (a ``--from`` repeat may run elsewhere)."""
    if text in ("auto", "nominal"):
        return text
    from traction.calibration import read

    read(text)
    return str(Path(text).absolute())


def _realtime(args: argparse.Namespace, period_s: float, yield_gil: bool):
    """The real-time runner's settings (``--realtime`` or ``[realtime] enabled``; the flags
    win over the file's table), or None for a run on the plant's own clock."""
    table = dict(_config(args).get("realtime", {}))
    enabled = table.pop("enabled", False)
    if getattr(args, "realtime", None) is not None:
        enabled = args.realtime
    if not enabled:
        return None
    from traction.run.realtime import RealtimeSettings

    flags = {
        "clock": getattr(args, "clock", None),
        "cpu": getattr(args, "cpu", None),
        "fifo_priority": getattr(args, "fifo", None),
        "spin_s": None if getattr(args, "spin_us", None) is None else args.spin_us * 1e-6,
    }
    table.update({k: v for k, v in flags.items() if v is not None})
    table.setdefault("yield_gil", yield_gil)  # a serial reader thread needs the GIL
    return override(RealtimeSettings(rate_hz=1.0 / period_s), table, "realtime")


def _serial(args: argparse.Namespace) -> dict:
    """The serial link's settings: the flags given, over the file's [serial], over the
    defaults."""
    out = {"port": None, "baud": 921600, "watchdog_ms": 100, "lockstep": False, "reconnect_s": 0.0}
    out.update(_config(args).get("serial", {}))
    for flag, key in (
        ("port", "port"),
        ("baud", "baud"),
        ("watchdog_ms", "watchdog_ms"),
        ("lockstep", "lockstep"),
        ("reconnect", "reconnect_s"),
    ):
        if getattr(args, flag, None) is not None:
            out[key] = getattr(args, flag)
    _check_serial(out)
    return out


#: the longest reconnection a run may wait through, s (our choice: an hour; inf retried forever
#: inside the loop)
MAX_RECONNECT_S = 3600.0


def _check_serial(link: dict) -> None:
    """The link's numbers, each refused in one line where it cannot be one."""

    def bad(key: str, why: str) -> SettingsError:
        return SettingsError(f"serial {key} = {link[key]!r}: {why}")

    for key in ("baud", "watchdog_ms"):
        v = link[key]
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise bad(key, "must be a whole number above 0")
    v = link["reconnect_s"]
    if isinstance(v, bool) or not isinstance(v, int | float) or not 0 <= v <= MAX_RECONNECT_S:
        raise bad("reconnect_s", f"must be a number of seconds from 0 to {MAX_RECONNECT_S:g}")
    if not isinstance(link["lockstep"], bool):
        raise bad("lockstep", "must be true or false")


def _check_duration(args: argparse.Namespace, settings, d=None) -> None:
    flag = getattr(args, "duration", None)
    d = flag if d is None else d
    if d is not None and not d >= settings.period_s:
        name = f"--duration {d}" if flag is not None else f"{_source(args)}: duration_s = {d}"
        raise ValueError(f"{name}: must be at least one control period ({settings.period_s} s)")


def _source(args: argparse.Namespace) -> str:
    """Where the run's settings came from, for an error found when it is assembled."""
    if getattr(args, "from_run", None):
        return f"--from {args.from_run}"
    if getattr(args, "config", None):
        return str(args.config)
    return "the command line"


def _mpc_overrides(args: argparse.Namespace) -> dict:
    """MPC settings from the command line (only those given)."""
    out = {}
    if getattr(args, "solver", None):
        out["solver"] = args.solver
        if args.solver == "generated":  # absolute: a --from repeat may run elsewhere
            folder = args.generated
            if folder is None and (Path("build/mpc") / "manifest.json").is_file():
                folder = "build/mpc"  # the flag's old default, where it holds a build
            out["generated_dir"] = "" if folder is None else str(Path(folder).absolute())
    if getattr(args, "horizon", None) is not None:
        out["horizon"] = args.horizon
    if getattr(args, "prediction_dt", None) is not None:
        out["prediction_dt_s"] = args.prediction_dt
    return out


def _profile_arg(text: str) -> str:
    """argparse type: a named profile or a CSV file of knots (read when the spec is made)."""
    from traction.cli.names import PROFILES

    if text in PROFILES or text.lower().endswith(".csv"):
        return text
    raise argparse.ArgumentTypeError(
        f"unknown profile {text!r}; known: {sorted(PROFILES)}, or a FILE.csv (t_s,Fg_N,Fp_N)"
    )


def _pair_arg(text: str) -> str:
    """argparse type: a controller or a CONTROLLER+ESTIMATOR pair, checked."""
    from traction.control.pairs import parse_pair

    try:
        parse_pair(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text
