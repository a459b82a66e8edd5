"""Command line: ``traction compare|study|simulate|run|model|codegen|emulate``.

``main`` checks what can be checked before any work (the output folder, the seed), runs the
command, and turns every expected failure into one ``traction: error:`` line and an exit code
(2 bad input, 1 a failure during the run, 130 Ctrl-C, 143 SIGTERM).
"""

from __future__ import annotations

import sys
from pathlib import Path

from traction.cli.parser import build_parser, fail
from traction.settings import SettingsError
from traction.signals import Terminated, sigterm_handler

__all__ = ["build_parser", "main"]


def main(argv: list[str] | None = None) -> int:
    import signal
    import threading

    # SIGTERM is one line and 143 from here on, not only once a run or a study has begun (a
    # review's SIGTERM half a second in ended a study with -15 and nothing said); only the
    # interpreter's own start-up comes before this
    here = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, sigterm_handler) if here else None
    try:
        return _engine_main(argv)
    except KeyboardInterrupt as exc:  # before the command's own handling (the parser's imports)
        if isinstance(exc, Terminated):
            print("traction: terminated (SIGTERM)", file=sys.stderr)
            return 143
        print("traction: interrupted (Ctrl-C)", file=sys.stderr)
        return 130
    finally:
        if here:
            signal.signal(signal.SIGTERM, previous)


def _engine_main(argv: list[str] | None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.engine is None:
        return _main(args)
    import os

    from traction.buildcache import ENGINE_VAR

    before = os.environ.get(ENGINE_VAR)
    os.environ[ENGINE_VAR] = args.engine  # the one engine setting, for the command's workers too
    try:
        return _main(args)
    finally:  # main() called in a process that goes on (a notebook, a test) leaves it as it was
        if before is None:
            os.environ.pop(ENGINE_VAR, None)
        else:
            os.environ[ENGINE_VAR] = before


def _main(args) -> int:
    if getattr(args, "command", None) == "study" and args.out is None:
        args.out = f"runs/study-{args.name}"
    out = getattr(args, "out", None)
    if out is not None and not str(out).strip():
        fail("--out: an empty name (give a folder)")
    if out is not None and Path(out).exists() and not Path(out).is_dir():
        fail(f"--out {out}: exists and is not a folder")
    if getattr(args, "workers", None) is not None and args.workers < 1:
        fail(f"--workers {args.workers}: must be at least 1")
    problem = _out_problem(out) if out is not None else None
    seed = getattr(args, "seed", None)
    if (
        problem is None
        and args.command in ("simulate", "run", "calibrate")
        and seed is not None
        and not 0 <= seed < 2**32
    ):
        problem = f"--seed {seed}: must be an integer from 0 to {2**32 - 1}"
    if problem is not None:
        print(f"traction: error: {problem}", file=sys.stderr)
        return 2
    made = None  # the default run folder, claimed now that the arguments are good
    if args.command in ("simulate", "run") and out is None:
        made = args.out = _new_run_folder(args.command)
    rc = 1
    try:
        rc = _run(args)
        return rc
    finally:
        if made is not None and rc != 0 and not any(Path(made).iterdir()):
            Path(made).rmdir()  # a run that failed before writing leaves no empty folder


def _run(args) -> int:
    """The command, with every expected failure one line and its exit code."""
    from traction.buildcache import BuildError  # CodegenError, EngineUnavailable
    from traction.calibration import CalibrationError, ExcitationError

    try:
        return args.func(args)
    except (SettingsError, ValueError, BuildError) as exc:
        print(f"traction: error: {exc}", file=sys.stderr)
        return 2
    except (CalibrationError, ExcitationError) as exc:  # messages start "calibration: "
        print(f"traction: error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:  # the file system: a folder that cannot be made or written
        print(f"traction: error: {exc}", file=sys.stderr)
        return 1
    # (SIGTERM and Ctrl-C outside the run itself: main()'s handler, one line each)


def _new_run_folder(command: str) -> str:
    """``runs/<command>-<time>``, made here, so that runs started in the same second (in
    parallel too) each get a folder of their own (``-2``, ``-3``, ...)."""
    import time

    base = Path("runs") / f"{command}-{time.strftime('%Y%m%d-%H%M%S')}"
    for n in range(1, 1000):
        path = base if n == 1 else base.with_name(f"{base.name}-{n}")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.mkdir()  # atomic: the first to make it owns it
        except FileExistsError:
            continue
        except OSError as exc:
            fail(f"--out (default {path}): cannot make it: {exc.strerror or exc}")
        return str(path)
    fail(f"--out: {base}-999 and every name before it exist (give --out)")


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
