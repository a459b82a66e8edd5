"""The operator's console: a local web page served by a process of its own (aiohttp), live
over a WebSocket, with the operator's controls.

``python -m traction.console.server DATA_FD ACTION_FD`` is started by
:class:`traction.console.session.ConsoleProcess`: it reads its settings, then the run's rows
and events, from DATA_FD (the loop's :class:`~traction.console.feed.Feed`) and writes the
operator's actions, and its own state, as JSON lines to ACTION_FD (read by the loop's
:class:`~traction.console.feed.PipeSource`). Each row is sent to every page as it arrives
(``rate_hz`` of the feed); a client that cannot keep up loses its oldest batches (counted).
The page, its script and Plotly's JavaScript (from the ``plotly`` Python package: the page
needs no internet) are served from here.

Control: the token printed at start gates every action. The first client that presents it
holds control until it disconnects or lets go; other clients view only. An action without
the token, with a wrong one, or from a client that does not hold control is refused, and the
refusal goes to the loop, which logs it as an event with its source.
"""

from __future__ import annotations

import asyncio
import hmac
import itertools
import json
import os
import time
from collections import deque
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

from traction.console.feed import LIVE_COLUMNS, json_number, unframe
from traction.console.session import ConsoleError
from traction.extras import install_hint
from traction.operator.controls import ACTIONS

#: the largest message a client may send, bytes (an action is ~100)
MAX_MESSAGE = 4096
#: a page is pinged this often, s, and closed if its pong is not back within half of it: a page
#: that is gone (a closed laptop) lets go of control. A busy browser answers late (it reads the
#: ping behind the data it has not drawn yet): at 10 s, three pages on a loaded 2-core machine
#: were closed within 30 s, the operator's among them
HEARTBEAT_S = 30.0


def plotly_js() -> Path:
    """Plotly's bundled JavaScript, from the ``plotly`` package."""
    try:
        import plotly
    except ImportError:
        raise ConsoleError(
            f"the console needs the plotly package (its JavaScript): {install_hint('console')}"
        ) from None
    path = Path(plotly.__file__).parent / "package_data" / "plotly.min.js"
    if not path.is_file():
        raise ConsoleError(f"plotly's JavaScript is missing from the plotly package ({path})")
    return path


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` -> (host, port); the host defaults to 127.0.0.1 (this machine only)."""
    host, _, port = str(text).rpartition(":")
    if host.startswith("[") != host.endswith("]") or host.count("[") > 1:  # [::1 or ::1]
        raise ValueError(f"--console {text!r}: an IPv6 host goes in brackets, e.g. [::1]:8765")
    host = host.strip("[]") or "127.0.0.1"
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"--console {text!r}: expected [HOST:]PORT, e.g. 8765") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"--console {text!r}: the port must be 0..65535 (0: any free port)")
    return host, p


def every_interface(host: str) -> bool:
    """Whether listening on ``host`` listens on every interface: ``0.0.0.0`` and ``::`` in
    any spelling (``0``, ``*``, ``0:0:0:0:0:0:0:0``, an empty host)."""
    import ipaddress
    import socket

    h = str(host).strip().strip("[]")
    if h in ("", "*"):
        return True
    try:
        return ipaddress.ip_address(h).is_unspecified
    except ValueError:
        pass
    try:  # the short IPv4 forms ("0", "0.0") the socket layer takes
        return socket.inet_aton(h) == b"\0\0\0\0"
    except OSError:
        return False


#: the names a page on this machine reaches a loopback console by
LOOPBACK_NAMES = frozenset({"127.0.0.1", "localhost", "::1"})


def host_allowed(bound: str, header: str | None) -> bool:
    """Whether a request's ``Host`` header names the console's own address: a console on
    loopback answers to the loopback names only (a page of another site whose name was
    pointed at 127.0.0.1, DNS rebinding, is refused), one on an address to that address and
    this machine's names, one on every interface to an address or this machine's names: a
    rebinding page brings a name of its own, which no interface makes ours (a review got live
    data from a console on 0.0.0.0 that way)."""
    import ipaddress
    import socket

    if not header:  # (a browser always sends one: no page to rebind without it)
        return every_interface(bound)
    name = header.strip()
    if name.startswith("["):  # [::1]:8765; after the bracket a port or nothing
        end = name.find("]")
        rest = name[end + 1 :]
        if end < 0 or (rest and not (rest[:1] == ":" and rest[1:].isdigit())):
            return False
        name = name[1:end]
    elif name.count(":") == 1:  # host:port, the port digits only (not 127.0.0.1:80@evil.com)
        name, port = name.rsplit(":", 1)
        if not port.isdigit():
            return False
    name = name.lower().rstrip(".")
    if every_interface(bound):
        try:
            ipaddress.ip_address(name)
            return True  # an address: no name to rebind
        except ValueError:
            pass
        host = socket.gethostname().lower()
        own = {host, socket.getfqdn().lower()}  # and the host under any domain (.local)
        return name in LOOPBACK_NAMES or name in own or name.startswith(host + ".")
    b = bound.strip("[]").lower()
    try:
        loopback = ipaddress.ip_address(b).is_loopback
    except ValueError:
        loopback = b == "localhost"
    if loopback:
        return name in LOOPBACK_NAMES
    own = {b, socket.gethostname().lower(), socket.getfqdn().lower()}
    return name in own


class _Client:
    def __init__(self, ws: Any, cid: int) -> None:
        self.ws, self.id = ws, cid
        self.queue: asyncio.Queue[str] = asyncio.Queue(maxsize=8)

    def offer(self, msg: str) -> int:
        """Queue ``msg``; 1 if the oldest queued one was dropped for it (a slow client)."""
        dropped = int(self.queue.full())
        if dropped:
            self.queue.get_nowait()
        self.queue.put_nowait(msg)
        return dropped


class Server:
    """The console's server, in its own process (see the module's docstring).

    Parameters
    ----------
    actions : callable
        Takes each message for the loop (a dict: ``action``, ``refused``, ``stats``).
    host, port : str, int
        Where to listen (port 0: any free port; :attr:`port` is the one taken).
    token : str
        The control token.
    info : dict
        Sent once to each client (the limits, the run's names, the feed's rate).
    history_s : float
        Seconds of rows a client gets when it connects.
    """

    def __init__(
        self,
        actions: Callable[[dict[str, Any]], None],
        host: str,
        port: int,
        token: str,
        info: dict[str, Any],
        history_s: float = 10.0,
    ) -> None:
        self.actions = actions
        self.host, self.port, self.token = host, port, token
        self.info = dict(info)
        self.clients: dict[int, _Client] = {}
        self._operators = 0  # pages with the token taken beyond MAX_VIEWERS, open now
        self.holder: int | None = None
        self.dropped = 0
        self.rows = 0
        self._ids = itertools.count(1)
        feed_hz = float(info.get("feed_hz", 25.0))
        self._accepted = (0.0, 0)  # (the second's start, actions accepted in it)
        self._history: deque[list[Any]] = deque(maxlen=max(1, round(history_s * feed_hz)))
        self._events: deque[dict[str, Any]] = deque(maxlen=50)
        self._pending: list[dict[str, Any]] = []
        self._status: dict[str, Any] = {}
        self._refusals: dict[str, tuple[float, int, int]] = {}
        self.js = plotly_js()

    #: refusals logged per client per second; beyond it they are counted, and the count is
    #: logged with the next one that gets through (a page cannot flood the run log)
    REFUSALS_PER_S = 5
    #: accepted actions a second, all pages together (issue 32: 4280 in 5 s were accepted)
    ACTIONS_PER_S = 10
    #: pages at once (issue 32: 1000 viewers made a 1 kHz run miss 2542 of 17280 deadlines)
    MAX_VIEWERS = 16
    #: pages that bring the token (``/ws?token=``) taken beyond MAX_VIEWERS: 16 idle viewers
    #: with no token locked the operator out of the abort (a review found it)
    MAX_OPERATOR_PAGES = 2
    #: the ping period, s (the module's HEARTBEAT_S; a test shortens it)
    HEARTBEAT_S = HEARTBEAT_S

    def refuse(self, kind: str, by: str, value: Any, reason: str) -> None:
        now = time.monotonic()
        t0, n, hidden = self._refusals.get(by, (now, 0, 0))
        if now - t0 >= 1.0:
            t0, n = now, 0
        if n >= self.REFUSALS_PER_S:
            self._refusals[by] = (t0, n, hidden + 1)
            return
        if hidden:
            reason += f" ({hidden} more refusals from {by} not logged, over the rate limit)"
        self._refusals[by] = (t0, n + 1, 0)
        if not isinstance(value, bool | int | float | str | None):
            value = str(value)[:80]
        self.actions({"type": "refused", "kind": kind, "by": by, "value": value, "reason": reason})

    #: the welcome's history: every WELCOME_EVERY-th row of the window (and the last), its
    #: numbers to WELCOME_DIGITS decimals (0.1 mN, 0.1 um): a page plots the window at once
    #: and the live rows fill in (issue 32: each of 1000 pages was sent 67 kB)
    WELCOME_EVERY, WELCOME_DIGITS = 2, 4

    def welcome_history(self) -> list[list[Any]]:
        rows = list(self._history)
        keep = rows[:: self.WELCOME_EVERY]
        if rows and keep[-1] is not rows[-1]:
            keep.append(rows[-1])
        d = self.WELCOME_DIGITS
        return [[round(v, d) if isinstance(v, float) else v for v in row] for row in keep]

    # ------------------------------------------------------------- data
    def on_frame(self, msg: tuple) -> None:
        if msg[0] == "events":
            for t, source, kind, message in msg[1]:
                e = {"t_s": json_number(t), "source": source, "kind": kind, "message": message}
                self._pending.append(e)
                self._events.append(e)
            return
        _, values, status = msg
        row = [json_number(v) for v in values]
        self._history.append(row)
        self.rows += 1
        self._status = status
        events, self._pending = self._pending, []
        self.broadcast({"type": "data", "rows": [row], "events": events, "status": self.status()})

    def status(self) -> dict[str, Any]:
        st = dict(self._status)
        st["clients"] = len(self.clients)
        st["holder"] = None if self.holder is None else f"console:{self.holder}"
        st["dropped"] = self.dropped
        return st

    def broadcast(self, obj: dict[str, Any]) -> None:
        obj["sent_unix_ms"] = time.time() * 1e3
        msg = json.dumps(obj)
        for c in list(self.clients.values()):
            self.dropped += c.offer(msg)

    # ------------------------------------------------------------- the app
    def app(self):
        from aiohttp import web

        @web.middleware
        async def own_host_only(request, handler):
            if not host_allowed(self.host, request.headers.get("Host")):
                return web.Response(status=421, text="the console answers to its own address only")
            return await handler(request)

        app = web.Application(middlewares=[own_host_only])
        page = resources.files("traction.console") / "static"

        def file(path):
            async def handler(request):
                return web.FileResponse(path)

            return handler

        async def nothing(request):
            return web.Response(status=204)

        async def state(request):
            return web.json_response(self.status())

        app.router.add_get("/", file(page / "index.html"))
        app.router.add_get("/console.js", file(page / "console.js"))
        app.router.add_get("/plotly.min.js", file(self.js))
        app.router.add_get("/state", state)
        app.router.add_get("/favicon.ico", nothing)
        app.router.add_get("/ws", self._ws)
        return app

    # ------------------------------------------------------------- clients
    async def _send(self, c: _Client) -> None:
        while True:
            msg = await c.queue.get()
            await c.ws.send_str(msg)

    def _control(self, c: _Client, token: Any) -> str | None:
        """None if ``c`` may act now (claiming control if free), else why not."""
        if not isinstance(token, str) or not _same(token, self.token):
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

    def message(self, c: _Client, text: str) -> None:
        """One message from a page (JSON): ``hello`` (the token), ``release``, ``action``."""
        by = f"console:{c.id}"
        try:
            msg = json.loads(text)
            if not isinstance(msg, dict):
                raise ValueError("not an object")
        except (ValueError, RecursionError):
            return self.refuse("?", by, None, f"not a JSON object: {text[:60]!r}")
        kind = msg.get("type")
        if kind == "hello":
            if msg.get("token") is not None and self._control(c, msg.get("token")) is None:
                return None
            return self._tell_control()
        if kind == "release" and self.holder == c.id:
            self.holder = None
            return self._tell_control()
        if kind != "action":
            return self.refuse("?", by, None, f"unknown message type {str(kind)[:40]!r}")
        name = msg.get("action")
        name = name if isinstance(name, str) and name in ACTIONS else f"?{str(name)[:40]}"
        value = msg.get("value")
        why = self._control(c, msg.get("token"))
        if why is not None:
            return self.refuse(name, by, value, why)
        now = time.monotonic()
        t0, n = self._accepted
        if now - t0 >= 1.0:
            t0, n = now, 0
        if n >= self.ACTIONS_PER_S:
            self._accepted = (t0, n)
            return self.refuse(name, by, value, f"over {self.ACTIONS_PER_S} actions a second")
        self._accepted = (t0, n + 1)
        # the loop checks the rest (the state, the limits, the value) and logs it
        self.actions({"type": "action", "kind": name, "by": by, "value": value})
        return None

    async def _ws(self, request):
        from aiohttp import WSMsgType, web

        origin = request.headers.get("Origin")
        if origin is not None and origin.split("://", 1)[-1] != request.host:
            # another site's page in the operator's browser: no live data, no controls
            return web.Response(status=403, text="the console takes its own pages only")
        token = request.query.get("token", "")
        operator = bool(token) and _same(token, self.token)
        full = len(self.clients) >= self.MAX_VIEWERS
        if full and not (operator and self._operators < self.MAX_OPERATOR_PAGES):
            return web.Response(
                status=503,
                text=f"the console has {self.MAX_VIEWERS} pages open already"
                + ("" if operator else " (a page with the token is still taken: /?token=...)"),
            )
        ws = web.WebSocketResponse(max_msg_size=MAX_MESSAGE, heartbeat=self.HEARTBEAT_S)
        await ws.prepare(request)
        c = _Client(ws, next(self._ids))
        hello = {
            "type": "welcome",
            "client": c.id,
            "columns": list(LIVE_COLUMNS),
            "holder": self.holder,
            "history": self.welcome_history(),
            "events": list(self._events),
            "status": self.status(),
            "info": self.info,
            "actions": ACTIONS,
        }
        await ws.send_str(json.dumps(hello))
        self.clients[c.id] = c
        self._operators += full  # (over the cap: only with the token, checked above)
        sender = asyncio.create_task(self._send(c))
        try:
            async for m in ws:
                if m.type == WSMsgType.TEXT:
                    self.message(c, m.data)
                elif m.type == WSMsgType.ERROR:
                    break
        finally:
            # aiohttp closed it for a message over MAX_MESSAGE: 1009 is the close code (older
            # aiohttp) or the error's (3.14: the close code reads 1006; the refusal was lost)
            if 1009 in (ws.close_code, getattr(ws.exception(), "code", None)):
                self.refuse("?", f"console:{c.id}", None, f"a message over {MAX_MESSAGE} bytes")
            sender.cancel()
            self.clients.pop(c.id, None)
            self._operators -= full
            if self.holder == c.id:
                self.holder = None
                self._tell_control()
        return ws


def _same(token: str, expected: str) -> bool:
    """The token compared in constant time, as bytes: compare_digest refuses a ``str`` with
    a character beyond ASCII (a TypeError out of the handler)."""
    return hmac.compare_digest(token.encode("utf-8", "replace"), expected.encode("utf-8"))


async def _serve(data_fd: int, out) -> None:
    """The process's life: settings, listen, say ready, relay frames until the run ends."""
    from aiohttp import web

    loop = asyncio.get_running_loop()
    buf = bytearray()
    frames: asyncio.Queue = asyncio.Queue()

    def readable() -> None:
        try:
            chunk = os.read(data_fd, 1 << 16)
        except BlockingIOError:
            return
        if not chunk:  # the run ended (or its process)
            loop.remove_reader(data_fd)
            frames.put_nowait(None)
            return
        buf.extend(chunk)
        for f in unframe(buf):
            frames.put_nowait(f)

    os.set_blocking(data_fd, False)
    loop.add_reader(data_fd, readable)
    first = await frames.get()
    if not (isinstance(first, tuple) and first[0] == "config"):
        raise ConsoleError("the console's first frame must be its settings")
    cfg = first[1]

    def say(obj: dict[str, Any]) -> None:
        _say(out, obj)

    server = Server(say, cfg["host"], cfg["port"], cfg["token"], cfg["info"])
    runner = web.AppRunner(server.app(), access_log=None)
    await runner.setup()
    site = web.TCPSite(runner, server.host, server.port)
    try:
        await site.start()
    except OSError as exc:
        say({"type": "error", "message": f"cannot listen on {server.host}:{server.port}: {exc}"})
        await runner.cleanup()
        return
    say({"type": "ready", "port": site._server.sockets[0].getsockname()[1]})
    while (f := await frames.get()) is not None:
        server.on_frame(f)
    server.broadcast({"type": "end", "status": server.status()})
    await asyncio.sleep(0.3)  # the last batches out
    for c in list(server.clients.values()):
        await c.ws.close()
    say({"type": "stats", "rows": server.rows, "dropped": server.dropped})
    await runner.cleanup()


def _say(out, obj: dict[str, Any]) -> None:
    """One JSON line to the loop's process."""
    out.write(json.dumps(obj) + "\n")
    out.flush()


def main(argv: list[str] | None = None) -> int:
    """``python -m traction.console.server DATA_FD ACTION_FD``."""
    import signal
    import sys

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the run's; the pipe's end ours
    args = sys.argv[1:] if argv is None else argv
    data_fd, action_fd = int(args[0]), int(args[1])
    with os.fdopen(action_fd, "w") as out:
        try:
            asyncio.run(_serve(data_fd, out))
        except Exception as exc:  # told to the loop's process, which names it
            try:
                _say(out, {"type": "error", "message": f"{type(exc).__name__}: {exc}"})
            except OSError:
                pass
            return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
