"""A console for an assembled run: its feed, its status and its server, from the rig's parts
(duck-typed: this layer does not import the rig)."""

from __future__ import annotations

import importlib.util
import os
import secrets
import select
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

from traction.console.feed import Feed, PipeSource, frame
from traction.extras import install_hint


class ConsoleError(RuntimeError):
    """The console could not start (no aiohttp or plotly, the port taken)."""


def status_of(rig: Any, pacer: Any = None) -> Callable[[], dict[str, Any]]:
    """The run's state as the page shows it: the operator's phase, the resection's state
    and cuts, the supervisor's mode, the link's health, the loop's timing. Called by the
    feed in the loop's thread with each row it sends (plain attribute reads)."""
    ctrl = rig.controller
    machine = getattr(ctrl, "machine", None)
    plant = rig.plant
    T = rig.settings.period_s

    def status() -> dict[str, Any]:
        st: dict[str, Any] = {
            "phase": getattr(ctrl, "phase", None),
            "ended": getattr(ctrl, "ended", None),
            "mode": rig.supervisor.mode,
            "state": getattr(machine, "state", None),
            "cuts": getattr(machine, "cuts", None),
            "target_Fp_N": getattr(machine, "target_Fp", None),
            "cutting": bool(getattr(getattr(ctrl, "operator", None), "busy", False)),
        }
        counters = getattr(plant, "counters", None)
        if counters is not None:
            st["link"] = {"kind": "serial", **{k: int(v) for k, v in counters.items()}}
            st["link"].setdefault("frames", 0)
            st["link"].setdefault("frames_lost", 0)
            st["link"].setdefault("stale_reads", 0)
        else:
            st["link"] = {"kind": "simulated (no link)"}
        timing: dict[str, Any] = {"period_ms": round(T * 1e3, 3)}
        if pacer is not None:
            timing["cycles"] = int(pacer.n_done)
            timing["misses"] = int(pacer.misses) if pacer.s.clock == "wall" else None
        st["timing"] = timing
        return st

    return status


class ConsoleProcess:
    """The console's server in a process of its own, and the pipes to it: :attr:`feed` (the
    recorder's tap) and :attr:`source` (the actions, polled by the loop). :meth:`stop` at the
    end of the run. Raises :class:`ConsoleError` when it cannot start."""

    def __init__(
        self,
        period_s: float,
        info: dict[str, Any],
        host: str = "127.0.0.1",
        port: int = 8765,
        token: str | None = None,
        feed_hz: float = 25.0,
        status: Callable[[], dict[str, Any]] | None = None,
        timeout_s: float = 30.0,
        avoid_cpu: int | None = None,
    ) -> None:
        for mod, extra in (("aiohttp", "aiohttp"), ("plotly", "plotly")):
            if importlib.util.find_spec(mod) is None:
                raise ConsoleError(f"the console needs {extra}: {install_hint('console')}")
        self.host, self.token = host, token or secrets.token_urlsafe(12)
        data_r, data_w = os.pipe()
        act_r, act_w = os.pipe()
        self.feed = Feed(period_s, feed_hz, None, status)  # its fd once the config is sent
        info = {**info, "feed_hz": self.feed.rate_hz}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "traction.console.server", str(data_r), str(act_w)],
            pass_fds=(data_r, act_w),
            stdin=subprocess.DEVNULL,
        )
        os.close(data_r)
        os.close(act_w)
        if avoid_cpu is not None and hasattr(os, "sched_setaffinity"):  # off the loop's CPU
            others = os.sched_getaffinity(0) - {avoid_cpu}
            if others:
                try:
                    os.sched_setaffinity(self.proc.pid, others)
                except OSError:
                    pass
        cfg = {"host": host, "port": port, "token": self.token, "info": info}
        os.write(data_w, frame(("config", cfg)))
        self.feed.fd = data_w
        os.set_blocking(data_w, False)
        self.source = PipeSource(act_r)
        self.port = self._ready(timeout_s)

    def _ready(self, timeout_s: float) -> int:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            select.select([self.source.fd], [], [], 0.1)
            for msg in self.source.messages():
                if msg.get("type") == "ready":
                    return int(msg["port"])
                if msg.get("type") == "error":
                    self.stop()
                    raise ConsoleError(str(msg.get("message")))
            if self.proc.poll() is not None:
                code = self.proc.returncode
                self.stop()  # its pipes closed
                raise ConsoleError(f"the console's process ended at start (exit {code})")
        self.stop()
        raise ConsoleError(f"the console did not start within {timeout_s:g} s")

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def stop(self) -> dict[str, Any]:
        """End the console (it sends the last rows first); its report: rows, drops."""
        self.feed.close()
        try:
            self.proc.wait(10.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        for msg in self.source.messages():
            if msg.get("type") == "stats":
                self.source.stats = msg
        try:
            os.close(self.source.fd)
        except OSError:
            pass
        return {**self.source.stats, "feed_dropped": self.feed.dropped}


def open_console(
    rig: Any,
    host: str = "127.0.0.1",
    port: int = 8765,
    pacer: Any = None,
    feed_hz: float = 25.0,
    token: str | None = None,
) -> ConsoleProcess:
    """Start the console of ``rig`` (assembled with ``controls``): its process serves the
    page; its feed and its source join the run. Pass ``taps=[console.feed]`` to
    ``rig.run`` and call ``console.stop()`` after it.

    Parameters
    ----------
    rig : traction.run.Rig
        Assembled with ``controls=`` (its controller is then
        :class:`~traction.operator.controls.Operated`).
    host, port : str, int
        Where to listen (port 0: any free port).
    pacer : traction.run.realtime.Pacer, optional
        The loop's timing, shown live.
    feed_hz : float
        Rows per second sent to the page (each drawn as it comes).
    token : str, optional
        The control token (default: random).

    The console's process runs off the loop's CPU when the pacer pins the loop (``cpu``).

    Returns
    -------
    ConsoleProcess

    Raises
    ------
    ConsoleError
        The rig has no controls, a library is missing, or the port cannot be used.
    """
    controls = getattr(rig.controller, "controls", None)
    if controls is None:
        raise ConsoleError("the console needs a rig assembled with controls=Controls()")
    lim = rig.limits
    name = rig.spec.resection and f"resection ({rig.spec.resection})"
    info = {
        "run": f"{name or rig.spec.pair()[0]} on {rig.settings.preset}",
        "Fg_max_N": lim.Fg_max_N,
        "Fp_max_N": lim.Fp_max_N,
        "period_s": rig.settings.period_s,
    }
    cpu = getattr(getattr(pacer, "s", None), "cpu", -1)
    console = ConsoleProcess(
        rig.settings.period_s,
        info,
        host,
        port,
        token,
        feed_hz,
        status_of(rig, pacer),
        avoid_cpu=cpu if cpu is not None and cpu >= 0 else None,
    )
    controls.sources.append(console.source)
    return console
