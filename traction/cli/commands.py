"""``traction model``, ``study``, ``compare``, ``codegen``, ``emulate`` and ``export``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from traction.cli.config import _plant_settings
from traction.extras import install_hint
from traction.settings import override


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


def _executor(args: argparse.Namespace):
    """A Dask cluster's executor for ``--scheduler ADDRESS`` (the optional extra), else None."""
    if not getattr(args, "scheduler", None):
        return None
    try:
        from dask.distributed import Client
    except ImportError as exc:
        raise ValueError(f"--scheduler needs dask.distributed: {install_hint('dask')}") from exc
    try:
        client = Client(args.scheduler, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise ValueError(f"--scheduler {args.scheduler}: cannot reach it ({exc})") from exc
    return client.get_executor()


def _lab(args: argparse.Namespace) -> dict:
    """``--config``: a lab file's tables for every run of the studies (checked now)."""
    tables: dict = {}
    if getattr(args, "config", None):
        import traction.lab as lab

        tables = lab.for_studies(args.config, note=lambda m: print(f"note: {m}", file=sys.stderr))
    if getattr(args, "calibration", None):  # the flag wins over the file's [calibration]
        from traction.cli.config import calibration_arg

        tables = {**tables, "calibration": {"file": calibration_arg(args.calibration)}}
    return {"lab": tables} if tables else {}


def _cmd_study(args: argparse.Namespace) -> int:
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
        **_lab(args),
    )
    print("\n".join(study.lines(args.controller, summary, out)))
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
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
        **_lab(args),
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
        from traction.registry import mpc_overrides
        from traction.run import limits

        tables = lab.load(args.config)
        plant = lab.plant_settings(tables)
        lim = limits(plant, tables.get("supervisor", {}))
        given = dict(tables.get("mpc", {}))
        if args.period_s is not None:
            given["period_s"] = args.period_s
        data = mpc_overrides(plant.period_s, lim, given, "[mpc] or --period-s")
    for key, value in (
        ("horizon", args.horizon),
        ("period_s", args.period_s),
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
        f"--generated {out}"
        + (f" --config {args.config}" if args.config else "")
        + " --out runs/sim"
    )
    return 0


def cmd_emulate(args: argparse.Namespace) -> int:
    from traction.plant.emulator import EmulatorFaults, ServeSettings, check_rates, serve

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


def cmd_export(args: argparse.Namespace) -> int:
    import warnings

    from traction.runlog.export import (
        EVENTS_TOPIC,
        RUN_TOPIC,
        default_out,
        events_path,
        export,
        read_run,
    )

    out = default_out(args.run_dir, args.fmt)  # checks the format before the run is read
    with warnings.catch_warnings(record=True) as caught:  # rows the loader skipped: a note
        warnings.simplefilter("always")
        log = read_run(args.run_dir)
    for w in caught:
        print(f"note: {w.message}", file=sys.stderr)
    if log.truncated:
        print(f"note: {args.run_dir}: {log.truncation}", file=sys.stderr)
    out = export(log, args.fmt, args.export_out or out)
    rows, events = len(log), len(log.events)
    if args.fmt == "parquet":
        print(f"wrote {out} ({rows} rows; the meta in its schema metadata)")
        print(f"wrote {events_path(out)} ({events} events)")
    elif args.fmt == "mcap":
        print(f"wrote {out} ({rows} rows on {RUN_TOPIC}, {events} events on {EVENTS_TOPIC})")
    else:
        print(f"wrote {out} ({rows} rows, a variable per column; {events} events; meta)")
    if "t_unix_ns" not in log.columns:
        print(
            f"note: {args.run_dir} has no t_unix_ns (an older log): its wall-clock times are "
            "derived from meta created_utc + t_s (export_info says so)",
            file=sys.stderr,
        )
    return 0


def _stoppable(command, args: argparse.Namespace) -> int:
    """A study or compare that Ctrl-C (exit 130) or SIGTERM (exit 143) stops cleanly: the
    workers stopped, the partial summary and report written, marked incomplete, one line."""
    import signal

    from traction.run.loop import Terminated, sigterm_handler
    from traction.studies.base import Interrupted

    previous = signal.signal(signal.SIGTERM, sigterm_handler)
    try:
        return command(args)
    except Interrupted as stop:
        print(
            f"traction: stopped by {stop.signal} after {stop.done} of {len(stop.results)} runs; "
            f"the partial summary, marked incomplete, is in {args.out}",
            file=sys.stderr,
        )
        return 143 if stop.signal == "SIGTERM" else 130
    except Terminated:
        print("traction: stopped by SIGTERM", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print("traction: stopped by SIGINT", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)


def cmd_study(args: argparse.Namespace) -> int:
    return _stoppable(_cmd_study, args)


def cmd_compare(args: argparse.Namespace) -> int:
    return _stoppable(_cmd_compare, args)
