"""A console for an assembled run: its feed, its status and its server, from the rig's parts
(duck-typed: this layer does not import the rig)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from traction.console.feed import Feed
from traction.console.server import Console, ConsoleError

MODES = ("normal", "hold", "backoff", "release", "stop")


def status_of(rig: Any, pacer: Any = None) -> Callable[[], dict[str, Any]]:
    """The run's state as the page shows it: the operator's phase, the resection's state
    and cuts, the supervisor's mode, the link's health, the loop's timing. Read in the
    console's thread (plain attribute reads of the loop's objects)."""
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


def open_console(
    rig: Any,
    host: str = "127.0.0.1",
    port: int = 8765,
    pacer: Any = None,
    rate_hz: float = 25.0,
    feed_hz: float = 50.0,
    token: str | None = None,
) -> tuple[Console, Feed]:
    """Start the console of ``rig`` (assembled with ``controls``); pass the feed to
    ``rig.run(taps=[feed])`` and stop the console after the run.

    Parameters
    ----------
    rig : traction.rig.Rig
        Assembled with ``controls=`` (its controller is then
        :class:`~traction.console.controls.Operated`).
    host, port : str, int
        Where to listen (port 0: any free port).
    pacer : traction.realtime.Pacer, optional
        The loop's timing, shown live.
    rate_hz, feed_hz : float
        Batches per second to each page; rows per second handed over by the loop.
    token : str, optional
        The control token (default: random).

    Returns
    -------
    (Console, Feed)

    Raises
    ------
    ConsoleError
        The rig has no controls, a library is missing, or the port cannot be used.
    """
    controls = getattr(rig.controller, "controls", None)
    if controls is None:
        raise ConsoleError("the console needs a rig assembled with controls=Controls()")
    feed = Feed(rig.settings.period_s, feed_hz)
    lim = rig.limits
    name = rig.spec.resection and f"resection ({rig.spec.resection})"
    info = {
        "run": f"{name or rig.spec.pair()[0]} on {rig.settings.preset}",
        "Fg_max_N": lim.Fg_max_N,
        "Fp_max_N": lim.Fp_max_N,
        "feed_hz": feed.rate_hz,
        "period_s": rig.settings.period_s,
    }
    console = Console(
        feed, controls, status_of(rig, pacer), host, port, token, rate_hz, info
    ).start()
    return console, feed
