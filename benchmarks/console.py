"""The operator's console: does the loop keep its period with clients, and how live is the
page? Prints the figures issue 17 asks for, measured back to back in one run.

``python benchmarks/console.py [--seconds S] [--json PATH] [--screenshot PNG]``

1. A 1 kHz simulated real-time run (the PID on the bench's traction profile, the wall clock,
   the real-time runner), ``S`` seconds each, back to back: without a console; with the
   console and one headless Chromium page drawing it; with one slow WebSocket client (reads a
   batch a second); with a client that disconnects mid-run; without a console again. Deadline
   misses and cycle busy time for each, the ratio to the two runs without a console.
2. In the Chromium run, the page's update rate and its end-to-end latency: the row's wall
   clock (``t_unix_ns``, stamped by the loop) to the frame that drew it (the page's clock;
   the same machine).
3. ``--screenshot``: the console of a simulated resection (cuts pressed on the page), drawn
   for the README.

Needs the console's and the tests' extras (aiohttp, plotly, playwright) and Chromium.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

from traction.console import Action, Controls
from traction.console.session import open_console
from traction.plant import preset
from traction.run import RigSpec, assemble
from traction.run.realtime import Pacer, RealtimeSettings
from traction.settings import override

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository's tests/
from tests.console.browser import CHROMIUM_ARGS, INSTALL, chromium_path  # noqa: E402

ARGS = list(CHROMIUM_ARGS)


def chromium() -> str:
    path = chromium_path()
    if path is None:
        sys.exit(f"benchmarks/console.py needs Chromium: {INSTALL}")
    return path


def run(seconds: float, client: str | None, pin: bool) -> dict:
    """One 1 kHz run; ``client``: None (no console), 'browser', 'slow', 'disconnect'. The
    client runs in a process of its own (as a page on the lab PC would); ``pin``: the loop on
    CPU 1, the console's process and the client on CPU 0."""
    settings = override(preset("bench"), {"period_s": 0.001})
    spec = RigSpec(settings, "pid", duration_s=seconds, seed=1)
    controls = Controls() if client else None
    rig = assemble(spec, controls=controls)
    rt = RealtimeSettings(rate_hz=1000.0, cpu=1 if pin else -1)  # the console is elsewhere
    pacer = Pacer(rt)
    console = feed = None
    if client:
        console = open_console(rig, port=0, pacer=pacer, token="t")
        feed = console.feed
    out: dict = {}
    worker = queue = None
    if client:
        ctx = multiprocessing.get_context("spawn")
        queue = ctx.Queue()
        target = _browser if client == "browser" else _ws_client
        worker = ctx.Process(target=target, args=(console.url, seconds, client, pin, queue))
        worker.start()
        ready = queue.get(timeout=60)  # connected before the loop starts
        assert ready == "ready", ready
    try:
        with rig.plant:
            rig.run(pacer=pacer, taps=[feed] if feed else [])
    finally:
        stats = console.stop() if console is not None else {}
        if worker is not None:
            out.update(queue.get(timeout=60))
            worker.join(60)
    s = pacer.summary()
    out.update(
        misses=s["deadline_misses"],
        cycles=s["cycles"],
        busy_p50_us=s["cycle_busy"]["p50_us"],
        busy_p99_us=s["cycle_busy"]["p99_us"],
    )
    if console is not None:
        out["dropped"] = stats.get("dropped")
        out["feed_dropped"] = stats.get("feed_dropped")
    return out


def _pin_here(pin: bool) -> None:
    if pin and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {0})


def _browser(url: str, seconds: float, kind: str, pin: bool, queue) -> None:
    from playwright.sync_api import sync_playwright

    _pin_here(pin)  # Chromium's processes inherit it
    out = {}
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium(), args=ARGS)
        page = b.new_page(viewport={"width": 1400, "height": 820})
        page.goto(url)
        page.wait_for_function("window.traction.control !== null")
        queue.put("ready")
        page.wait_for_function("window.traction.ended === true", timeout=(seconds + 60) * 1e3)
        probe = page.evaluate("({u: window.traction.updates, l: window.traction.latency_ms})")
        b.close()
    u = np.diff(np.asarray(probe["u"])) / 1e3
    lat = np.asarray(probe["l"])
    if len(u) > 10:
        out["page_rate_hz"] = float(1.0 / np.median(u))
        out["latency_ms_p50"] = float(np.median(lat))
        out["latency_ms_p95"] = float(np.percentile(lat, 95))
        out["draws"] = int(len(lat))
    queue.put(out)


def _ws_client(url: str, seconds: float, kind: str, pin: bool, queue) -> None:
    import aiohttp

    _pin_here(pin)
    out = {}

    async def go() -> None:
        async with aiohttp.ClientSession() as session:
            ws = await session.ws_connect(url.rstrip("/") + "/ws")
            await ws.receive(timeout=10.0)  # the welcome
            queue.put("ready")
            t0 = time.monotonic()
            n = 0
            while not ws.closed:
                if kind == "disconnect" and time.monotonic() - t0 > seconds / 2:
                    await ws.close()  # mid-run
                    break
                m = await ws.receive(timeout=seconds + 30.0)
                if m.type != aiohttp.WSMsgType.TEXT:
                    break
                n += 1
                if kind == "slow" and time.monotonic() - t0 < seconds:
                    await asyncio.sleep(1.0)  # a batch a second while the run lasts
            out["messages_read"] = n

    try:
        asyncio.run(go())
    except (TimeoutError, aiohttp.ClientError) as exc:  # the server closed it
        out["ended_by"] = f"{type(exc).__name__}: {exc}"
    queue.put(out)


def screenshot(path: str) -> None:
    """A simulated resection at 100 Hz on the wall clock, cut from the page, photographed."""
    from playwright.sync_api import sync_playwright

    controls = Controls()
    rig = assemble(RigSpec(plant="chicken", resection="mpc", seed=1), controls=controls)
    pacer = Pacer(RealtimeSettings(rate_hz=100.0, spin_s=0.002))
    console = open_console(rig, port=0, pacer=pacer, token="t")
    th = threading.Thread(target=lambda: rig.run(pacer=pacer, taps=[console.feed]))
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium(), args=ARGS)
        page = b.new_page(viewport={"width": 1400, "height": 820})
        page.goto(console.url + "?token=t")
        time.sleep(1.0)
        th.start()
        t0 = time.monotonic()
        while time.monotonic() - t0 < 60:
            st = page.evaluate("window.traction.status") or {}
            if st.get("state") == "hold" and page.is_enabled("#b-cut") and st.get("cuts", 0) < 2:
                time.sleep(0.6)
                page.keyboard.press("c")
            if st.get("cuts", 0) >= 2 and st.get("state") == "hold":
                time.sleep(1.0)
                break
            time.sleep(0.05)
        page.screenshot(path=path)
        controls.submit(Action("abort", "benchmark"))
        th.join(60)
        b.close()
    console.stop()
    rig.plant.close()
    print(f"wrote {path}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="each run's length (20)")
    ap.add_argument("--json", default=None, help="write the figures here")
    ap.add_argument("--screenshot", default=None, help="also photograph a resection's console")
    args = ap.parse_args()
    chromium()
    t0 = time.perf_counter()
    order = [
        ("no console", None),
        ("console, one Chromium page", "browser"),
        ("console, one slow WebSocket client", "slow"),
        ("console, a client disconnecting mid-run", "disconnect"),
        ("no console (again)", None),
    ]
    pins = (False, True) if len(os.sched_getaffinity(0)) >= 2 else (False,)
    results: dict = {}
    for pin in pins:
        where = "pinned (loop on CPU 1, the rest on CPU 0)" if pin else "not pinned"
        res = results[where] = {}
        for name, client in order:
            res[name] = run(args.seconds, client, pin)
            print(f"  {where}, {name}: {res[name]}", file=sys.stderr)
    print(
        f"1 kHz simulated real-time run (PID, bench, traction profile), {args.seconds:g} s "
        f"each, back to back; {time.perf_counter() - t0:.0f} s in all; {os.cpu_count()} CPUs"
    )
    nan = float("nan")
    for where, res in results.items():
        base = np.mean([res["no console"]["misses"], res["no console (again)"]["misses"]])
        res["baseline_misses"] = base
        print(f"\n{where}")
        print("| run | misses | of cycles | ratio to no console | busy p50 (us) | busy p99 (us) |")
        print("|---|---|---|---|---|---|")
        for name, r in res.items():
            if name == "baseline_misses":
                continue
            ratio = r["misses"] / base if base > 0 else nan
            print(
                f"| {name} | {r['misses']} | {r['cycles']} | {ratio:.2f} | "
                f"{r['busy_p50_us']:.1f} | {r['busy_p99_us']:.1f} |"
            )
        page = res["console, one Chromium page"]
        print(
            f"page (Chromium, headless, this machine): {page.get('page_rate_hz', nan):.1f} Hz"
            f" updates (target >= 20), latency row -> drawn p50 "
            f"{page.get('latency_ms_p50', nan):.0f} ms (target <= 100), p95 "
            f"{page.get('latency_ms_p95', nan):.0f} ms, {page.get('draws', 0)} draws"
        )
        slow = res["console, one slow WebSocket client"]
        print(
            f"slow client: read {slow.get('messages_read')} batches; dropped by the server "
            f"{slow.get('dropped')}, by the feed {slow.get('feed_dropped')}"
        )
        ratio = page["misses"] / base if base > 0 else nan
        print(
            f"deadline misses with one Chromium page: {page['misses']} vs {base:.1f} without "
            f"(ratio {ratio:.2f}; target <= 1.2)"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    if args.screenshot:
        screenshot(args.screenshot)


if __name__ == "__main__":
    main()
