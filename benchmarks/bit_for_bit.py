"""Recorded runs, the same bit for bit before and after a change that should not change
behaviour (issue 28's renovation): record a set of runs on the simulated plant at one commit,
record them again at another, compare.

    python benchmarks/bit_for_bit.py record runs/b4b-before     # at the old commit
    python benchmarks/bit_for_bit.py record runs/b4b-after      # at the new one
    python benchmarks/bit_for_bit.py compare runs/b4b-before runs/b4b-after

The runs: the PID and the MPC (OSQP and the generated step) on the traction profile, the
bench with every departure, the resection on chicken and beef, and fault-campaign scenarios
(simulated). Compared: every column of every run's ``run.csv`` (as text: a float written
with ``repr``, so equal text is equal bits) but the wall clock's (``compute_s``,
``t_unix_ns``, and the row's ``crc32`` over them), and every event but its wall-clock
fields; and every study's ``summary.json`` byte for byte. Not a test: about 20 s.
"""

from __future__ import annotations

import argparse
import csv
import gzip
import os
import sys
from pathlib import Path

#: columns that measure the wall clock, not the behaviour (and the row's checksum, over them too)
WALL = ("compute_s", "t_unix_ns", "crc32")


# the traction of the folder this script is in (a second clone's, for the "before" side),
# not whichever one is installed
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def runs():
    """(name, RigSpec or a callable writing a run folder) of every recorded run."""
    from traction.run import RigSpec

    out = [
        ("pid", RigSpec(plant="bench", controller="pid", seed=1)),
        ("mpc-osqp", RigSpec(plant="bench", controller="mpc", seed=1, mpc={"solver": "osqp"})),
        ("mpc-generated", RigSpec(plant="bench", controller="mpc", seed=1)),
        ("pid-transmission", RigSpec(plant="bench", controller="pid+transmission", seed=2)),
        ("resection-chicken-mpc", RigSpec("chicken", "mpc", resection="mpc", seed=3)),
        ("resection-beef-pid", RigSpec("beef", "pid-decoupled", resection="pid-decoupled", seed=4)),
    ]
    return out


SCENARIOS = ("tissue_slip", "controller_exception", "gauge_stuck", "camera_loss_100pct")


def record(folder: Path) -> None:
    import subprocess

    import traction
    from traction.run import assemble
    from traction.studies import run_study

    folder.mkdir(parents=True, exist_ok=True)
    commit = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    (folder / "recorded_by.txt").write_text(f"traction {traction.__file__}\ncommit {commit}\n")
    print(f"recording traction from {traction.__file__} (commit {commit[:7]})", file=sys.stderr)
    for name, spec in runs():
        rig = assemble(spec)
        with rig.plant:
            rig.run(out_dir=folder / name)
        print(f"recorded {name}", file=sys.stderr)
    for ctrl in ("pid", "mpc"):
        run_study(
            "faults",
            ctrl,
            folder / f"faults-{ctrl}",
            workers=1,
            progress=False,
            short=True,
            scenarios=list(SCENARIOS),
        )
        print(f"recorded faults-{ctrl}", file=sys.stderr)


def _rows(path: Path) -> list[dict[str, str]] | None:
    """A CSV's rows (``run.csv`` or a study's ``run.csv.gz``); None if it is not there."""
    for p in (path, path.with_name(path.name + ".gz")):
        if p.exists():
            opener = gzip.open if p.suffix == ".gz" else open
            with opener(p, "rt", newline="") as f:
                return list(csv.DictReader(ln for ln in f if not ln.startswith("#")))
    return None


def compare(a: Path, b: Path) -> int:
    for d in (a, b):
        made = d / "recorded_by.txt"
        print(f"{d}: " + (made.read_text().replace("\n", "; ") if made.exists() else "(no record)"))
    logs = sorted({p.parent.relative_to(a) for p in a.rglob("run.csv*")})
    if not logs:
        print(f"no run.csv under {a}", file=sys.stderr)
        return 2
    bad = 0
    for rel in logs:
        ra, rb = _rows(a / rel / "run.csv"), _rows(b / rel / "run.csv")
        if rb is None:
            print(f"{rel}: missing in {b}")
            bad += 1
            continue
        cols = [c for c in ra[0] if c not in WALL] if ra else []
        diff = [
            (i, c)
            for i, (x, y) in enumerate(zip(ra, rb, strict=False))
            for c in cols
            if x[c] != y.get(c)
        ]
        ev_a, ev_b = (_rows(d / rel / "events.csv") or [] for d in (a, b))
        key = ("t_s", "source", "kind", "message")
        ev = [
            i
            for i, (x, y) in enumerate(zip(ev_a, ev_b, strict=False))
            if [x[k] for k in key] != [y[k] for k in key]
        ]
        if len(ra) != len(rb) or diff or len(ev_a) != len(ev_b) or ev:
            bad += 1
            first = diff[0] if diff else None
            print(
                f"{rel}: DIFFERS (rows {len(ra)} vs {len(rb)}, first differing cell {first}, "
                f"events {len(ev_a)} vs {len(ev_b)})"
            )
        else:
            print(f"{rel}: same ({len(ra)} rows x {len(cols)} columns, {len(ev_a)} events)")
    print(f"{len(logs) - bad} of {len(logs)} runs the same bit for bit")
    summaries = sorted(p.relative_to(a) for p in a.rglob("summary.json"))
    worse = 0
    for rel in summaries:  # a study's summary.json: byte for byte (issue 28's typed results)
        same = (b / rel).exists() and (a / rel).read_bytes() == (b / rel).read_bytes()
        worse += not same
        print(f"{rel}: {'same bytes' if same else 'DIFFERS'}")
    if summaries:
        print(f"{len(summaries) - worse} of {len(summaries)} summary.json the same byte for byte")
    return 1 if bad or worse else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record")
    r.add_argument("folder", type=Path)
    c = sub.add_parser("compare")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    args = ap.parse_args(argv)
    if args.cmd == "record":
        record(args.folder)
        return 0
    return compare(args.a, args.b)


if __name__ == "__main__":
    os.environ.setdefault("TRACTION_MPC_SOLVER", "auto")
    sys.exit(main())
