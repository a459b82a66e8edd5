"""Command line: ``traction simulate``, ``traction model``."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from traction._version import __version__
from traction.settings import SettingsError, override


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
    if not run_dir:
        return None
    from traction.rig import RigSpec

    meta = Path(run_dir) / "meta.json"
    try:
        data = json.loads(meta.read_text())
    except OSError as exc:
        raise SettingsError(f"--from {run_dir}: cannot read {meta}: {exc}") from None
    except json.JSONDecodeError as exc:
        raise SettingsError(f"--from {run_dir}: {meta} is not valid JSON ({exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("rig"), dict):
        raise SettingsError(
            f'--from {run_dir}: {meta} records no run spec ("rig"): a log from before '
            "traction recorded its settings cannot be repeated"
        )
    try:
        return RigSpec.from_dict(data["rig"])
    except (SettingsError, ValueError, TypeError, KeyError) as exc:
        raise SettingsError(f"--from {run_dir}: {meta}: {exc}") from None


def _plant_settings(args: argparse.Namespace, base=None):
    """The plant's settings: ``base`` (a ``--from`` run's) or the ``--config`` [plant] table
    on its preset, then the flags given (--preset, --theta, --paper-model, --rate)."""
    from traction.io.sim_settings import preset

    explicit = not isinstance(args.preset, _DefaultPreset)
    if base is not None:
        if explicit:
            raise SettingsError(f"--preset {args.preset} with --from: the run's plant is its own")
        settings = base
    else:
        table = dict(_config(args).get("plant", {}))
        want = table.pop("preset", None)
        if want is not None and explicit and args.preset != want:
            raise SettingsError(
                f"{args.config}: [plant] preset = {want!r} but --preset {args.preset}: give one"
            )
        settings = preset(want or args.preset)
        if table:
            settings = override(settings, table, "plant")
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
    ``--Fg-max``/``--Fp-max`` flags (they win), checked now: before any run or port."""
    from traction.supervisor import SupervisorSettings

    table = dict(base or {})
    for flag, key in (("Fg_max", "Fg_max_N"), ("Fp_max", "Fp_max_N")):
        value = getattr(args, flag, None)
        if value is not None:
            try:
                override(SupervisorSettings(), {key: value}, "supervisor")
            except SettingsError as exc:
                raise SettingsError(f"--{flag.replace('_', '-')} {value}: {exc}") from None
            table[key] = value
    return table


def _spec(args: argparse.Namespace):
    """The run's :class:`~traction.rig.RigSpec`: ``--from RUN_DIR``'s, else the ``--config``
    file's (traction.lab), else the defaults; then every flag given on the command line."""
    import traction.lab as lab
    from traction.rig import RigSpec

    base = _from_run(args)
    if base is not None and getattr(args, "config", None):
        raise SettingsError("give --from RUN_DIR or --config FILE, not both")
    if base is None:
        base = lab.spec(_config(args)) if getattr(args, "config", None) else RigSpec()
        plant = _plant_settings(args)
    else:
        plant = _plant_settings(args, base.plant_settings())
    changes: dict = {"plant": plant, "supervisor": _supervisor_table(args, base.supervisor)}
    for flag, key in (("controller", "controller"), ("seed", "seed"), ("duration", "duration_s")):
        if getattr(args, flag, None) is not None:
            changes[key] = getattr(args, flag)
    if getattr(args, "profile", None) is not None:
        changes["reference"] = args.profile
    if getattr(args, "resection", None):
        changes["resection"] = args.resection
    mpc = _mpc_overrides(args)
    spec = base.replace(**changes)
    ctrl = spec.pair()[0]  # an unknown controller, estimator or strategy: an error now
    if mpc:
        if ctrl not in ("mpc", "mpc-adaptive"):
            raise ValueError(f"MPC settings {sorted(mpc)} given for controller {ctrl!r}")
        spec = spec.replace(mpc={**base.mpc, **mpc})
    return spec


def _check_duration(args: argparse.Namespace, settings, d=None) -> None:
    d = getattr(args, "duration", None) if d is None else d
    if d is not None and not d >= settings.period_s:
        raise ValueError(
            f"--duration {d}: must be at least one control period ({settings.period_s} s)"
        )


def _mpc_overrides(args: argparse.Namespace) -> dict:
    """MPC settings from the command line (only those given)."""
    out = {}
    if getattr(args, "solver", None):
        out["solver"] = args.solver
        if args.solver == "generated":
            out["generated_dir"] = args.generated
    if getattr(args, "horizon", None) is not None:
        out["horizon"] = args.horizon
    if getattr(args, "prediction_dt", None) is not None:
        out["prediction_dt_s"] = args.prediction_dt
    return out


def cmd_model(args: argparse.Namespace) -> int:
    from traction.model import gain_schedule, grasp_ratio, paper_state_space

    params = _plant_settings(args).forceps
    lin = paper_state_space(params)
    out = {
        "theta_deg": params.theta_deg,
        "A": lin.A.tolist(),
        "B": lin.B.tolist(),
        "C": lin.C.tolist(),
        "D": lin.D.tolist(),
        "G": grasp_ratio(params),
        "f": gain_schedule(params),
        "rank_ctrb": lin.rank_ctrb(),
        "rank_obsv": lin.rank_obsv(),
    }
    if args.dt is not None:
        d = lin.discretize(args.dt)
        out["discrete"] = {"dt_s": args.dt, "A": d.A.tolist(), "B": d.B.tolist()}
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        for k, v in out.items():
            print(f"{k:>10}: {v}")
    return 0


def _save_tail(log) -> str:
    """Where the rows and events still in memory went, when ``--out`` failed."""
    import tempfile

    try:
        where = log.save(tempfile.mkdtemp(prefix="traction-log-tail-"))
    except OSError as exc:
        n, m = len(log), len(log.events)
        return f"the {n} rows and {m} events in memory could not be saved ({exc})"
    return f"the last {len(log)} rows and {len(log.events)} events in memory were saved to {where}"


def _run_and_report(args, spec, plant) -> int:
    """The closed loop of ``simulate`` and ``run``: assemble ``spec`` on ``plant``
    (traction.rig), stream the log to ``--out``, plot it, report; a failure keeps the partial
    log (exit 1), Ctrl-C too (exit 130), SIGTERM too (exit 143); each way the plant is closed
    (a device gets its STOP)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return _run_and_report_inner(args, spec, plant)
    from traction.loop import sigterm_handler

    previous = signal.signal(signal.SIGTERM, sigterm_handler)
    try:
        return _run_and_report_inner(args, spec, plant)
    finally:
        signal.signal(signal.SIGTERM, previous)


def _run_and_report_inner(args, spec, plant) -> int:
    from traction.loop import LoopError, Terminated
    from traction.rig import assemble

    try:
        rig = assemble(spec, plant=plant)
    except BaseException:
        plant.close()  # a device gets its STOP before the error is reported
        raise
    for note in rig.notes:
        print(f"note: {note}", file=sys.stderr)
    settings = rig.settings
    overrides = dict(spec.mpc)
    what = f"resection ({spec.resection})" if spec.resection else _ref_name(spec.reference)
    out = Path(args.out)

    def progress(frac: float) -> None:
        if sys.stderr.isatty():
            print(f"\r  running {what}: {100 * frac:5.1f} %", end="", file=sys.stderr)

    meta = {"profile": what, "command": sys.argv}
    pacer = None
    if getattr(args, "realtime", False):
        from traction.realtime import Pacer, RealtimeSettings

        pacer = Pacer(
            RealtimeSettings(
                rate_hz=1.0 / settings.period_s,
                clock=args.clock,
                **({} if args.spin_us is None else {"spin_s": args.spin_us * 1e-6}),
                cpu=args.cpu,
                fifo_priority=args.fifo,
                yield_gil=getattr(plant, "paced", None) is not None,  # a serial reader thread
            )
        )
        meta["realtime"] = dataclasses.asdict(pacer.s)
    try:
        with plant:
            log = rig.run(out_dir=out, progress=progress, pacer=pacer, meta=meta)
    except LoopError as exc:
        if exc.write_error is not None:
            print(
                f"\ntraction: error: {exc}; the run was stopped and the plant closed; "
                f"{_save_tail(exc.runlog)}",
                file=sys.stderr,
            )
            return 1
        print(f"\ntraction: error: {exc}; partial log written to {out}", file=sys.stderr)
        _write_timing(pacer, out)
        return 1
    except Terminated:
        print(
            f"\nterminated (SIGTERM); the plant was closed; the log so far is in {out}",
            file=sys.stderr,
        )
        _write_timing(pacer, out)
        return 143
    except KeyboardInterrupt:
        print(f"\ninterrupted; the log so far is in {out}", file=sys.stderr)
        _write_timing(pacer, out)
        return 130
    if sys.stderr.isatty():
        print(file=sys.stderr)
    try:
        log.write_parquet(out)
        log.plot(out / "run.png")
    except OSError as exc:
        print(
            f"traction: error: the run ended ({log.meta.get('status')}) and its log "
            f"(run.csv, events.csv, meta.json) is complete in {out}, but writing the "
            f"parquet/figure failed: {exc}",
            file=sys.stderr,
        )
        return 1
    events = [e for e in log.events if not e.kind.endswith(("_cleared", "clip_end"))]
    print(
        f"wrote {out / 'run.csv'} ({len(log)} rows), {out / 'events.csv'} "
        f"({len(log.events)} events), {out / 'meta.json'}, {out / 'run.png'}"
    )
    for e in events[:10]:
        print(f"  event t={e.time_s:7.3f} s  {e.kind}: {e.message}")
    if len(events) > 10:
        print(f"  ... {len(events) - 10} more in events.csv")
    try:
        print("\n".join(_run_summary(log, out)))
    except OSError as exc:
        print(f"traction: error: writing {out / 'summary.json'} failed: {exc}", file=sys.stderr)
        return 1
    counters = getattr(plant, "counters", None)
    if counters is not None:
        print(f"link: {counters}, decoder errors {plant.decoder.errors}")
    if pacer is not None:
        try:
            summary = pacer.write(out)
        except OSError as exc:
            print(
                f"traction: error: writing the timing report to {out} failed: {exc}",
                file=sys.stderr,
            )
            return 1
        print(
            f"\nreal-time loop: {summary['cycles']} cycles at {summary['rate_hz']:g} Hz on the "
            f"{summary['clock']} clock; controller {rig.spec.pair()[0]}"
            + (f" ({overrides})" if overrides else "")
        )
        print(pacer.table(summary))
        if summary["deadline_misses"] is not None:
            print(
                f"deadline misses: {summary['deadline_misses']} of {summary['cycles']} "
                f"({100 * summary['miss_rate']:.3f} %)"
            )
        for k, v in summary["process"].items():
            print(f"  {k}: {v}")
        print(f"timing: {out / 'timing.csv'}, {out / 'timing.json'}, {out / 'timing.png'}")
    return 0


def _write_timing(pacer, out: Path) -> None:
    """The timing report of a run that ended early, where it can be written."""
    if pacer is None:
        return
    try:
        pacer.write(out)
    except OSError as exc:
        print(f"traction: error: writing the timing report failed: {exc}", file=sys.stderr)


def _ref_name(ref) -> str:
    return ref if isinstance(ref, str) else ref.describe().get("name", type(ref).__name__)


def cmd_simulate(args: argparse.Namespace) -> int:
    from traction.rig import open_plant

    spec = _spec(args)
    _check_duration(args, spec.plant_settings(), spec.duration_s)
    return _run_and_report(args, spec, open_plant(spec))


def _print_step(summary: dict) -> None:
    """The four step figures beside the paper's; the 25 % verdict is the PID's calibration
    (another controller's figures are its own response, shown beside the paper's PID)."""
    names = {"rise_s": "rise 10-90 %", "displacement_mm": "displacement"}
    units = {"rise_s": "s", "displacement_mm": "mm"}
    est = summary.get("estimator", "paper")
    # the calibrated pair, on the experiment as the paper ran it (not scaled to a tissue's grip)
    scaled = summary.get("limits", {}).get("Fp_scale_min", 1.0) < 1.0
    judge = summary["controller"] == "pid" and est == "paper" and not scaled
    why = "; F_p* scaled to the tissue's grip, not the paper's experiment" if scaled else ""
    print(
        f"step responses at theta = {summary['theta_deg']:g} deg "
        f"(controller {summary['controller']}+{est}"
        + ("" if judge else (why or "; beside the paper's PID, not a calibration"))
        + "):"
    )
    for ch, figs in summary["calibration"].items():
        for key, c in figs.items():
            sim = "n/a" if c["sim"] is None else f"{c['sim']:.3f}"
            dev = "" if c["deviation"] is None else f"{100 * c['deviation']:+5.1f} %"
            ok = ("ok" if c["within_25pct"] else "OUTSIDE 25 %") if judge else ""
            print(
                f"  {ch} {names[key]:>13}: {sim:>6} {units[key]:<2} paper {c['paper']:<4} "
                f"{units[key]:<2} {dev}  {ok}".rstrip()
            )


def _run_summary(log, out: Path) -> list[str]:
    """The run's errors (whole run), peaks, fallbacks and tissue outcome: printed, and written
    to ``out/summary.json`` for scripts."""
    import numpy as np

    from traction.metrics import run_metrics
    from traction.studies.base import solver_steps, tissue_outcomes

    m = run_metrics(log.columns)
    lost = tissue_outcomes(log.events)
    peaks = {}
    for f in ("Fg", "Fp"):
        col = np.asarray(log[f"{f}_true_N"], dtype=float)
        peaks[f"{f}_true_max_N"] = float(np.nanmax(col)) if np.isfinite(col).any() else None
    summary = {
        **m,
        **peaks,
        **solver_steps(log["ctrl_status"]),
        **lost,
        "events": len(log.events),
        "status": log.meta.get("status"),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    lines = ["errors over the run (N; tracking = F* - F^e, true = F* - F_true):"]
    for f, name in (("Fg", "F_g"), ("Fp", "F_p")):
        t, tt = m[f]["tracking"], m[f].get("tracking_true")
        line = f"  {name}: tracking rms/max {_f(t['rms'])}/{_f(t['max'])}"
        if tt and tt["rms"] is not None:
            line += f", true rms/max {_f(tt['rms'])}/{_f(tt['max'])}"
        lines.append(line)
    lost_text = ", ".join(f"{k} {v}" for k, v in lost.items())
    peak_text = ", ".join(
        f"true {f} max {v:.3f} N"
        for f, v in (("F_g", peaks["Fg_true_max_N"]), ("F_p", peaks["Fp_true_max_N"]))
        if v is not None
    )
    lines.append(
        f"  {peak_text + '; ' if peak_text else ''}fallback steps {summary['fallback_steps']}; "
        f"tissue: {lost_text} -> {out / 'summary.json'}"
    )
    return lines


def _print_worst(summary: dict) -> None:
    w = summary["worst"]
    for f in ("Fg", "Fp"):
        t, e = w[f]["tracking"], w[f]["estimation"]
        print(
            f"  worst {f}: tracking mean/rms/max = {_f(t['mean'])}/{_f(t['rms'])}/"
            f"{_f(t['max'])} N, estimation rms = {_f(e['rms'])} N"
        )
    lim = summary.get("limits", {})
    if "runs_tissue_lost" in lim:
        print(
            f"  outcomes: {lim['runs']} runs, tissue lost in {lim['runs_tissue_lost']} "
            f"(slips {lim['slips']}, splits {lim['splits']}, breaks {lim['breaks']}), "
            f"fallback steps {lim['fallback_steps']} in {lim['runs_with_fallback']} runs, "
            f"supervisor reactions {lim.get('supervisor_reactions', 0)}"
        )
        if lim.get("Fp_scale_min", 1.0) < 1.0:
            print(
                f"  F_p targets scaled by as little as {lim['Fp_scale_min']:.3f} to stay within "
                "half the tissue's grip (studies.base.fit_to_grip)"
            )


def _f(v) -> str:
    return "-" if v is None else f"{v:.4f}"


def _executor(args: argparse.Namespace):
    """A Dask cluster's executor for ``--scheduler ADDRESS`` (the optional extra), else None."""
    if not getattr(args, "scheduler", None):
        return None
    try:
        from dask.distributed import Client
    except ImportError as exc:
        raise ValueError(
            "--scheduler needs dask.distributed: pip install 'traction[dask]'"
        ) from exc
    try:
        client = Client(args.scheduler, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise ValueError(f"--scheduler {args.scheduler}: cannot reach it ({exc})") from exc
    return client.get_executor()


def _pair_arg(text: str) -> str:
    """argparse type: a controller or a CONTROLLER+ESTIMATOR pair, checked."""
    from traction.control.pairs import parse_pair

    try:
        parse_pair(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def cmd_study(args: argparse.Namespace) -> int:
    from traction.studies import get_study, run_study

    out = Path(args.out)
    study = get_study(args.name)
    options = study.cli_options(args)  # its flags; a bad one: a one-line error before any run
    summary = run_study(
        args.name,
        args.controller,
        out,
        workers=args.workers,
        progress=not args.quiet,
        executor=_executor(args),
        **options,
    )
    print("\n".join(study.lines(args.controller, summary, out)))
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from traction.studies.compare import (
        check_controllers,
        compare,
        headline_table,
        targets,
        targets_table,
        timing_line,
    )

    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    check_controllers(controllers)  # a bad pair: a one-line error before any run
    studies = [s.strip() for s in args.studies.split(",")] if args.studies else None
    out = Path(args.out)
    from traction.studies.compare import QUICK_OPTIONS, QUICK_SEEDS, QUICK_STUDIES

    options, seeds = None, args.seeds
    if args.quick:
        studies = studies or list(QUICK_STUDIES)
        options, seeds = QUICK_OPTIONS, min(seeds, QUICK_SEEDS)
    summaries = compare(
        out,
        controllers,
        studies,
        workers=args.workers,
        progress=not args.quiet,
        options=options,
        resection_seeds=seeds,
        executor=_executor(args),
    )
    print(f"report: {out / 'report.md'}")
    timing = json.loads((out / "summary.json").read_text()).get("timing")
    if timing:
        print(f"compare: {timing_line(timing)}")
    if "traction" in summaries:
        print("\nsimultaneous traction, pulling phase, worst case over theta and repeats:")
        print(headline_table(summaries, controllers))
    rows = targets(summaries)
    if rows:
        print("targets (the MPC against the PID, per pair):")
        print(targets_table(rows))
    if "step" in summaries:
        from traction.studies.step import step_lines

        for c in controllers:
            print("\n".join(step_lines(summaries["step"][c])))
    if "resection" in summaries:
        from traction.studies.resection import table

        print("\nresection (Algorithm 1), outcomes per tissue and strategy:")
        print(table(summaries["resection"]))
    return 0


def cmd_codegen(args: argparse.Namespace) -> int:
    import time

    from traction.mpc import MPCSettings
    from traction.mpc.codegen import CodegenError, generate

    data: dict = {}
    if args.config:  # a lab file: the library's compile-time limits are the run's (one owner)
        import traction.lab as lab
        from traction.registry import check_period, mpc_overrides
        from traction.rig import limits

        tables = lab.load(args.config)
        plant = lab.plant_settings(tables)
        if args.period is not None:
            check_period("--period", args.period, plant.period_s)
        lim = limits(plant, tables.get("supervisor", {}))
        data = mpc_overrides(plant.period_s, lim, tables.get("mpc", {}))
    for key, value in (
        ("horizon", args.horizon),
        ("period_s", args.period),
        ("prediction_dt_s", args.prediction_dt),
    ):
        if value is not None:
            data[key] = value
    settings = override(MPCSettings(), data, "mpc")
    t0 = time.perf_counter()
    try:
        manifest = generate(settings, args.out, **({"cflags": args.cflags} if args.cflags else {}))
    except CodegenError as exc:
        print(f"traction: error: {exc}", file=sys.stderr)
        return 1
    out = Path(args.out)
    print(
        f"generated and compiled the MPC step (N = {settings.horizon}, prediction interval "
        f"{settings.dt_pred_s * 1e3:g} ms) in {time.perf_counter() - t0:.1f} s"
    )
    print(f"  library:     {out / manifest['library']}")
    print(f"  manifest:    {out / 'manifest.json'}")
    print(f"  fingerprint: {manifest['fingerprint'][:16]}...")
    print(f"  compiler:    {manifest['compiler_version']}  ({manifest['cflags']})")
    print(
        f"use it with:  traction simulate --controller mpc --solver generated "
        f"--generated {out} --out runs/sim"
    )
    return 0


def cmd_emulate(args: argparse.Namespace) -> int:
    from traction.io.emulator import EmulatorFaults, ServeSettings, check_rates, serve

    if args.pty and args.port:
        raise ValueError("give --pty or --port PATH, not both")
    check_rates(args.rate, args.lockstep, ("--rate", "--lockstep"))
    # the plant as simulate/run build it (--preset, --config's [plant], --theta); --rate here
    # is the sensor rate, not the loop rate, so it stays out of the plant settings
    plant = _plant_settings(argparse.Namespace(**{**vars(args), "rate": None}))
    faults = EmulatorFaults(
        drop_rate=args.drop_rate,
        corrupt_rate=args.corrupt_rate,
        delay_s=args.delay,
        stall_at_s=args.stall_at,
        stall_for_s=args.stall_for,
        disconnect_at_s=args.disconnect_at,
    )
    settings = ServeSettings(
        rate_hz=args.rate,
        lockstep_s=args.lockstep,
        seed=args.seed,
        port=args.port,
        baud=args.baud,
        link=args.link,
        faults=faults,
    )
    # serve prints to stdout and, from the main thread, stops cleanly on SIGTERM
    return serve(settings, plant)


def cmd_run(args: argparse.Namespace) -> int:
    from traction.io.serial_plant import SerialLinkError, SerialPlant
    from traction.rig import open_plant

    spec = _spec(args)  # every setting checked before the port opens
    settings = spec.plant_settings()
    _check_duration(args, settings, spec.duration_s)
    if args.plant == "sim":  # a resection: the bridge tissue, cut by the simulated operator
        return _run_and_report(args, spec, open_plant(spec))
    if not args.port:
        raise ValueError("--plant serial needs --port PATH (the device or emulator path)")
    try:
        plant = SerialPlant(
            args.port,
            period_s=settings.period_s,
            baudrate=args.baud,
            watchdog_ms=args.watchdog_ms,
            lockstep=args.lockstep,
            reconnect_s=args.reconnect,
        )
    except SerialLinkError as exc:
        print(f"traction: error: {exc}", file=sys.stderr)
        return 2
    # the device's HELLO sets the limits (capped by the configured) and the spring: rig.assemble
    return _run_and_report(args, spec, plant)


def build_parser() -> argparse.ArgumentParser:
    from traction.io.sim_settings import PRESETS
    from traction.reference import PROFILES

    ap = argparse.ArgumentParser(
        prog="traction",
        description="Grasping- and pulling-force control of force-sensing surgical forceps.",
    )
    ap.add_argument("--version", action="version", version=f"traction {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)

    def plant_args(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--preset",
            default=_DefaultPreset("bench"),
            choices=sorted(PRESETS),
            help="tissue preset of the simulated plant (default: bench)",
        )
        p.add_argument("--theta", type=float, default=None, help="grasping angle, deg")
        p.add_argument(
            "--config",
            help="a lab settings file (TOML: [run] [plant] [pid] [mpc] [estimator] [supervisor] "
            "[resection] [reference]; see docs/lab.toml); model and emulate use its [plant]",
        )

    def limit_args(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--Fg-max",
            dest="Fg_max",
            type=float,
            default=None,
            metavar="N",
            help="the supervisor's grasping-force limit, N (default 1.0: tissue break)",
        )
        p.add_argument(
            "--Fp-max",
            dest="Fp_max",
            type=float,
            default=None,
            metavar="N",
            help="the supervisor's pulling-force limit, N (default 3.0: tissue split)",
        )

    def mpc_args(p: argparse.ArgumentParser) -> None:
        p.add_argument("--rate", type=float, default=None, help="loop rate, Hz (default: 100)")
        p.add_argument(
            "--solver",
            choices=["osqp", "generated"],
            default=None,
            help="the MPC's QP solver (default osqp; generated: the `traction codegen` library)",
        )
        p.add_argument("--generated", default="build/mpc", help="the codegen output folder")
        p.add_argument("--horizon", type=int, default=None, help="MPC prediction steps")
        p.add_argument("--prediction-dt", type=float, default=None, help="MPC interval, s")

    def run_args(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--profile", default=None, choices=sorted(PROFILES), help="target profile (traction)"
        )
        p.add_argument(
            "--controller", default=None, type=_pair_arg, help="a controller or a pair (pid)"
        )
        p.add_argument("--seed", type=int, default=None, help="the plant's seed (0)")
        p.add_argument("--duration", type=float, default=None, help="s (default: the profile's)")
        p.add_argument(
            "--from",
            dest="from_run",
            default=None,
            metavar="RUN_DIR",
            help="repeat the run logged in RUN_DIR (its meta.json's settings; flags given win)",
        )

    m = sub.add_parser("model", help="print the derived state space at a grasping angle")
    plant_args(m)
    m.add_argument("--dt", type=float, default=None, help="also print the ZOH form, period s")
    m.add_argument("--json", action="store_true", help="JSON output")
    m.set_defaults(func=cmd_model)

    s = sub.add_parser("simulate", help="closed-loop run on the simulated plant")
    plant_args(s)
    run_args(s)
    s.add_argument(
        "--paper-model",
        action="store_true",
        help="switch every truth departure off (the plant is the paper's model)",
    )
    s.add_argument("--out", required=True, help="output folder")
    mpc_args(s)
    limit_args(s)
    s.set_defaults(func=cmd_simulate)

    from traction.studies import STUDIES
    from traction.studies.compare import DEFAULT_CONTROLLERS

    st = sub.add_parser("study", help="run one of the paper's experiments")
    st.add_argument("name", choices=[*STUDIES, "resection", "robustness", "calibration"])
    st.add_argument(
        "--controller",
        default="pid",
        type=_pair_arg,
        help="a controller or a pair CONTROLLER+ESTIMATOR (pid = pid+paper, mpc = mpc+observer)",
    )
    st.add_argument("--out", default=None, help="output folder (default: runs/study-NAME)")
    st.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    st.add_argument("--quiet", action="store_true", help="no progress bar")
    st.add_argument(
        "--seeds",
        type=int,
        default=None,
        help="resection: seeds per tissue and strategy (8); calibration: forceps drawn (5)",
    )
    st.add_argument("--quick", action="store_true", help="calibration: the headline runs only")
    st.add_argument("--scheduler", default=None, help="a Dask scheduler's address (optional)")
    st.add_argument("--draws", default=None, help="robustness: seeded draws per pair (50)")
    st.add_argument("--controllers", default=None, help="robustness: comma-separated pairs")
    st.add_argument("--seed", default=None, help="robustness: the first draw's seed (1)")
    st.add_argument(
        "--preset",
        default=None,
        choices=sorted(PRESETS),
        help="the plant preset (default: the study's own, bench for most; on chicken and "
        "beef the studies' and robustness' F_p targets are scaled to half the tissue's grip; "
        "calibration runs the paper's forces; the resection and identification run their own)",
    )
    st.set_defaults(func=cmd_study)

    c = sub.add_parser("compare", help="every study for every controller, one report")
    c.add_argument("--out", default="runs/compare", help="report folder")
    c.add_argument(
        "--controllers",
        default=",".join(DEFAULT_CONTROLLERS),
        help="comma-separated pairs CONTROLLER[+ESTIMATOR] (a bare name: the controller's "
        "own estimator); default: %(default)s",
    )
    c.add_argument("--studies", default=None, help="comma-separated subset of studies")
    c.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.add_argument("--seeds", type=int, default=8, help="resection seeds per tissue, strategy")
    c.add_argument(
        "--quick", action="store_true", help="a first look in about a minute (fewer runs)"
    )
    c.add_argument("--scheduler", default=None, help="a Dask scheduler's address (optional)")
    c.set_defaults(func=cmd_compare)

    e = sub.add_parser(
        "emulate",
        help="a firmware emulator: the simulated plant behind the "
        "wire protocol on a pty (or a port)",
    )
    plant_args(e)
    e.add_argument("--pty", action="store_true", help="open a pseudo-terminal (default)")
    e.add_argument("--port", help="serve on this serial port instead")
    e.add_argument("--link", help="also make this path a symlink to the pty (stable name)")
    e.add_argument("--baud", type=int, default=921600)
    e.add_argument("--rate", type=float, default=1000.0, help="sensor frames per second")
    e.add_argument(
        "--lockstep",
        type=float,
        default=None,
        metavar="PERIOD_S",
        help="advance one PERIOD_S per command instead of the wall clock",
    )
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--drop-rate", type=float, default=0.0, help="sent bytes dropped, 0..1")
    e.add_argument("--corrupt-rate", type=float, default=0.0, help="sent bytes flipped, 0..1")
    e.add_argument("--delay", type=float, default=0.0, help="extra frame latency, s")
    e.add_argument("--stall-at", type=float, default=float("inf"), help="device time, s")
    e.add_argument("--stall-for", type=float, default=0.0, help="s of silence")
    e.add_argument("--disconnect-at", type=float, default=float("inf"), help="device time, s")
    e.set_defaults(func=cmd_emulate)

    r = sub.add_parser("run", help="the closed loop against a plant: simulated or a device")
    plant_args(r)
    r.add_argument("--plant", choices=["sim", "serial"], default="sim")
    from traction.resection import STRATEGIES

    r.add_argument(
        "--resection",
        choices=list(STRATEGIES),
        default=None,
        help="run Algorithm 1 with this strategy (sim: the bridge tissue and a simulated "
        "surgeon; serial: you cut, and answer on the terminal)",
    )
    r.add_argument("--port", help="the device (or emulator) path for --plant serial")
    r.add_argument("--baud", type=int, default=921600)
    r.add_argument("--lockstep", action="store_true", help="the device runs in lockstep")
    r.add_argument("--watchdog-ms", type=int, default=100)
    r.add_argument("--reconnect", type=float, default=0.0, help="s of reconnection attempts")
    run_args(r)
    r.add_argument("--out", required=True)
    mpc_args(r)
    limit_args(r)
    r.add_argument(
        "--realtime",
        action="store_true",
        help="absolute deadlines, GC off, per-cycle timing report (timing.json/.csv/.png)",
    )
    r.add_argument("--clock", choices=["wall", "sim"], default="wall", help="with --realtime")
    r.add_argument("--cpu", type=int, default=-1, help="pin to this CPU (with --realtime)")
    r.add_argument("--fifo", type=int, default=0, help="SCHED_FIFO priority, where permitted")
    r.add_argument(
        "--spin-us",
        type=float,
        default=None,
        help="sleep until this long before each deadline, then spin (default: spin throughout)",
    )
    r.set_defaults(func=cmd_run)

    g = sub.add_parser(
        "codegen", help="generate and compile the MPC step as C (a shared library + manifest)"
    )
    g.add_argument("--horizon", type=int, default=None, help="prediction steps N (20)")
    g.add_argument("--period", type=float, default=None, help="loop period, s (0.01)")
    g.add_argument(
        "--prediction-dt", type=float, default=None, help="prediction interval, s (default: period)"
    )
    g.add_argument(
        "--config",
        help="a lab settings file: its [mpc], and the limits of its [plant] and [supervisor]",
    )
    g.add_argument("--cflags", default=None, help="compiler flags (default: -O3 -fPIC -shared)")
    g.add_argument("--out", required=True, help="output folder")
    g.set_defaults(func=cmd_codegen)
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if getattr(args, "command", None) == "study" and args.out is None:
        args.out = f"runs/study-{args.name}"
    out = getattr(args, "out", None)
    if out is not None and Path(out).exists() and not Path(out).is_dir():
        ap.error(f"--out {out}: exists and is not a folder")
    if getattr(args, "workers", None) is not None and args.workers < 1:
        ap.error(f"--workers {args.workers}: must be at least 1")
    problem = _out_problem(out) if out is not None else None
    seed = getattr(args, "seed", None)
    if (
        problem is None
        and args.command in ("simulate", "run")
        and seed is not None
        and not 0 <= seed < 2**32
    ):
        problem = f"--seed {seed}: must be an integer from 0 to {2**32 - 1}"
    if problem is not None:
        print(f"traction: error: {problem}", file=sys.stderr)
        return 2
    from traction.loop import Terminated
    from traction.mpc.codegen import CodegenError

    try:
        return args.func(args)
    except (SettingsError, ValueError, CodegenError) as exc:
        print(f"traction: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the file system: a folder that cannot be made or written
        print(f"traction: error: {exc}", file=sys.stderr)
        return 1
    except Terminated:  # SIGTERM outside the run itself
        print("traction: terminated (SIGTERM)", file=sys.stderr)
        return 143


def _out_problem(out: str) -> str | None:
    """Why ``--out`` cannot be written, found before any run (None: it can, it seems)."""
    import os

    path = Path(out).absolute()
    probe = path
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent  # the nearest existing folder: the one a mkdir writes in
    if not probe.is_dir():
        return f"--out {out}: {probe} is not a folder"
    if not os.access(probe, os.W_OK | os.X_OK):
        return f"--out {out}: cannot write in {probe} (permission denied)"
    return None
