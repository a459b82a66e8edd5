"""The operator's console: a local web page served by the loop's process (aiohttp, in a
thread of its own), live over a WebSocket, with the operator's controls.

The page, its script and Plotly's JavaScript (from the ``plotly`` Python package: the page
needs no internet) are served from this process. A pump in the server's thread takes the
feed's rows and events (:mod:`traction.console.feed`) every ``1 / rate_hz`` and sends each
client the batch; a client that cannot keep up loses its oldest batches (counted), never
the loop's time.

Control: the token printed at start gates every action. The first client that presents it
holds control until it disconnects or lets go; other clients view only. An action without
the token, with a wrong one, or from a client that does not hold control is refused and the
refusal is an event in the run log (through :meth:`Controls.refused`).
"""

from __future__ import annotations

import asyncio
import hmac
import itertools
import json
import secrets
import threading
import time
from collections import deque
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

from traction.console.controls import ACTIONS, Action, Controls
from traction.console.feed import LIVE_COLUMNS, Feed

#: the largest message a client may send, bytes (an action is ~100)
MAX_MESSAGE = 4096


class ConsoleError(RuntimeError):
    """The console could not start (no aiohttp or plotly, the port taken)."""


def plotly_js() -> Path:
    """Plotly's bundled JavaScript, from the ``plotly`` package."""
    try:
        import plotly
    except ImportError:
        raise ConsoleError(
            "the console needs the plotly package (its JavaScript): pip install 'traction[console]'"
        ) from None
    path = Path(plotly.__file__).parent / "package_data" / "plotly.min.js"
    if not path.is_file():
        raise ConsoleError(f"plotly's JavaScript is missing from the plotly package ({path})")
    return path


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` -> (host, port); the host defaults to 127.0.0.1 (this machine only)."""
    host, _, port = str(text).rpartition(":")
    host = host.strip("[]") or "127.0.0.1"
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"--console {text!r}: expected [HOST:]PORT, e.g. 8765") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"--console {text!r}: the port must be 0..65535 (0: any free port)")
    return host, p


class _Client:
    def __init__(self, ws: Any, cid: int) -> None:
        self.ws, self.id = ws, cid
        self.queue: asyncio.Queue[str] = asyncio.Queue(maxsize=8)
        self.dropped = 0

    def offer(self, msg: str) -> None:
        if self.queue.full():  # a slow client: drop its oldest batch
            self.queue.get_nowait()
            self.dropped += 1
        self.queue.put_nowait(msg)


class Console:
    """The console's server.

    Parameters
    ----------
    feed : Feed
        The run's live data (a tap on its recorder).
    controls : Controls
        Where accepted actions go (the loop's :class:`~traction.console.controls.Operated`).
    status : callable
        Returns a JSON-able dict of the run's state (mode, resection, link, timing); called
        in the server's thread at each batch.
    host, port : str, int
        Where to listen (port 0: any free port; :attr:`url` says which).
    token : str, optional
        The control token (default: a random one, :attr:`token`).
    rate_hz : float
        Batches per second to each client.
    info : dict, optional
        Sent once to each client (the limits, the run's names).
    history_s : float
        Seconds of rows a client gets when it connects.
    """

    def __init__(
        self,
        feed: Feed,
        controls: Controls,
        status: Callable[[], dict[str, Any]],
        host: str = "127.0.0.1",
        port: int = 8765,
        token: str | None = None,
        rate_hz: float = 25.0,
        info: dict[str, Any] | None = None,
        history_s: float = 10.0,
    ) -> None:
        self.feed, self.controls, self.status = feed, controls, status
        self.host, self.port = host, port
        self.token = token or secrets.token_urlsafe(12)
        self.rate_hz = rate_hz
        self.info = dict(info or {})
        self.clients: dict[int, _Client] = {}
        self.holder: int | None = None
        self.batches = 0
        self._ids = itertools.count(1)
        self._history: deque[list[Any]] = deque(maxlen=max(1, round(history_s * feed.rate_hz)))
        self._events: deque[dict[str, Any]] = deque(maxlen=50)
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    # ------------------------------------------------------------- life
    def start(self) -> Console:
        """Serve in a background thread; returns once listening (or raises ConsoleError)."""
        try:
            import aiohttp  # noqa: F401
        except ImportError:
            raise ConsoleError(
                "the console needs aiohttp: pip install 'traction[console]'"
            ) from None
        self._js = plotly_js()
        self._thread = threading.Thread(target=self._serve, name="console", daemon=True)
        self._thread.start()
        self._ready.wait(30.0)
        if self._error is not None:
            raise ConsoleError(f"the console could not listen on {self.url}: {self._error}")
        if not self._ready.is_set():
            raise ConsoleError("the console did not start within 30 s")
        return self

    def stop(self) -> None:
        """Send the last batch, close every client and the server."""
        if self._loop is not None and self._stop is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._stop.set)
            self._thread.join(10.0)

    def __enter__(self) -> Console:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _serve(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:  # reported by start()
            self._error = exc
            self._ready.set()

    async def _main(self) -> None:
        from aiohttp import web

        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        app = web.Application()
        page = resources.files("traction.console") / "static"

        def file(path):
            async def handler(request):
                return web.FileResponse(path)

            return handler

        async def nothing(request):
            return web.Response(status=204)

        app.router.add_get("/", file(page / "index.html"))
        app.router.add_get("/console.js", file(page / "console.js"))
        app.router.add_get("/plotly.min.js", file(self._js))
        app.router.add_get("/state", self._state)
        app.router.add_get("/favicon.ico", nothing)
        app.router.add_get("/ws", self._ws)
        runner = web.AppRunner(app, access_log=None)
        await runner.setup()
        site = web.TCPSite(runner, self.host, self.port)
        await site.start()
        self.port = site._server.sockets[0].getsockname()[1]
        self._ready.set()
        pump = asyncio.create_task(self._pump())
        await self._stop.wait()
        self._batch()  # the run's last rows
        await asyncio.sleep(0.2)
        pump.cancel()
        for c in list(self.clients.values()):
            await c.ws.close()
        await runner.cleanup()

    # ------------------------------------------------------------- data
    def _status(self) -> dict[str, Any]:
        try:
            st = dict(self.status())
        except Exception as exc:  # never the server's end: say it on the page
            st = {"error": f"{type(exc).__name__}: {exc}"}
        st["clients"] = len(self.clients)
        st["holder"] = None if self.holder is None else f"console:{self.holder}"
        st["dropped"] = {f"console:{c.id}": c.dropped for c in self.clients.values()}
        return st

    def _batch(self) -> None:
        rows, events = self.feed.drain()
        self._history.extend(rows)
        self._events.extend(events)
        self.batches += 1
        msg = json.dumps(
            {
                "type": "data",
                "rows": rows,
                "events": events,
                "status": self._status(),
                "sent_unix_ms": time.time() * 1e3,
            }
        )
        for c in list(self.clients.values()):
            c.offer(msg)

    async def _pump(self) -> None:
        period = 1.0 / self.rate_hz
        nxt = time.monotonic()
        while True:
            nxt += period
            await asyncio.sleep(max(0.0, nxt - time.monotonic()))
            self._batch()

    async def _state(self, request):
        from aiohttp import web

        return web.json_response(self._status())

    # ------------------------------------------------------------- clients
    async def _send(self, c: _Client) -> None:
        while True:
            msg = await c.queue.get()
            await c.ws.send_str(msg)

    def _control(self, c: _Client, token: Any) -> str | None:
        """None if ``c`` may act now (claiming control if free), else why not."""
        if not isinstance(token, str) or not hmac.compare_digest(token, self.token):
            return "no valid control token (it is printed on the lab PC's terminal)"
        if self.holder is None:
            self.holder = c.id
            self._tell_control()
        if self.holder != c.id:
            return f"control is held by console:{self.holder}; this page views only"
        return None

    def _tell_control(self) -> None:
        for c in self.clients.values():
            c.offer(json.dumps({"type": "control", "holder": self.holder, "you": c.id}))

    def _message(self, c: _Client, text: str) -> None:
        try:
            msg = json.loads(text)
            if not isinstance(msg, dict):
                raise ValueError("not an object")
        except ValueError:
            return self.controls.refused(
                Action("?", f"console:{c.id}"), f"not a JSON object: {text[:60]!r}"
            )
        kind = msg.get("type")
        if kind == "hello":
            if msg.get("token") is not None and self._control(c, msg.get("token")) is None:
                return None
            return self._tell_control()
        if kind == "release" and self.holder == c.id:
            self.holder = None
            return self._tell_control()
        if kind != "action":
            return self.controls.refused(
                Action("?", f"console:{c.id}"), f"unknown message type {str(kind)[:40]!r}"
            )
        name = msg.get("action")
        action = Action(
            name if isinstance(name, str) and name in ACTIONS else f"?{str(name)[:40]}",
            f"console:{c.id}",
            msg.get("value"),
        )
        why = self._control(c, msg.get("token"))
        if why is not None:
            return self.controls.refused(action, why)
        self.controls.submit(action)  # the loop checks the rest (state, limits) and logs it
        return None

    async def _ws(self, request):
        from aiohttp import WSMsgType, web

        ws = web.WebSocketResponse(max_msg_size=MAX_MESSAGE, heartbeat=10.0)
        await ws.prepare(request)
        c = _Client(ws, next(self._ids))
        hello = {
            "type": "welcome",
            "client": c.id,
            "columns": list(LIVE_COLUMNS),
            "holder": self.holder,
            "rate_hz": self.rate_hz,
            "history": list(self._history),
            "events": list(self._events),
            "info": self.info,
            "actions": ACTIONS,
        }
        await ws.send_str(json.dumps(hello))
        self.clients[c.id] = c
        sender = asyncio.create_task(self._send(c))
        try:
            async for m in ws:
                if m.type == WSMsgType.TEXT:
                    self._message(c, m.data)
                elif m.type == WSMsgType.ERROR:
                    break
        finally:
            sender.cancel()
            self.clients.pop(c.id, None)
            if self.holder == c.id:
                self.holder = None
                self._tell_control()
        return ws
