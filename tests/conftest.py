"""The suite's shared settings.

``MPCSettings.solver = "auto"`` (the default) builds the generated C step for each set of
compile-time settings, about 2 s each; the suite varies them in some 45 ways, so it keeps
"auto" on osqp (the tests written against its answers, counts and faults). The generated
step has tests of its own (``tests/mpc/test_codegen.py``, and the ones that clear this).
"""

import os

os.environ["TRACTION_MPC_SOLVER"] = "osqp"


import pytest  # noqa: E402


@pytest.fixture
def generated_mpc(monkeypatch):
    """The MPC on its generated step (``solver = "auto"``), for a test of what runs around the
    MPC (the supervisor, the rig, a campaign) rather than of the solver: a third of OSQP's
    cost. The generated step is held to OSQP's answers by ``tests/mpc/test_codegen.py``."""
    monkeypatch.setenv("TRACTION_MPC_SOLVER", "auto")


# --- parallel workers (pytest-xdist, ``-n auto`` in the README's test command) ------------
# A test that runs on the wall clock against another thread or process (an emulator over a
# pty, a browser page, a served console, the fault campaign's link scenarios) is marked
# ``exclusive``: it runs while no other worker runs a test, so a busy neighbour in the suite
# cannot starve it. The workers share two lock files: every test takes the turnstile for an
# instant, then the room shared; an exclusive test keeps the turnstile (no new test starts)
# and takes the room alone.
import contextlib  # noqa: E402
import fcntl  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402


@contextlib.contextmanager
def _locked(path: Path, mode: int):
    with open(path, "a+") as f:
        fcntl.flock(f, mode)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    uid = os.environ.get("PYTEST_XDIST_TESTRUNUID")
    if not uid:  # one process: nothing to share
        yield
        return
    # beside the workers' own temporary folders (pytest-of-USER/pytest-N/popen-gwK): pytest
    # keeps the last few runs' and removes older ones, so the lock files do not pile up
    try:
        where = item.config._tmp_path_factory.getbasetemp().parent
    except Exception:  # pragma: no cover - a pytest without it: the system's temp folder
        where = Path(tempfile.gettempdir())
    base = where / f"traction-tests-{uid}"
    turnstile, room = Path(f"{base}.turnstile"), Path(f"{base}.room")
    if item.get_closest_marker("exclusive"):
        with _locked(turnstile, fcntl.LOCK_EX), _locked(room, fcntl.LOCK_EX):
            yield
    else:
        with _locked(turnstile, fcntl.LOCK_EX):
            pass
        with _locked(room, fcntl.LOCK_SH):
            yield
