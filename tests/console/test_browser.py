"""The console in a real browser: Debian's Chromium, headless, driven by Playwright (its Python
package; the browser is the system's, never downloaded). No mocks: a simulated resection on
the wall clock, served by `traction run --console`, operated from the page."""

from __future__ import annotations

import asyncio
import json
import threading
import time

import numpy as np
import pytest

from tests.console.browser import CHROMIUM_ARGS, INSTALL, chromium_path

CHROMIUM = chromium_path()
try:
    from playwright.sync_api import sync_playwright
except ImportError:  # pragma: no cover - the test extra installs it
    sync_playwright = None

pytestmark = [
    pytest.mark.skipif(
        CHROMIUM is None or sync_playwright is None,
        reason=f"the browser tests need Chromium and Playwright's Python package: {INSTALL}, "
        "and pip install '.[test]'",
    ),
    pytest.mark.exclusive,  # on the wall clock (tests/conftest.py)
]


@pytest.fixture(scope="module")
def browser():
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_ARGS))
        yield b
        b.close()


def status(page) -> dict:
    return page.evaluate("window.traction.status") or {}


def wait_for(page, pred, timeout_s: float = 60.0, what: str = "") -> dict:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        st = status(page)
        if pred(st):
            return st
        time.sleep(0.05)
    closed = page.evaluate("window.traction.closed")
    raise AssertionError(f"the page never showed {what}; status {status(page)}; closed {closed}")


#: type into a field of the page (it keeps the focus) and tell it so, as typing does. Playwright's
#: fill() waits for the field to be "stable" over animation frames, which a busy headless page
#: paints seconds apart: 40 s and more per field on a loaded 2-core machine
SET_FIELD = """([id, text]) => {
  const el = document.getElementById(id);
  el.focus();
  el.value = text;
  el.dispatchEvent(new Event("input"));
  el.dispatchEvent(new Event("change"));
}"""


def until(page, js: str, arg=None, timeout_s: float = 60.0, what: str = "") -> None:
    """Poll ``js`` (a function of ``arg``) in the page's own world until it is true.
    (Playwright's wait_for_function and locator queries run in a utility world of theirs;
    with Debian's Chromium they timed out on pages that answered ``evaluate`` at once.)"""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if page.evaluate(js, arg):
            return
        time.sleep(0.05)
    closed = page.evaluate("window.traction && window.traction.closed")
    raise AssertionError(f"the page never showed {what or js}; its socket closed: {closed}")


def test_a_resection_operated_from_the_page_completes(browser, tmp_path):
    """A simulated resection on the wall clock (at 3x real time: the suite's time; the
    console benchmark runs at 1x): the page gets live data from its own scripts only (no
    CDN), "cut done" is pressed (the key C) at each hold and the check answered (the
    button), and the resection completes; each action is in the run log with its source.
    The screenshot, and the page's update rate and latency (row -> drawn), are written to
    the test's folder. (`traction run --console` itself: tests/console/test_console_cli.py.)"""
    from traction.run import RigSpec

    rig, pacer, console, feed = _in_process(
        RigSpec(plant="chicken", resection="mpc", seed=1), speed=3.0
    )
    out = tmp_path / "run"
    result = {}

    def loop():
        with rig.plant:
            result["log"] = rig.run(out_dir=out, pacer=pacer, taps=[feed])

    th = threading.Thread(target=loop)
    page = browser.new_page(viewport={"width": 1400, "height": 820})
    seen: list[str] = []
    page.on("request", lambda r: seen.append(r.url))
    presses = 0
    try:
        page.goto(console.url + "?token=the-token")
        page.wait_for_function("window.traction.control !== null")
        th.start()
        wait_for(page, lambda st: st.get("state"), what="live data")
        while th.is_alive():
            st = status(page)
            if st.get("state") in ("done", "failed"):
                break
            if st.get("state") == "hold" and page.evaluate(
                "!document.getElementById('b-cut').disabled"
            ):
                page.keyboard.press("c")
                presses += 1
                wait_for(
                    page,
                    lambda s, n=st["cuts"]: s.get("state") != "hold" or s["cuts"] > n,
                    what="the cut counted",
                )
            elif st.get("state") == "check" and page.evaluate(
                "!document.getElementById('b-yes').disabled"
            ):
                page.click("#b-yes")
                wait_for(page, lambda s: s.get("state") != "check", what="the answer taken")
            time.sleep(0.02)
        wait_for(page, lambda st: st.get("state") == "done", 10.0, "the resection done")
        page.screenshot(path=str(tmp_path / "console.png"))
        probe = page.evaluate("({u: window.traction.updates, l: window.traction.latency_ms})")
        th.join(60)
    finally:
        if th.is_alive():
            from traction.console import Action

            rig.controller.controls.submit(Action("abort", "test teardown"))
            th.join(60)
        page.close()
        console.stop()
    log = result["log"]
    ops = [e for e in log.events if e.source == "operator"]
    done = [e for e in ops if e.kind == "operator_cut_done"]
    assert len(done) == presses >= 1 and all(e.data["by"] == "console:1" for e in done)
    assert any(e.kind == "operator_cut_off" and e.data["value"] is True for e in ops)
    assert [e.kind for e in log.events if e.source == "resection"][-1] == "done"
    assert json.loads((out / "meta.json").read_text())["status"] == "stopped"
    assert seen and all(u.startswith(console.url.rstrip("/")) for u in seen), seen
    assert (tmp_path / "console.png").stat().st_size > 20_000
    # what the page measured (the benchmark prints the targets; no test asserts a time)
    u, lat = np.diff(probe["u"]) / 1e3, np.array(probe["l"])
    assert len(u) >= 20  # live: many draws, not one
    report = {"rate_hz": float(1 / np.median(u)), "latency_ms_p50": float(np.median(lat))}
    (tmp_path / "console_timing.json").write_text(json.dumps(report))
    print(f"console page: {report}")


def _in_process(spec, speed: float = 1.0):
    from traction.console import Controls
    from traction.console.session import open_console
    from traction.run import assemble
    from traction.run.realtime import Pacer, RealtimeSettings

    controls = Controls()
    rig = assemble(spec, controls=controls)
    rate = speed / rig.settings.period_s  # on the wall clock, ``speed`` x real time
    pacer = Pacer(RealtimeSettings(rate_hz=rate, spin_s=0.002))
    console = open_console(rig, port=0, pacer=pacer, token="the-token")
    return rig, pacer, console, console.feed


async def _refused_twice(url: str, token: str) -> int:
    """Connect as a page does; ``pause`` without the token, then with it (control is held by
    another page); returns the client's id."""
    import aiohttp

    async with aiohttp.ClientSession() as session:
        async with session.ws_connect(url.replace("http://", "ws://") + "ws") as ws:
            welcome = json.loads((await ws.receive(timeout=60)).data)
            for tok in (None, token):
                if tok is not None:
                    await ws.send_str(json.dumps({"type": "hello", "token": tok}))
                await ws.send_str(
                    json.dumps({"type": "action", "action": "pause", "value": None, "token": tok})
                )
            await asyncio.sleep(1.0)  # the console relays them to the run
            return int(welcome["client"])


def test_abort_from_the_page_and_refusals_without_token_or_control(browser, tmp_path):
    """During a pull (the MPC on chicken, F_g* 0.4 N, F_p* set to 0.5 N from the page), the
    page holding control aborts: the supervisor's release, then the move out, the true forces
    within their limits. A second client is refused without the token and then with it
    (control is held), and the refusals are in the run log with their source.

    The run is `traction simulate --console` in its own process, as an operator starts it
    (on the wall clock at 1x). In this process, beside Playwright, a loop thread starved
    Playwright's own connection of the GIL: on a 2-core machine the pages were read 20 s
    late, and the abort reached a run that had ended. The pull starts when the page sets
    F_p*, so a page that loads slowly finds the run still holding F_g* alone."""
    import re
    import subprocess
    import sys

    from traction.run import RigSpec, assemble
    from traction.runlog.export import read_run

    knots = tmp_path / "hold.csv"  # F_g* 0.4 N, F_p* 0, until the page sets F_p*
    knots.write_text("t_s,Fg_N,Fp_N\n0,0.4,0\n300,0.4,0\n")
    out, said_file = tmp_path / "run", tmp_path / "stderr.txt"
    with open(said_file, "w") as said_to:  # a file: a pipe nobody reads would stall the run
        proc = subprocess.Popen(
            [sys.executable, "-m", "traction", "simulate", "--preset", "chicken", "--controller"]
            + ["mpc", "--profile", str(knots), "--console", "127.0.0.1:0"]
            + ["--no-figure", "--out", str(out)],
            stdout=subprocess.DEVNULL,
            stderr=said_to,
        )
    holder, pressed_at, url, ids = None, None, None, []
    try:
        t0 = time.monotonic()
        while url is None and proc.poll() is None and time.monotonic() - t0 < 60:
            m = re.search(r"console: (http://\S+)\?token=(\S+)", said_file.read_text())
            url, token = (m.group(1), m.group(2)) if m else (None, None)
            time.sleep(0.05)
        assert url, f"the run printed no console URL: {said_file.read_text()[-500:]}"
        holder = browser.new_page()
        holder.goto(f"{url}?token={token}")  # it takes control first
        wait_for(holder, lambda st: st.get("holder") == "console:1", what="control taken")
        ids.append(holder.evaluate("window.traction.control.me"))
        # a second client, without the token and then with it while control is held: a
        # WebSocket client of this process (a second plotting page beside a real-time loop is
        # more than a loaded 2-core machine holds: under the full suite one lost its socket to
        # the heartbeat before it could send), its refusals checked in the run's log
        got: dict = {}  # in a thread: Playwright's event loop runs in this one
        th = threading.Thread(target=lambda: got.update(id=asyncio.run(_refused_twice(url, token))))
        th.start()
        th.join(90)
        ids.append(got.get("id"))
        assert ids == [1, 2], ids
        holder.bring_to_front()  # the operator's tab
        holder.evaluate(SET_FIELD, ["fp", "0.5"])  # the operator's F_p* field; Enter sets it
        holder.keyboard.press("Enter")
        until(holder, "() => window.traction.last && window.traction.last.Fp_est_N > 0.3")
        pressed_at = holder.evaluate("window.traction.last.t_s")
        holder.keyboard.press("a")
        proc.wait(90)
    finally:
        if proc.poll() is None:  # a failed test must not leave the run going
            proc.terminate()
            proc.wait(30)
        if holder is not None:
            holder.close()
    err = said_file.read_text()
    log = read_run(out)
    ops = [e for e in log.events if e.source == "operator"]
    said = [(e.time_s, e.kind, e.message) for e in ops]
    assert log.meta["status"] == "aborted", (pressed_at, said, err[-2000:])
    refused = [e.message for e in ops if e.kind == "operator_refused"]
    assert len(refused) == 2 and all(f"from console:{ids[1]}:" in m for m in refused), said
    assert "no valid control token" in refused[0] and "held by console:1" in refused[1]
    abort = next(e for e in ops if e.kind == "operator_abort")
    assert abort.data["by"] == "console:1"
    steered = [e for e in ops if e.kind == "operator_set_targets"]
    assert [e.data["by"] for e in steered] == ["console:1"] and "Fp* = 0.5 N" in steered[0].message
    kinds = [e.kind for e in ops]
    order = [k for k in kinds if k in ("operator_abort", "abort_released", "abort_done")]
    # (a release may be tried again when the jaws did not let go: abort_retry between)
    assert order[0] == "operator_abort" and order[-1] == "abort_done", [
        (e.time_s, e.kind, e.message) for e in log.events if e.source != "mpc"
    ]
    assert set(order[1:-1]) == {"abort_released"}
    limits = assemble(RigSpec(plant="chicken", controller="mpc")).limits  # the run's
    k = int(np.searchsorted(log["t_s"], abort.time_s))
    assert log["Fp_target_N"][k] > 0 and log["Fp_true_N"][k] > 0.2  # in the pull
    assert np.nanmax(log["sup_mode"][k : k + 20]) == 3  # the supervisor's release
    assert np.nanmax(log["Fg_true_N"][k:]) <= limits.Fg_max_N
    assert np.nanmax(log["Fp_true_N"][k:]) <= limits.Fp_max_N
    assert not [e for e in log.events if e.kind in ("break", "split")]
