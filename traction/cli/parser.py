"""The ``traction`` command's arguments."""

from __future__ import annotations

import argparse

from traction._version import __version__
from traction.cli.commands import (
    cmd_codegen,
    cmd_compare,
    cmd_emulate,
    cmd_export,
    cmd_model,
    cmd_study,
)
from traction.cli.config import _DefaultPreset, _pair_arg, _profile_arg
from traction.cli.names import (
    DEFAULT_CONTROLLERS,
    ONCE_STUDIES,
    PRESETS,
    PROFILES,
    STRATEGIES,
    STUDIES,
)
from traction.cli.runs import cmd_run, cmd_simulate
from traction.contracts import FG_MAX_N, FP_MAX_N, PERIOD_S
from traction.extras import install_hint


class _Parser(argparse.ArgumentParser):
    """An argument error is one line, ``traction: error: ...``, naming where the usage is
    (argparse's default prints the whole usage block first); exit 2 as argparse does."""

    def error(self, message: str):  # noqa: D401 (argparse's name)
        fail(f"{message} (see `{self.prog} --help`)")


def fail(message: str):
    """A bad argument: one line, ``traction: error: ...``, and exit 2 (argparse's code)."""
    import sys

    print(f"traction: error: {message}", file=sys.stderr)
    raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog="traction",
        description="Grasping- and pulling-force control of force-sensing surgical forceps.",
    )
    ap.add_argument("--version", action="version", version=f"traction {__version__}")
    ap.add_argument(
        "--engine",
        choices=["auto", "compiled", "python"],
        default=None,
        help="the compiled parts (the plant's step, the generated MPC, the supervisor) or "
        "their Python references: python for every reference; auto (default) or compiled: "
        "compiled where a C compiler builds them, else the reference, said once; as "
        "$TRACTION_ENGINE, which a part's own variable overrides",
    )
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
            "--Fg-max-N",
            "--Fg-max",
            dest="Fg_max_N",
            type=float,
            default=None,
            metavar="N",
            help=f"the supervisor's grasping-force limit Fg_max_N, N (default {FG_MAX_N}: "
            "tissue break)",
        )
        p.add_argument(
            "--Fp-max-N",
            "--Fp-max",
            dest="Fp_max_N",
            type=float,
            default=None,
            metavar="N",
            help=f"the supervisor's pulling-force limit Fp_max_N, N (default {FP_MAX_N}: "
            "tissue split)",
        )

    def mpc_args(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--rate",
            type=float,
            default=None,
            help=f"loop rate, Hz (default: the plant's, {1.0 / PERIOD_S:g})",
        )
        p.add_argument(
            "--solver",
            choices=["auto", "osqp", "generated"],
            default=None,
            help="the MPC's QP solver (default auto: the generated C step, built once into "
            "the cache, where a C compiler is, else osqp; generated: the `traction codegen` "
            "library in --generated)",
        )
        p.add_argument(
            "--generated",
            default=None,
            help="the codegen output folder for --solver generated (default: build/mpc if it "
            "holds one, else the build cache)",
        )
        p.add_argument("--horizon", type=int, default=None, help="MPC prediction steps")
        p.add_argument("--prediction-dt", type=float, default=None, help="MPC interval, s")

    def calibration_args(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--calibration",
            default=None,
            metavar="auto|nominal|FILE",
            help="the instrument's calibration the transmission estimator runs on: a "
            "calibration.toml (traction calibrate), auto (default: a simulated instrument "
            "calibrated on the rig, cached) or nominal (the drawings)",
        )

    def run_args(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--profile",
            default=None,
            type=_profile_arg,
            metavar="NAME|FILE.csv",
            help=f"target profile: {', '.join(sorted(PROFILES))} (default traction), or a CSV "
            "of knots t_s,Fg_N,Fp_N",
        )
        p.add_argument(
            "--controller", default=None, type=_pair_arg, help="a controller or a pair (pid)"
        )
        p.add_argument("--seed", type=int, default=None, help="the plant's seed (0)")
        calibration_args(p)
        p.add_argument("--duration", type=float, default=None, help="s (default: the profile's)")
        p.add_argument(
            "--json",
            action="store_true",
            help="print the run's summary as JSON on stdout (the other lines go to stderr)",
        )
        p.add_argument(
            "--no-figure",
            action="store_true",
            help="skip run.png (its matplotlib import and drawing take about as long as a "
            "simulated run)",
        )
        p.add_argument(
            "--console",
            default=None,
            metavar="[HOST:]PORT",
            help="serve the operator's console, a live web page with the controls, on "
            "HOST:PORT (HOST default 127.0.0.1: this machine only; PORT 0: any free port); "
            f"the run goes on the wall clock; needs the console extra: {install_hint('console')}",
        )
        p.add_argument(
            "--from",
            dest="from_run",
            default=None,
            metavar="RUN_DIR",
            help="repeat the run logged in RUN_DIR (its meta.json's settings; flags given win)",
        )

    from traction.cli.calibrate import add_parser as add_calibrate

    add_calibrate(sub, plant_args)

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
    s.add_argument(
        "--out", default=None, help="output folder (default: runs/simulate-YYYYmmdd-HHMMSS)"
    )
    mpc_args(s)
    limit_args(s)
    s.add_argument(
        "--without-supervisor",
        action="store_true",
        help="simulate with NO supervisor: no speed, travel or force limit is enforced, no "
        "fault reacted to (a banner, an event and meta.json say so; there is no such flag "
        "for a device)",
    )
    s.set_defaults(func=cmd_simulate)

    st = sub.add_parser("study", help="run one of the paper's experiments")
    st.add_argument("name", choices=[*STUDIES, *ONCE_STUDIES])
    calibration_args(st)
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
    st.add_argument(
        "--config",
        default=None,
        help="a lab settings file: its [plant] fields, [pid] [mpc] [estimator] [supervisor] "
        "[resection] under the study's own settings",
    )
    st.set_defaults(func=cmd_study)

    c = sub.add_parser("compare", help="every study for every controller, one report")
    c.add_argument("--out", default="runs/compare", help="report folder")
    calibration_args(c)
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
    c.add_argument(
        "--config",
        default=None,
        help="a lab settings file for every study (as traction study --config)",
    )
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
    r.add_argument(
        "--resection",
        choices=list(STRATEGIES),
        default=None,
        help="run Algorithm 1 with this strategy (sim: the bridge tissue and a simulated "
        "surgeon; serial: you cut, and answer on the terminal)",
    )
    r.add_argument("--port", help="the device (or emulator) path for --plant serial")
    r.add_argument("--baud", type=int, default=None, help="(default 921600)")
    r.add_argument(
        "--lockstep", action="store_true", default=None, help="the device runs in lockstep"
    )
    r.add_argument("--watchdog-ms", type=int, default=None, help="(default 100)")
    r.add_argument("--reconnect", type=float, default=None, help="s of reconnection attempts (0)")
    run_args(r)
    r.add_argument("--out", default=None, help="output folder (default: runs/run-YYYYmmdd-HHMMSS)")
    mpc_args(r)
    limit_args(r)
    r.add_argument(
        "--realtime",
        action="store_true",
        default=None,
        help="absolute deadlines, GC off, per-cycle timing report (timing.json/.csv/.png)",
    )
    r.add_argument("--clock", choices=["wall", "sim"], default=None, help="with --realtime (wall)")
    r.add_argument("--cpu", type=int, default=None, help="pin to this CPU (with --realtime)")
    r.add_argument("--fifo", type=int, default=None, help="SCHED_FIFO priority, where permitted")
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
    g.add_argument(
        "--period-s",
        "--period",
        dest="period_s",
        type=float,
        default=None,
        help=f"loop period period_s, s (default: the plant's, {PERIOD_S})",
    )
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

    x = sub.add_parser(
        "export",
        help="a run's log as Parquet, MCAP (Foxglove, PlotJuggler) or MATLAB "
        f"(the export extra: {install_hint('export')})",
    )
    x.add_argument("run_dir", metavar="RUN_DIR", help="a run folder (simulate, run, a study's)")
    x.add_argument(
        "--format",
        dest="fmt",
        required=True,
        metavar="parquet|mcap|mat",
        help="parquet (the events in a second file beside it), mcap or mat",
    )
    x.add_argument(  # dest: not "out", which main() checks as a folder
        "--out",
        dest="export_out",
        default=None,
        metavar="PATH",
        help="the file to write (default: RUN_DIR/run.parquet, run.mcap or run.mat)",
    )
    x.set_defaults(func=cmd_export)
    return ap
