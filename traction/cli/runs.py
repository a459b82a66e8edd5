"""``traction simulate`` and ``traction run``: one assembled run, streamed, plotted, summarized."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from traction.cli.config import _check_duration, _realtime, _serial, _source, _spec
from traction.cli.summary import run_summary
from traction.settings import SettingsError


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
    (traction.run), stream the log to ``--out``, plot it, report; a failure keeps the partial
    log (exit 1), Ctrl-C too (exit 130), SIGTERM too (exit 143); each way the plant is closed
    (a device gets its STOP)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return _run_and_report_inner(args, spec, plant)
    from traction.run.loop import sigterm_handler

    previous = signal.signal(signal.SIGTERM, sigterm_handler)
    try:
        return _run_and_report_inner(args, spec, plant)
    finally:
        signal.signal(signal.SIGTERM, previous)


def _run_and_report_inner(args, spec, plant) -> int:
    from traction.run import assemble
    from traction.run.loop import LoopError, Terminated

    address = getattr(args, "console", None)
    controls = None
    if address is not None:
        from traction.console.server import parse_address
        from traction.operator.controls import Controls
        from traction.resection import TerminalOperator

        try:
            address = parse_address(address)
        except ValueError:
            plant.close()
            raise
        controls = Controls()
        if sys.stdin.isatty():  # the lab PC's keyboard too: p, r, a, Enter, y/n
            controls.sources.append(TerminalOperator())
    try:
        rig = assemble(spec, plant=plant, controls=controls)
    except SettingsError as exc:  # found where the parts meet: name where the settings came from
        plant.close()  # a device gets its STOP before the error is reported
        raise SettingsError(f"{_source(args)}: {exc}") from None
    except BaseException:
        plant.close()
        raise
    for note in rig.notes:
        print(f"note: {note}", file=sys.stderr)
    settings = rig.settings
    overrides = dict(spec.mpc)
    what = f"resection ({spec.resection})" if spec.resection else _ref_name(spec.reference)
    out = Path(args.out)

    from traction.operator.terminal import StatusLine

    line = StatusLine.of(sys.stderr)
    machine = getattr(rig.controller, "machine", None) or (
        rig.controller if spec.resection else None
    )

    def progress(frac: float) -> None:
        if not line.tty:
            return
        done = "" if frac != frac else f"{100 * frac:5.1f} %"  # NaN: until the procedure ends
        state = ""
        if machine is not None:
            state = f"{machine.state}, {machine.cuts} cuts"
        phase = getattr(rig.controller, "phase", "run")
        bits = [b for b in (done, state, "" if phase == "run" else phase) if b]
        text = f"  running {what}: " + ", ".join(bits)
        if text != line.text:  # redrawn when it changes: what the operator types survives
            line.status(text)

    meta = {"profile": what, "command": sys.argv}
    pacer = None
    rt = None  # the real-time runner is `run`'s (simulate: the plant's own clock)
    serial = getattr(plant, "paced", None) is not None
    if args.command == "run":
        rt = _realtime(args, settings.period_s, serial)
    if rt is None and controls is not None:  # a live page: the wall clock (sleep, then spin
        from traction.run.realtime import RealtimeSettings  # the last 2 ms: a core not burnt)

        rt = RealtimeSettings(rate_hz=1.0 / settings.period_s, spin_s=0.002)
    if rt is not None:
        from traction.run.realtime import Pacer

        pacer = Pacer(rt)
        meta["realtime"] = dataclasses.asdict(pacer.s)
    console, taps = None, []
    if controls is not None:
        from traction.console.session import ConsoleError, open_console

        try:
            console = open_console(rig, *address, pacer=pacer)
        except ConsoleError as exc:
            plant.close()
            print(f"traction: error: {exc}", file=sys.stderr)
            return 2
        taps.append(console.feed)
        line.say(
            f"console: {console.url}?token={console.token}  (the token gives control; "
            f"without it the page views only)"
        )
        from traction.console.server import every_interface

        if every_interface(console.host):
            line.say("  (listening on every interface: open it with this machine's address)")
        meta["console"] = {"url": console.url}
    try:
        with plant:
            log = rig.run(out_dir=out, progress=progress, pacer=pacer, meta=meta, taps=taps)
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
    finally:
        line.end()
        if console is not None:
            console.stop()
    try:
        log.write_parquet(out)
        figure = not getattr(args, "no_figure", False)
        if figure:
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
    text = sys.stderr if getattr(args, "json", False) else sys.stdout  # --json: stdout is JSON
    print(
        f"wrote {out / 'run.csv'} ({len(log)} rows), {out / 'events.csv'} "
        f"({len(log.events)} events), {out / 'meta.json'}"
        + (f", {out / 'run.png'}" if figure else ""),
        file=text,
    )
    for e in events[:10]:
        print(f"  event t={e.time_s:7.3f} s  {e.kind}: {e.message}", file=text)
    if len(events) > 10:
        print(f"  ... {len(events) - 10} more in events.csv", file=text)
    try:
        summary, lines = run_summary(log, out)
    except OSError as exc:
        print(f"traction: error: writing {out / 'summary.json'} failed: {exc}", file=sys.stderr)
        return 1
    print("\n".join(lines), file=text)
    if getattr(args, "json", False):
        print(json.dumps(summary, indent=2))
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
    from traction.run import open_plant

    spec = _spec(args)
    _check_duration(args, spec.plant_settings(), spec.duration_s)
    if spec.supervisor.get("enabled") is False:
        print(
            "traction: WARNING: simulating WITHOUT the supervisor (--without-supervisor): no "
            "speed, travel or force limit is enforced and no fault is reacted to",
            file=sys.stderr,
        )
    elif weak := _weakened(spec):
        print(f"traction: WARNING: the supervisor is WEAKENED: {'; '.join(weak)}", file=sys.stderr)
    return _run_and_report(args, spec, open_plant(spec))


def _weakened(spec) -> list[str]:
    from traction.settings import override
    from traction.supervisor import SupervisorSettings

    return override(SupervisorSettings(), spec.supervisor, "supervisor").weakened()


def open_serial(args: argparse.Namespace, period_s: float):
    """The device (or emulator) the flags and the file's [serial] name, opened; a ValueError
    without a port, the link's ``SerialLinkError`` if it cannot be opened."""
    from traction.plant.serial.plant import SerialPlant

    link = _serial(args)
    if not link["port"]:
        raise ValueError(
            "--plant serial needs --port PATH (the device or emulator path) or [serial] port"
        )
    return SerialPlant(
        link["port"],
        period_s=period_s,
        baudrate=link["baud"],
        watchdog_ms=link["watchdog_ms"],
        lockstep=link["lockstep"],
        reconnect_s=link["reconnect_s"],
    )


def cmd_run(args: argparse.Namespace) -> int:
    from traction.plant.serial.plant import SerialLinkError
    from traction.run import open_plant

    spec = _spec(args)  # every setting checked before the port opens
    settings = spec.plant_settings()
    _check_duration(args, settings, spec.duration_s)
    _realtime(args, settings.period_s, False)
    if args.plant == "sim":  # a resection: the bridge tissue, cut by the simulated operator
        return _run_and_report(args, spec, open_plant(spec))
    try:
        plant = open_serial(args, settings.period_s)
    except SerialLinkError as exc:
        print(f"traction: error: {exc}", file=sys.stderr)
        return 2
    # the device's HELLO sets the limits (capped by the configured) and the spring: rig.assemble
    return _run_and_report(args, spec, plant)
