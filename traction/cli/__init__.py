"""Command line: ``traction compare|study|simulate|run|model|codegen|emulate``.

``main`` checks what can be checked before any work (the output folder, the seed), runs the
command, and turns every expected failure into one ``traction: error:`` line and an exit code
(2 bad input, 1 a failure during the run, 130 Ctrl-C, 143 SIGTERM).
"""

from __future__ import annotations

import sys
from pathlib import Path

from traction.cli.parser import build_parser
from traction.settings import SettingsError

__all__ = ["build_parser", "main"]


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if getattr(args, "command", None) == "study" and args.out is None:
        args.out = f"runs/study-{args.name}"
    if getattr(args, "command", None) in ("simulate", "run") and args.out is None:
        import time

        base = f"runs/{args.command}-{time.strftime('%Y%m%d-%H%M%S')}"
        args.out, n = base, 1
        while Path(args.out).exists():  # two runs in one second: neither overwrites the other
            n += 1
            args.out = f"{base}-{n}"
    out = getattr(args, "out", None)
    if out is not None and Path(out).exists() and not Path(out).is_dir():
        ap.error(f"--out {out}: exists and is not a folder")
    if getattr(args, "workers", None) is not None and args.workers < 1:
        ap.error(f"--workers {args.workers}: must be at least 1")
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
    from traction.buildcache import BuildError  # CodegenError, EngineUnavailable
    from traction.calibration import CalibrationError, ExcitationError
    from traction.loop import Terminated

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
