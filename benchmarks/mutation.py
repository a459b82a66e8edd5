"""Mutation testing of the safety-critical modules with mutmut (issue 32).

    pip install -e '.[mutation]'
    python benchmarks/mutation.py                      # every target (about an hour on 2 cores)
    python benchmarks/mutation.py pid supervisor       # some of them
    python benchmarks/mutation.py --json docs/figures/mutation.json

Each target is a set of modules and the tests that guard them. For each, a copy of the tracked
tree goes to ``--workdir/<target>`` with a ``[tool.mutmut]`` table naming them, and ``mutmut
run`` mutates every function of those modules and runs, for each mutant, the selected tests
that cover the function (fastest first, up to the first failure). Choices (ours):

- **The tests are a target's own**, not the whole suite: a mutant that only a long study would
  catch counts as surviving. That keeps a run near an hour, and it asks each module's own tests
  to protect it.
- **Every mutation type** mutmut has is kept, messages' strings included: an event's kind and a
  frame's bytes are strings too.
- **A survivor is justified** only by a row of ``docs/mutation.md``'s table: the module, the
  function and the mutated line exactly as ``mutmut show`` prints it, with the reason the
  mutant is equivalent (it cannot change what any caller sees). Rows match by text, so they
  outlive mutmut's renumbering.

The score is killed (a test failed, or it timed out twice: a timeout runs once more) over all
mutants, survivors and mutants no selected test reaches counted against it. It prints a table
per target and every unjustified survivor with its diff; it exits 1 when a target scores under
``--target`` (90 %) or leaves an unjustified survivor.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
JUSTIFIED = ROOT / "docs" / "mutation.md"

# target -> (modules to mutate, the tests that guard them)
TARGETS: dict[str, tuple[list[str], list[str]]] = {
    "pid": (
        ["traction/pid_baseline/pid.py"],
        ["tests/pid_baseline", "tests/test_loop.py"],
    ),
    "supervisor": (
        [
            "traction/supervisor/core.py",
            "traction/supervisor/sanitize.py",
            "traction/supervisor/causes.py",
        ],
        # a folder, not its files: a new test file there retests only the survivors
        # (mutmut resets every verdict when the selection's list changes)
        ["tests/supervisor"],
    ),
    # the drift monitor's tests run 25 s simulations: a target of its own, last
    "drift": (["traction/supervisor/drift.py"], ["tests/drift"]),
    "console": (
        ["traction/console/server.py"],
        ["tests/console/test_console_cli.py", "tests/console/test_controls.py"],
    ),
    "resection": (
        ["traction/resection/machine.py"],
        ["tests/test_resection.py"],
    ),
    "protocol": (
        ["traction/plant/serial/protocol.py"],
        [
            "tests/io/test_protocol.py",
            "tests/io/test_protocol_framing.py",
            "tests/io/test_conformance.py",
            "tests/io/test_hello_limits.py",
        ],
    ),
    "estimators": (
        [
            "traction/estimation/common.py",
            "traction/estimation/paper.py",
            "traction/estimation/observer.py",
            "traction/estimation/transmission.py",
            "traction/estimation/compensated.py",
            "traction/estimation/tare.py",
            "traction/estimation/tissue_id.py",
        ],
        ["tests/estimation"],
    ),
}

KILLED = {"killed", "timeout"}
LINE = re.compile(r"^\s*(traction\.\S+): (.+)$")


def tracked_files() -> list[str]:
    out = subprocess.run(
        ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True
    ).stdout
    return [f for f in out.decode().split("\0") if f]


def prepare(workdir: Path, modules: list[str], tests: list[str]) -> None:
    """A copy of the tracked tree with the target's [tool.mutmut] table (the old run kept
    only if its sources are the same: mutmut caches results by the source's hash)."""
    workdir.mkdir(parents=True, exist_ok=True)
    for f in tracked_files():
        src, dst = ROOT / f, workdir / f
        if not src.is_file():
            continue
        dst.parent.mkdir(parents=True, exist_ok=True)
        if not dst.exists() or dst.read_bytes() != src.read_bytes():
            shutil.copy2(src, dst)
        # mutmut refreshes its mutated tree's Python sources only: the C a test builds (the
        # compiled supervisor's, the plant's) is kept there as the first run copied it
        kept = workdir / "mutants" / f
        if f.startswith("traction/") and not f.endswith(".py") and kept.parent.is_dir():
            if not kept.exists() or kept.read_bytes() != src.read_bytes():
                shutil.copy2(src, kept)
    py = (ROOT / "pyproject.toml").read_text()
    py = py.split("\n[tool.mutmut]")[0]
    table = {
        "source_paths": ["traction/"],
        "only_mutate": modules,
        "pytest_add_cli_args_test_selection": tests,
        "also_copy": ["docs/", "README.md", "benchmarks/"],  # what some tests read
        "pytest_add_cli_args": ["-p", "no:xdist", "-p", "no:cacheprovider", "-q"],
        # an endless loop is stopped at 4x its tests' time, not mutmut's 15x: the rerun
        # of each timeout (below) keeps a busy moment from counting as a kill
        "timeout_multiplier": 4.0,
    }
    lines = ["", "[tool.mutmut]"] + [f"{k} = {json.dumps(v)}" for k, v in table.items()]
    (workdir / "pyproject.toml").write_text(py.rstrip() + "\n" + "\n".join(lines) + "\n")


def run_mutmut(workdir: Path, name: str, children: int, log) -> None:
    """``mutmut run``, its spinner reduced to a progress line every 30 s."""
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "mutmut", "run", "--max-children", str(children)],
        cwd=workdir, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env,
    )  # fmt: skip
    last, shown, buf = time.monotonic(), "", b""
    assert proc.stdout is not None
    while True:
        chunk = proc.stdout.read1(4096)
        if not chunk:
            break
        log.write(chunk)
        buf = (buf + chunk)[-400:]
        m = re.findall(rb"(\d+/\d+)\s+\S+ (\d+) \S+ (\d+)\s+\S+ (\d+)\s+\S+ (\d+)\s+\S+ (\d+)", buf)
        if m and time.monotonic() - last > 30:
            done, k, _, _, _, s = m[-1]
            shown = f"  {name}: {done.decode()} mutants, {k.decode()} killed, {s.decode()} survived"
            print(shown, flush=True)
            last = time.monotonic()
    if proc.wait() != 0:
        raise SystemExit(f"mutmut run failed in {workdir} (see {log.name})")


def results(workdir: Path) -> dict[str, str]:
    out = subprocess.run(
        [sys.executable, "-m", "mutmut", "results", "--all", "true"],
        cwd=workdir, capture_output=True, text=True, check=True,
    ).stdout  # fmt: skip
    return {m.group(1): m.group(2).strip() for m in map(LINE.match, out.splitlines()) if m}


def show(workdir: Path, mutant: str) -> tuple[str, str, str]:
    """(module path, function, the mutated line) of one mutant."""
    for _ in range(3):  # (mutmut show can fail while its cache is written)
        shown = subprocess.run(
            [sys.executable, "-m", "mutmut", "show", mutant],
            cwd=workdir, capture_output=True, text=True, check=False,
        )  # fmt: skip
        if shown.returncode == 0:
            break
        time.sleep(1.0)
    diff = shown.stdout if shown.returncode == 0 else ""
    plus = [
        ln[1:].strip()
        for ln in diff.splitlines()
        if ln.startswith("+") and not ln.startswith("+++")
    ]
    # mutmut names a method's mutant a.b.xǁClassǁmethod__mutmut_3, a function's a.b.x_f__mutmut_3
    module, _, func = mutant.rpartition("__mutmut_")[0].partition(".x")
    func = func.replace("ǁ", ".").strip(".") if func.startswith("ǁ") else func[1:]
    path = module.replace(".", "/") + ".py"
    return path, func, " / ".join(plus)


def justified() -> dict[tuple[str, str, str], str]:
    """docs/mutation.md's table: | module | function | mutated line | why |."""
    rows: dict[tuple[str, str, str], str] = {}
    if not JUSTIFIED.exists():
        return rows
    for line in JUSTIFIED.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
        if len(cells) != 4 or not cells[0].startswith("`traction/"):
            continue
        key = tuple(c.strip("`").replace("\\|", "|") for c in cells[:3])
        rows[key] = cells[3]  # type: ignore[index]
    return rows


def recheck(args) -> int:
    if not (args.json and args.json.exists()):
        print("--recheck needs --json naming an existing record", file=sys.stderr)
        return 2
    record = json.loads(args.json.read_text())
    why = justified()
    for t in record["targets"].values():
        for s in t["survivors"]:
            s["why"] = why.get((s["module"], s["function"], s["line"]))
        t["justified"] = sum(bool(s["why"]) for s in t["survivors"])
    record["total"]["justified"] = sum(t["justified"] for t in record["targets"].values())
    args.json.write_text(json.dumps(record, indent=1) + "\n")
    left = [s for t in record["targets"].values() for s in t["survivors"] if not s["why"]]
    for s in left:
        print(f"unjustified: {s['mutant']} ({s['status']}): {s['function']}: {s['line']}")
    print(f"{record['total']['justified']} survivors justified, {len(left)} not")
    return 1 if left else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("targets", nargs="*", metavar="TARGET",
                    help=f"some of {', '.join(TARGETS)} (default: all)")  # fmt: skip
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/traction-mutation"))
    ap.add_argument("--children", type=int, default=os.cpu_count() or 2)
    ap.add_argument("--target", type=float, default=0.90, help="the score to reach (0.90)")
    ap.add_argument("--json", type=Path, help="write the record here")
    ap.add_argument("--recheck", action="store_true",
                    help="match the --json record's survivors against docs/mutation.md again, "
                         "without running mutmut")  # fmt: skip
    args = ap.parse_args(argv)
    if args.recheck:
        return recheck(args)
    try:
        import mutmut  # noqa: F401
    except ImportError:
        print("mutmut is not installed: pip install -e '.[mutation]'", file=sys.stderr)
        return 2
    names = args.targets or list(TARGETS)
    unknown = [n for n in names if n not in TARGETS]
    if unknown:
        ap.error(f"unknown target {unknown[0]!r}: choose from {', '.join(TARGETS)}")
    why = justified()
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
    ).stdout.strip()
    record: dict = {"command": "python benchmarks/mutation.py --json docs/figures/mutation.json",
                    "targets": {}}  # fmt: skip
    if args.json and args.json.exists() and args.targets:  # a subset updates its targets only
        record = json.loads(args.json.read_text())
    print(f"{'target':<12}{'mutants':>8}{'killed':>8}{'survived':>9}{'justified':>10}{'score':>8}")
    bad = 0
    for name in names:
        modules, tests = TARGETS[name]
        work = args.workdir / name
        prepare(work, modules, tests)
        t0 = time.monotonic()
        with open(work / "mutmut-run.log", "wb") as log:
            run_mutmut(work, name, args.children, log)
        status = results(work)
        again = [m for m, s in status.items() if s == "timeout"]
        if again:  # a busy moment's pause is no kill: a timeout runs once more
            with open(work / "mutmut-again.log", "wb") as again_log:
                subprocess.run(
                    [sys.executable, "-m", "mutmut", "run", "--max-children", str(args.children),
                     *again],
                    cwd=work, stdout=again_log, stderr=subprocess.STDOUT, check=False,
                )  # fmt: skip
            status = results(work)
        killed = sum(s in KILLED for s in status.values())
        survivors = []
        for mutant, s in sorted(status.items()):
            if s in KILLED:
                continue
            path, func, line = show(work, mutant)
            survivors.append({"mutant": mutant, "status": s, "module": path, "function": func,
                              "line": line, "why": why.get((path, func, line))})  # fmt: skip
        ok = [s for s in survivors if s["why"]]
        total = len(status)
        score = killed / total if total else 1.0
        record["targets"][name] = {
            "modules": modules, "tests": tests, "mutants": total, "killed": killed,
            "survived": len(survivors), "justified": len(ok), "score": round(score, 4),
            "minutes": round((time.monotonic() - t0) / 60, 1), "survivors": survivors,
            "commit": commit, "date": datetime.date.today().isoformat(),
        }  # fmt: skip
        flag = "" if score >= args.target and len(ok) == len(survivors) else "  <-"
        bad += bool(flag)
        print(f"{name:<12}{total:>8}{killed:>8}{len(survivors):>9}{len(ok):>10}{score:>8.1%}{flag}",
              flush=True)  # fmt: skip
        if args.json:  # each target as it ends: a long run stopped keeps what it measured
            _write(args.json, record)
    _write(args.json or Path(os.devnull), record)
    tot = record["total"]
    score = tot["score"]
    print(
        f"{'all':<12}{tot['mutants']:>8}{tot['killed']:>8}{tot['survived']:>9}{tot['justified']:>10}{score:>8.1%}"
    )
    for name in names:
        for s in record["targets"][name]["survivors"]:
            if not s["why"]:
                print(f"unjustified: {s['mutant']} ({s['status']}): {s['function']}: {s['line']}")
    return 1 if bad else 0


def _write(path: Path, record: dict) -> None:
    """The record, with its totals over every target in it."""
    counts = ("mutants", "killed", "survived", "justified")
    tot = {k: sum(t[k] for t in record["targets"].values()) for k in counts}
    tot["score"] = round(tot["killed"] / tot["mutants"], 4) if tot["mutants"] else 1.0
    record["total"] = tot
    path.write_text(json.dumps(record, indent=1) + "\n")


if __name__ == "__main__":
    sys.exit(main())
