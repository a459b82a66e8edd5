"""The C parts build where a C compiler is, and a part that cannot build says so.

Issue 32: a ``#error`` in ``plant_step.c`` left the suite green (its tests skipped on any build
failure) and the product ran its Python plant without a word. Now a test skips only where no
compiler is; a build that fails with a compiler fails here, with the compiler's message; and a
run whose part fell back from C to Python has an ``engine_fallback`` event and a line on
stderr.
"""

from __future__ import annotations

import csv
import os
import shutil
import subprocess
import sys

import pytest

from traction import buildcache
from traction.mpc import MPCSettings
from traction.plant.sim import compiled as sim_compiled
from traction.supervisor import compiled as sup_compiled

CC = os.environ.get("CC", "cc").split()[0]
needs_cc = pytest.mark.skipif(shutil.which(CC) is None, reason=f"no C compiler ({CC!r})")


@needs_cc
@pytest.mark.parametrize("part", [sim_compiled, sup_compiled], ids=["plant", "supervisor"])
def test_each_compiled_part_builds_where_a_compiler_is(part):
    try:
        lib = part.library()
    except buildcache.BuildError as exc:  # the compiler's own message, in the failure
        pytest.fail(f"{part.__name__} did not build with {CC!r}: {exc}")
    assert lib is not None


@needs_cc
def test_the_generated_mpc_builds_where_a_compiler_is():
    from traction.mpc.cache import cached
    from traction.mpc.codegen import CodegenError

    try:
        folder = cached(MPCSettings())
    except CodegenError as exc:
        pytest.fail(f"the generated MPC did not build with {CC!r}: {exc}")
    assert folder.is_dir()


@pytest.mark.parametrize("controller", ["mpc", "mpc-adaptive"])
def test_a_part_that_falls_back_to_python_is_an_event_and_a_line_on_stderr(tmp_path, controller):
    """No compiler and an empty cache: the plant, the supervisor and the MPC run their
    Python forms (``auto``), each said on stderr and as an event of the run, in one line
    (the adaptive MPC's was no event; the compiler's message split the event's row)."""
    env = {
        **os.environ,
        "CC": "no-such-cc",
        "TRACTION_CACHE": str(tmp_path / "cache"),
        "TRACTION_MPC_SOLVER": "auto",
    }
    env.pop("TRACTION_ENGINE", None)
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "traction", "simulate", "--controller", controller]
        + ["--duration", "0.2", "--out", str(out), "--no-figure"],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    with open(out / "events.csv", newline="") as f:
        said = [r["message"] for r in csv.DictReader(f) if r["kind"] == "engine_fallback"]
    for part in ("the simulated plant", "the supervisor", "the MPC"):
        (line,) = [m for m in said if m.startswith(part)]
        assert "no-such-cc" in line and "\n" not in line
        assert line in " ".join(proc.stderr.split())  # the same words said on stderr
