"""`--console` from the command line: bad addresses and a taken port are one-line errors."""

from __future__ import annotations

import json
import logging
import socket
import time

import pytest

from traction.cli import main


class Page:
    """A console page as the server sees it: an id, and a queue that takes every message."""

    def __init__(self, cid: int) -> None:
        self.id, self.dropped = cid, 0

    def offer(self, msg) -> int:
        return 0


@pytest.mark.parametrize(
    "address, message",
    [
        ("nope", "expected [HOST:]PORT"),
        ("127.0.0.1:70000", "the port must be 0..65535"),
        ("", "expected [HOST:]PORT"),
    ],
)
def test_a_bad_console_address_is_one_line(tmp_path, capsys, address, message):
    rc = main(["simulate", "--duration", "0.1", "--console", address, "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and message in err[0], err


def test_a_taken_port_is_one_line_and_the_run_does_not_start(tmp_path, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        rc = main(
            ["simulate", "--duration", "0.1", "--console", f"127.0.0.1:{port}"]
            + ["--out", str(tmp_path)]
        )
    err = capsys.readouterr().err
    assert rc == 2 and "cannot listen on 127.0.0.1" in err and "Traceback" not in err
    assert not (tmp_path / "run.csv").exists()


def test_the_servers_messages_are_checked_before_the_loop_sees_them():
    """What a page sends: garbage, an unknown type, a bad token, a second client; each a
    refusal for the loop to log, nothing reaching it as an action."""
    from traction.console.server import Server

    sent = []
    server = Server(sent.append, "127.0.0.1", 0, "tok", {"feed_hz": 25.0})

    a, b = Page(1), Page(2)
    server.clients = {1: a, 2: b}
    server.message(a, "not json")
    server.message(a, '{"type": "dance"}')
    server.message(a, '{"type": "action", "action": "abort", "token": "wrong"}')
    server.message(a, '{"type": "action", "action": "pause", "token": "tok"}')  # a takes it
    server.message(b, '{"type": "action", "action": "abort", "token": "tok"}')
    server.message(a, '{"type": "action", "action": "rm -rf", "token": "tok"}')
    kinds = [(m["type"], m["kind"], m["by"]) for m in sent]
    assert kinds == [
        ("refused", "?", "console:1"),
        ("refused", "?", "console:1"),
        ("refused", "abort", "console:1"),
        ("action", "pause", "console:1"),
        ("refused", "abort", "console:2"),
        ("action", "?rm -rf", "console:1"),  # the loop refuses an unknown action, and logs it
    ]
    assert "no valid control token" in sent[2]["reason"]
    assert "held by console:1" in sent[4]["reason"]
    assert server.holder == 1


def test_refusals_from_one_page_are_rate_limited_then_counted():
    from traction.console.server import Server

    sent = []
    server = Server(sent.append, "127.0.0.1", 0, "tok", {"feed_hz": 25.0})

    for _ in range(1000):
        server.message(Page(7), '{"type": "action", "action": "pause"}')
    assert len(sent) == Server.REFUSALS_PER_S  # the rest of this second: counted only
    server._refusals["console:7"] = (0.0, 99, 995)  # a second later
    server.message(Page(7), '{"type": "action", "action": "pause"}')
    assert "995 more refusals from console:7 not logged" in sent[-1]["reason"]
    deep = "[" * 5000 + "]" * 5000
    server.message(Page(7), deep)  # nested past the parser's recursion: refused, no crash
    assert sent[-1]["type"] == "refused" and "not a JSON object" in sent[-1]["reason"]


@pytest.mark.exclusive  # on the wall clock against another process
def test_traction_simulate_serves_the_console_and_ends_cleanly(tmp_path):
    """`traction simulate --console 127.0.0.1:0`: the URL with its token on stderr, the page
    and its state served while the run goes, the run complete, the console gone after it."""
    import json
    import re
    import subprocess
    import sys
    import time
    import urllib.request

    proc = subprocess.Popen(
        [sys.executable, "-m", "traction", "simulate", "--duration", "1", "--console"]
        + ["127.0.0.1:0", "--out", str(tmp_path)],
        stderr=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    url = None
    for line in proc.stderr:
        m = re.search(r"console: (http://\S+)\?token=(\S+)", line)
        if m:
            url = m.group(1)
            break
    assert url
    page = urllib.request.urlopen(url, timeout=10).read().decode()
    assert "plotly.min.js" in page
    for _ in range(100):  # the run's first row reaches the console
        state = json.loads(urllib.request.urlopen(url + "state", timeout=10).read())
        if "link" in state:
            break
        time.sleep(0.05)
    assert state["link"]["kind"].startswith("simulated") and state["clients"] == 0
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    meta = json.loads((tmp_path / "meta.json").read_text())
    assert meta["status"] == "complete" and meta["console"]["url"] == url
    assert "token" not in json.dumps(meta)  # the token is printed, never logged
    with pytest.raises(OSError):
        urllib.request.urlopen(url, timeout=2)


@pytest.mark.parametrize(
    "host, everywhere",
    [
        ("0.0.0.0", True),
        ("::", True),
        ("0", True),
        ("*", True),
        ("0:0:0:0:0:0:0:0", True),
        ("[0:0:0:0:0:0:0:0]", True),
        ("", True),
        ("127.0.0.1", False),
        ("localhost", False),
        ("::1", False),
        ("192.168.1.20", False),
    ],
)
def test_every_spelling_of_every_interface_gets_the_note(host, everywhere):
    """Issue 32, hazard 6: `--console 0:0`, `*:0` and `[0:0:0:0:0:0:0:0]:0` listened on every
    interface without the note 0.0.0.0 got."""
    from traction.console.server import every_interface, parse_address

    assert every_interface(host) is everywhere
    if host and host != "*":
        bracketed = host if host.startswith("[") else f"[{host}]"
        assert every_interface(parse_address(f"{bracketed}:0")[0]) is everywhere


def test_a_console_answers_to_its_own_address_only():
    """Issue 32, hazard 6: a page of another name pointed at 127.0.0.1 (DNS rebinding) was
    served; the Host header is checked against the bound address, on every request."""
    import asyncio

    aiohttp = pytest.importorskip("aiohttp")
    from aiohttp.test_utils import TestClient, TestServer

    from traction.console.server import Server, host_allowed

    assert host_allowed("127.0.0.1", "127.0.0.1:8765") and host_allowed("127.0.0.1", "[::1]:80")
    assert host_allowed("127.0.0.1", "localhost:8765")
    assert not host_allowed("127.0.0.1", "evil.example:8765") and not host_allowed("::1", None)
    # on every interface: any address, this machine's names; another name is a rebinding
    # page's (a review got live data from 0.0.0.0 with Host: evil.example)
    here = socket.gethostname()
    assert host_allowed("0.0.0.0", "10.1.2.3:8765") and host_allowed("::", "[fe80::1]:8765")
    assert host_allowed("0.0.0.0", f"{here}:8765") and host_allowed("0.0.0.0", f"{here}.local")
    assert host_allowed("0.0.0.0", "localhost:8765")
    assert not host_allowed("0.0.0.0", "evil.example:8765") and host_allowed("0.0.0.0", None)
    assert host_allowed("192.168.1.20", "192.168.1.20:8765")
    assert not host_allowed("192.168.1.20", "evil.example")
    # a port that is not one is no Host of ours (a review's 127.0.0.1:PORT@evil.com passed)
    for bound in ("127.0.0.1", "0.0.0.0", "192.168.1.20"):
        assert not host_allowed(bound, f"{bound}:8765@evil.example")
        assert not host_allowed(bound, f"{bound}:")

    async def probe():
        server = Server(lambda m: None, "127.0.0.1", 0, "tok", {"feed_hz": 25.0})
        async with TestClient(TestServer(server.app(), host="127.0.0.1")) as client:
            own = await client.get("/state")
            other = await client.get("/state", headers={"Host": "evil.example:80"})
            ws = await client.get("/ws", headers={"Host": "evil.example:80"})
            return own.status, other.status, ws.status

    assert aiohttp is not None
    assert asyncio.run(probe()) == (200, 421, 421)

    async def origins():
        """Another site's page in the operator's browser opens the console's socket with its
        own Origin and the console's Host: refused (issue 32: the check disabled passed)."""
        server = Server(lambda m: None, "127.0.0.1", 0, "tok", {"feed_hz": 25.0})
        async with TestClient(TestServer(server.app(), host="127.0.0.1")) as client:
            host = f"127.0.0.1:{client.port}"
            out = []
            for origin in (f"http://{host}", "http://evil.example", f"http://{host}.evil"):
                try:
                    ws = await client.ws_connect("/ws", headers={"Origin": origin})
                except aiohttp.WSServerHandshakeError as exc:
                    out.append(exc.status)
                else:
                    out.append((await ws.receive_json())["type"])
                    await ws.close()
            return out

    assert asyncio.run(origins()) == ["welcome", 403, 403]


@pytest.mark.parametrize("text", ["[::1", "::1]:80", "[::1:80", "[[::1]]:80"])
def test_a_console_address_with_a_bracket_unclosed_is_refused(text):
    """A review's `--console '[::1'` listened on host ':' port 1."""
    from traction.console.server import parse_address

    with pytest.raises(ValueError, match="brackets"):
        parse_address(text)
    assert parse_address("[::1]:80") == ("::1", 80) and parse_address("8765")[1] == 8765


def test_accepted_actions_are_rate_limited_and_viewers_capped():
    """Issue 32, hazard 6: accepted actions were not rate-limited (4280 events in 5 s) and
    viewers unlimited (1000 of them made a 1 kHz run miss 2542 of 17280 deadlines)."""
    import asyncio

    pytest.importorskip("aiohttp")
    from aiohttp.test_utils import TestClient, TestServer

    from traction.console.server import Server

    sent = []
    server = Server(sent.append, "127.0.0.1", 0, "tok", {"feed_hz": 25.0})

    page = Page(1)
    server.clients = {1: page}
    for _ in range(50):  # within a second
        server.message(page, '{"type": "action", "action": "pause", "token": "tok"}')
    accepted = [m for m in sent if m["type"] == "action"]
    refused = [m for m in sent if m["type"] == "refused"]
    assert len(accepted) == Server.ACTIONS_PER_S == 10
    assert refused and "actions a second" in refused[0]["reason"]

    async def connect(n):
        s = Server(lambda m: None, "127.0.0.1", 0, "tok", {"feed_hz": 25.0})
        s.MAX_VIEWERS = 2
        async with TestClient(TestServer(s.app(), host="127.0.0.1")) as client:
            open_ = [await client.ws_connect("/ws") for _ in range(s.MAX_VIEWERS)]
            for ws in open_:
                await ws.receive()  # the welcome: the page counts from here
            extra = await client.get(
                "/ws",
                headers={
                    "Upgrade": "websocket",
                    "Connection": "Upgrade",
                    "Sec-WebSocket-Version": "13",
                    "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ==",
                },
            )
            status = extra.status
            for ws in open_:
                await ws.close()
            return status

    assert asyncio.run(connect(3)) == 503


def test_the_welcome_is_a_quarter_of_the_window_and_spans_it():
    """Issue 32, hazard 6: each page was sent 67 kB on connecting. The welcome's history is
    every second row of the 10 s window (and the last), its numbers to 0.1 mN / 0.1 um: a
    quarter of the window's size or less, the same span, each value within 5e-5 of it."""
    import json
    import random

    from traction.console.feed import LIVE_COLUMNS
    from traction.console.server import Server

    s = Server(lambda m: None, "127.0.0.1", 0, "tok", {"feed_hz": 25.0})
    rng = random.Random(1)
    for k in range(400):  # more than the window holds
        s.on_frame(("row", [k / 25.0, 1766 * 10**15 + k] + [3 * rng.random()
                    for _ in LIVE_COLUMNS[2:]], {}))  # fmt: skip
    raw, sent = list(s._history), s.welcome_history()
    assert len(json.dumps(sent)) <= 0.25 * len(json.dumps(raw))
    assert sent[0][0] == raw[0][0] and sent[-1][0] == raw[-1][0]
    assert sent[-1][1] == raw[-1][1]  # whole numbers (the wall clock) kept exact
    by_t = {row[0]: row for row in raw}
    for row in sent:
        assert all(abs(a - b) <= 5e-5 for a, b in zip(row[2:], by_t[row[0]][2:], strict=True))


@pytest.fixture
def sigint_kept(monkeypatch):
    """The console's process ignores SIGINT (the run's Ctrl-C is the loop's): not this one's,
    whose later children would inherit it."""
    import signal

    calls = []
    monkeypatch.setattr(signal, "signal", lambda *a: calls.append(a))
    return calls


def _start_console(argv):
    """``server.main(argv)`` started in a thread of its own; returns ``join(within_s)``: its
    return code, or a failure if it has not returned by then (a console that hangs fails its
    test, not the suite)."""
    import threading

    from traction.console.server import main as console_main

    rc: list = []
    th = threading.Thread(target=lambda: rc.append(console_main(argv)), daemon=True)
    th.start()

    def join(within_s=20.0):
        th.join(within_s)
        assert rc, f"the console's process did not return within {within_s:g} s"
        return rc[0]

    return join


def _run_console(argv, within_s=20.0):
    """``server.main(argv)`` to its end, within ``within_s``: its return code."""
    return _start_console(argv)(within_s)


def _free_port(host="127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def test_the_console_process_relays_rows_events_and_actions_then_ends_cleanly(sigint_kept, caplog):
    """The console's process, run here in-process (``server.main`` on two pipes, as
    ``traction simulate --console`` starts it): its settings first, then "ready" with its
    port; a page gets the welcome, the rows and events the loop writes, and control with the
    token; its action reaches the loop's pipe; the data pipe's end broadcasts "end", closes
    the pages, and the process says its stats and returns 0."""
    import asyncio
    import json
    import os
    import threading

    aiohttp = pytest.importorskip("aiohttp")
    from traction.console.feed import LIVE_COLUMNS, frame

    data_r, data_w = os.pipe()
    act_r, act_w = os.pipe()
    lines = os.fdopen(act_r)
    info = {"feed_hz": 25.0, "run": "unit"}
    port = _free_port()  # the port asked for is the port taken
    os.write(
        data_w,
        frame(("config", {"host": "127.0.0.1", "port": port, "token": "tok", "info": info})),
    )
    got: dict = {}
    caplog.set_level(logging.DEBUG, logger="aiohttp.access")

    def page() -> None:  # the loop's side and one browser page, in a thread of their own
        ready = json.loads(lines.readline())
        got["ready"] = ready

        async def browse():
            url = f"http://127.0.0.1:{ready['port']}"
            async with aiohttp.ClientSession() as session:
                async with session.ws_connect(url + "/ws") as ws:
                    got["welcome"] = json.loads((await ws.receive(timeout=30)).data)
                    row = [float(i) for i in range(len(LIVE_COLUMNS))]
                    os.write(data_w, frame(("events", [(0.5, "supervisor", "speed_scaled", "m")])))
                    os.write(data_w, frame(("row", row, {"phase": "pull"})))
                    got["data"] = json.loads((await ws.receive(timeout=30)).data)
                    await ws.send_str(json.dumps({"type": "hello", "token": "tok"}))
                    got["control"] = json.loads((await ws.receive(timeout=30)).data)
                    await ws.send_str(
                        json.dumps({"type": "action", "action": "pause", "token": "tok"})
                    )
                    got["action"] = json.loads(lines.readline())
                    async with session.get(url + "/state") as r:
                        got["state"] = await r.json()
                    for path in ("/", "/console.js", "/plotly.min.js", "/favicon.ico"):
                        async with session.get(url + path) as r:
                            got[path] = (r.status, await r.read())
                    os.close(data_w)  # the run ends
                    got["end"] = json.loads((await ws.receive(timeout=30)).data)
                    got["closed"] = (await ws.receive(timeout=30)).type
            got["stats"] = json.loads(lines.readline())

        asyncio.run(browse())

    helper = threading.Thread(target=page, daemon=True)
    helper.start()
    assert _run_console([str(data_r), str(act_w)]) == 0
    helper.join(10)
    assert got["ready"] == {"type": "ready", "port": port}
    # the page, its script and plotly's, as files; no icon (204); no access log lines
    from importlib import resources

    from traction.console.server import plotly_js

    static = resources.files("traction.console") / "static"
    assert got["/"] == (200, (static / "index.html").read_bytes())
    assert got["/console.js"] == (200, (static / "console.js").read_bytes())
    assert got["/plotly.min.js"] == (200, plotly_js().read_bytes())
    assert got["/favicon.ico"] == (204, b"")
    assert [r for r in caplog.records if r.name == "aiohttp.access"] == []
    w = got["welcome"]
    assert w["type"] == "welcome" and w["columns"] == list(LIVE_COLUMNS) and w["info"] == info
    assert w["holder"] is None and w["history"] == [] and "abort" in w["actions"]
    d = got["data"]
    assert d["type"] == "data" and d["rows"] == [[float(i) for i in range(len(LIVE_COLUMNS))]]
    assert d["events"] == [
        {"t_s": 0.5, "source": "supervisor", "kind": "speed_scaled", "message": "m"}
    ]
    assert d["status"]["phase"] == "pull" and d["status"]["clients"] == 1
    assert got["control"] == {"type": "control", "holder": w["client"], "you": w["client"]}
    assert got["action"] == {
        "type": "action",
        "kind": "pause",
        "by": f"console:{w['client']}",
        "value": None,
    }
    assert got["state"]["holder"] == f"console:{w['client']}"
    assert got["end"]["type"] == "end" and got["closed"] == aiohttp.WSMsgType.CLOSE
    assert got["end"]["status"]["phase"] == "pull" and got["end"]["status"]["clients"] == 1
    # each message says when it was sent (the page shows the feed's latency from it)
    for m in (d, got["end"]):
        assert abs(m["sent_unix_ms"] - time.time() * 1e3) < 60e3  # a minute's margin
    assert got["stats"] == {"type": "stats", "rows": 1, "dropped": 0}
    import signal

    assert sigint_kept[0] == (signal.SIGINT, signal.SIG_IGN)  # then asyncio.run's own


def test_a_console_process_whose_port_is_taken_says_where_and_ends(sigint_kept):
    import json
    import os

    pytest.importorskip("aiohttp")
    from traction.console.feed import frame

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        data_r, data_w = os.pipe()
        act_r, act_w = os.pipe()
        cfg = {"host": "127.0.0.1", "port": port, "token": "t", "info": {}}
        os.write(data_w, frame(("config", cfg)))
        assert _run_console([str(data_r), str(act_w)]) == 0
    os.close(data_w)
    said = json.loads(os.fdopen(act_r).readline())
    assert said["type"] == "error"
    assert said["message"].startswith(f"cannot listen on 127.0.0.1:{port}: ")


def test_a_slow_page_keeps_the_newest_eight_messages_and_the_rest_are_counted_dropped():
    from traction.console.server import _Client

    server, _ = _server()
    slow, fast = _Client(None, 1), _Client(None, 2)
    server.clients = {1: slow, 2: fast}
    for k in range(10):
        server.broadcast({"type": "n", "k": k})
        if k < 9:  # the fast page reads all but the last
            fast.queue.get_nowait()
    kept = [json.loads(slow.queue.get_nowait())["k"] for _ in range(slow.queue.qsize())]
    assert kept == list(range(2, 10)) and server.dropped == 2
    assert server.status()["dropped"] == 2  # what /state and every status say


def test_a_console_whose_first_frame_is_not_its_settings_says_so_and_fails(sigint_kept):
    import json
    import os

    from traction.console.feed import frame

    data_r, data_w = os.pipe()
    act_r, act_w = os.pipe()
    os.write(data_w, frame(("row", [0.0], {})))
    os.close(data_w)
    assert _run_console([str(data_r), str(act_w)]) == 1
    said = json.loads(os.fdopen(act_r).readline())
    assert said == {
        "type": "error",
        "message": "ConsoleError: the console's first frame must be its settings",
    }


# -- what mutation testing (benchmarks/mutation.py) found unguarded ------------------------


@pytest.mark.parametrize(
    "bound, header, ok",
    [
        ("127.0.0.1", "LOCALHOST.:8765", True),  # case and the root's trailing dot
        ("127.0.0.1", "localhost.", True),
        ("127.0.0.1", "[127.0.0.1x", False),  # no closing bracket: not a loopback name
        ("127.0.0.1", "127.0.0.1:1:2", False),  # two colons without brackets: not a host:port
        ("localhost", "localhost:1", True),  # a console bound by name
        ("localhost", "evil.example:1", False),
        ("[::1]", "[::1]:80", True),  # a bracketed bound address
        ("::1", "[::1]", True),
        ("192.168.1.20", f"{socket.gethostname().upper()}:8765", True),  # this machine's name
        ("192.168.1.20", f"{socket.getfqdn()}.", True),
        ("192.168.1.20", "", False),
        ("0", None, True),  # every interface: no name (no browser's page) too
        ("0", "evil.example", False),  # ... but not another's name
        ("::1", "[::1]]", False),  # after the bracket a port or nothing
        ("::1", "[::1]x]:80", False),
        ("::1", "[::1]:8o", False),
        ("::1", "[::1]:x1", False),
        ("localhost", "127.0.0.1:8765", True),  # bound by name: any loopback name
        ("localhost", "[::1]:1", True),
        ("XEON", "xeon:80", True),  # bound by a name in capitals: the name in any case
    ],
)
def test_the_host_check_normalizes_names_as_a_browser_sends_them(bound, header, ok):
    from traction.console.server import host_allowed

    assert host_allowed(bound, header) is ok


def _server():
    from traction.console.server import Server

    sent = []
    return Server(sent.append, "127.0.0.1", 0, "tok", {"feed_hz": 25.0}), sent


def test_a_page_that_sends_no_object_gets_its_text_quoted_to_60_characters():
    server, sent = _server()
    server.message(Page(1), "x" * 100)
    assert sent[-1]["reason"] == f"not a JSON object: {'x' * 60!r}"
    server.message(Page(1), "[1, 2]")  # JSON, not an object
    assert sent[-1]["reason"] == "not a JSON object: '[1, 2]'" and sent[-1]["value"] is None


def test_hello_claims_control_with_the_token_only_and_release_gives_it_back():
    import json

    server, sent = _server()
    told = []

    class Told(Page):
        def offer(self, msg):
            told.append((self.id, json.loads(msg)))
            return 0

    a, b = Told(1), Told(2)
    server.clients = {1: a, 2: b}
    server.message(a, '{"type": "hello"}')  # a viewer: told who holds control (nobody)
    assert server.holder is None and told == [
        (1, {"type": "control", "holder": None, "you": 1}),
        (2, {"type": "control", "holder": None, "you": 2}),
    ]
    told.clear()
    server.message(a, '{"type": "hello", "token": "nope"}')
    assert server.holder is None and {m["holder"] for _, m in told} == {None}
    told.clear()
    server.message(a, '{"type": "hello", "token": "tok"}')
    assert server.holder == 1 and told == [
        (1, {"type": "control", "holder": 1, "you": 1}),
        (2, {"type": "control", "holder": 1, "you": 2}),
    ]
    server.message(b, '{"type": "release"}')  # not b's to give
    assert server.holder == 1 and sent[-1]["reason"] == "unknown message type 'release'"
    told.clear()
    server.message(a, '{"type": "release"}')
    assert server.holder is None and [m["holder"] for _, m in told] == [None, None]
    assert server.status()["holder"] is None
    server.message(b, '{"type": "action", "action": "pause", "token": "tok", "value": 3}')
    assert sent[-1] == {"type": "action", "kind": "pause", "by": "console:2", "value": 3}
    assert server.status()["holder"] == "console:2"


def test_refusals_are_counted_per_page_per_second_and_odd_values_shortened(monkeypatch):
    import traction.console.server as srv

    now = [100.0]
    monkeypatch.setattr(srv.time, "monotonic", lambda: now[0])
    server, sent = _server()
    for _ in range(7):
        server.refuse("pause", "console:1", None, "why")
    server.refuse("pause", "console:2", None, "why")  # another page: its own count
    assert [m["by"] for m in sent] == ["console:1"] * 5 + ["console:2"]
    now[0] += 0.999  # the same second
    server.refuse("pause", "console:1", None, "why")
    assert len(sent) == 6
    now[0] += 0.001  # a second after the first: logged, with what was hidden
    server.refuse("pause", "console:1", {"a": 1}, "why")
    assert (
        sent[-1]["reason"] == "why (3 more refusals from console:1 not logged, over the rate limit)"
    )
    assert sent[-1]["value"] == "{'a': 1}"
    server.refuse("pause", "console:1", "y" * 100, "why")
    assert sent[-1]["reason"] == "why" and sent[-1]["value"] == "y" * 100  # a string as it is
    server.refuse("pause", "console:1", ["z" * 100], "why")
    assert sent[-1]["value"] == str(["z" * 100])[:80]
    now[0] += 1.0  # a later second: five logged again, whatever the last one counted
    n = len(sent)
    for _ in range(6):
        server.refuse("pause", "console:1", None, "why")
    assert len(sent) == n + 5


def test_accepted_actions_are_counted_per_second(monkeypatch):
    import traction.console.server as srv

    now = [50.0]
    monkeypatch.setattr(srv.time, "monotonic", lambda: now[0])
    server, sent = _server()
    page = Page(1)
    server.clients = {1: page}
    act = '{"type": "action", "action": "pause", "token": "tok", "value": 7}'
    for _ in range(12):
        server.message(page, act)
    assert [m["type"] for m in sent].count("action") == 10
    assert sent[-1] == {
        "type": "refused",
        "kind": "pause",
        "by": "console:1",
        "value": 7,
        "reason": "over 10 actions a second",
    }
    now[0] += 1.0  # the next second: ten more
    for _ in range(11):
        server.message(page, act)
    assert [m["type"] for m in sent[-11:]] == ["action"] * 10 + ["refused"]


def test_the_history_keeps_the_window_and_events_the_last_fifty():
    server, _ = _server()  # 10 s at 25 Hz: 250 rows
    for i in range(60):
        server.on_frame(("events", [(float(i), "s", "k", f"e{i}")]))
    for i in range(300):
        server.on_frame(("row", [float(i)], {}))
    assert len(server._history) == 250 and server._history[0] == [50.0]
    assert [e["message"] for e in server._events] == [f"e{i}" for i in range(10, 60)]
    assert server.rows == 300 and server.dropped == 0
    from traction.console.server import Server

    one = Server(lambda m: None, "127.0.0.1", 0, "t", {"feed_hz": 2.0}, history_s=0.1)
    for i in range(3):
        one.on_frame(("row", [float(i)], {}))
    assert list(one._history) == [[2.0]]  # at least one row, whatever the window


# -- the WebSocket's handler, in-process (aiohttp's test server) ----------------------------


def _on_test_server(server, body):
    """``await body(client, url)`` against ``server.app()`` on aiohttp's test server."""
    import asyncio

    test_utils = pytest.importorskip("aiohttp.test_utils")

    async def go():
        srv = test_utils.TestServer(server.app(), host="127.0.0.1")
        async with test_utils.TestClient(srv) as client:
            return await body(client, f"127.0.0.1:{srv.port}")

    return asyncio.run(go())


@pytest.mark.parametrize(
    "origin, ok",
    [
        (None, True),  # not a browser's page: no Origin
        ("http://{own}", True),
        ("http://evil.example", False),
        ("http://evil.example://{own}", False),  # only ends with the console's address
        ("null", False),  # a file:// page's Origin
    ],
)
def test_the_websocket_takes_the_consoles_own_pages_only(origin, ok):
    aiohttp = pytest.importorskip("aiohttp")
    server, _ = _server()

    async def body(client, own):
        headers = {} if origin is None else {"Origin": origin.format(own=own)}
        try:
            async with client.ws_connect("/ws", headers=headers) as ws:
                return json.loads((await ws.receive(timeout=30)).data)["type"]
        except aiohttp.WSServerHandshakeError as exc:
            return exc.status
        finally:
            async with client.get("/ws", headers={**headers, "Upgrade": "no"}) as r:
                body.text = (r.status, await r.text())

    got = _on_test_server(server, body)
    if ok:
        assert got == "welcome"
    else:
        assert got == 403 and body.text == (403, "the console takes its own pages only")


def test_pages_past_the_cap_are_refused_with_a_reason():
    aiohttp = pytest.importorskip("aiohttp")
    server, _ = _server()
    server.MAX_VIEWERS = 2

    async def body(client, own):
        a = await client.ws_connect("/ws")
        b = await client.ws_connect("/ws")
        with pytest.raises(aiohttp.WSServerHandshakeError) as exc:
            await client.ws_connect("/ws")
        async with client.get("/ws") as r:
            text = (r.status, await r.text())
        await a.close()
        await b.close()
        return exc.value.status, text

    status, text = _on_test_server(server, body)
    assert status == 503 and text == (
        503,
        "the console has 2 pages open already (a page with the token is still taken: /?token=...)",
    )
    # a page that brings no token is a viewer whatever the run's token is
    server.token = "XXXX"
    status, text = _on_test_server(server, body)
    assert status == 503 and text[1].endswith("(a page with the token is still taken: /?token=...)")


def test_idle_viewers_filling_every_page_do_not_lock_out_the_operator():
    """A review: 16 idle pages with no token (each answers the pings, so each stays) took
    every place, and the operator's page, reloaded, got 503: no abort from the page. A page
    that brings the token is still taken (two of them beyond the cap), and takes control; a
    wrong token, or a non-ASCII one (compare_digest raised on it), is refused like none."""
    aiohttp = pytest.importorskip("aiohttp")
    server, _ = _server()
    server.MAX_VIEWERS = 2

    async def body(client, own):
        idle = [await client.ws_connect("/ws") for _ in range(2)]
        for ws in idle:
            await ws.receive()  # the welcome
        refused = []
        for bad in ("nope", "t\u00f6k", ""):
            with pytest.raises(aiohttp.WSServerHandshakeError) as exc:
                await client.ws_connect("/ws", params={"token": bad} if bad else None)
            refused.append(exc.value.status)
        operator = await client.ws_connect("/ws", params={"token": "tok"})
        welcome = await operator.receive_json()
        await operator.send_json({"type": "hello", "token": "tok"})
        control = await operator.receive_json()
        second = await client.ws_connect("/ws", params={"token": "tok"})
        await second.receive_json()
        with pytest.raises(aiohttp.WSServerHandshakeError) as exc:  # a third: the cap holds
            await client.ws_connect("/ws", params={"token": "tok"})
        third = exc.value.status
        async with client.get("/ws", params={"token": "tok"}) as r:  # its reason: no hint
            third_text = await r.text()
        for ws in (*idle, operator, second):
            await ws.close()
        return refused, welcome["type"], control, (third, third_text), server._operators

    refused, welcome, control, third, left = _on_test_server(server, body)
    assert refused == [503, 503, 503] and welcome == "welcome"
    # the operator's third page is told the console is full, without the hint to bring the
    # token it brought
    assert third == (503, "the console has 2 pages open already")
    assert control["type"] == "control" and control["holder"] == control["you"]
    assert left == 0  # the operators' places are given back


def test_a_non_ascii_token_is_refused_not_raised():
    server, sent = _server()
    page = Page(1)
    server.clients = {1: page}
    server.message(page, '{"type": "action", "action": "pause", "token": "t\u00f6k"}')
    assert sent[-1]["type"] == "refused" and "no valid control token" in sent[-1]["reason"]


def test_a_page_that_leaves_lets_go_of_control_and_a_viewer_that_leaves_takes_nothing():
    server, said = _server()
    server.on_frame(("events", [(0.5, "supervisor", "hold", "m")]))

    async def body(client, own):
        a = await client.ws_connect("/ws")
        wa = json.loads((await a.receive()).data)
        await a.send_str(json.dumps({"type": "hello", "token": "tok"}))
        assert json.loads((await a.receive()).data)["holder"] == wa["client"]
        b = await client.ws_connect("/ws")
        wb = json.loads((await b.receive()).data)
        assert wb["holder"] == wa["client"] and wb["status"]["clients"] == 1
        assert wb["events"] == [
            {"t_s": 0.5, "source": "supervisor", "kind": "hold", "message": "m"}
        ]
        await b.send_bytes(b"\x00binary")  # not a page's message: ignored, still connected
        c = await client.ws_connect("/ws")
        await c.receive()
        await c.close()  # a viewer leaves: the holder keeps control
        for _ in range(100):
            if len(server.clients) == 2:
                break
            await asyncio.sleep(0.02)
        kept = (sorted(server.clients), server.holder)
        await a.close()  # the holder leaves: control is free, and the others are told
        told = json.loads((await b.receive()).data)
        left = (sorted(server.clients), server.status()["holder"])
        await b.close()
        return wa["client"], wb["client"], kept, told, left

    import asyncio

    ida, idb, kept, told, left = _on_test_server(server, body)
    assert kept == ([ida, idb], ida)
    assert told == {"type": "control", "holder": None, "you": idb}
    assert left == ([idb], None)


def test_a_message_over_the_size_limit_closes_the_page_and_is_a_refusal(caplog):
    from traction.console.server import MAX_MESSAGE

    server, said = _server()

    async def body(client, own):
        ws = await client.ws_connect("/ws")
        w = json.loads((await ws.receive(timeout=30)).data)
        await ws.send_str("x" * (MAX_MESSAGE + 1))
        while not ws.closed:
            await ws.receive()
        for _ in range(250):  # the server's side of the close, up to 5 s
            if not server.clients:
                break
            await asyncio.sleep(0.02)
        return w["client"], ws.close_code

    import asyncio

    caplog.set_level(logging.ERROR, logger="aiohttp.server")
    cid, code = _on_test_server(server, body)
    assert code == 1009
    assert [r.getMessage() for r in caplog.records if r.name == "aiohttp.server"] == []
    assert said[-1] == {
        "type": "refused",
        "kind": "?",
        "by": f"console:{cid}",
        "value": None,
        "reason": f"a message over {MAX_MESSAGE} bytes",
    }


def test_a_page_that_answers_no_ping_is_closed_within_the_heartbeat():
    server, _ = _server()
    server.HEARTBEAT_S = 0.2  # pinged every 0.2 s, closed when no pong within 0.1 s

    async def body(client, own):
        import asyncio

        ws = await client.ws_connect("/ws", autoping=False)  # a page that is gone
        await ws.receive()
        for _ in range(250):  # up to 5 s (25 heartbeats) on a busy machine
            if not server.clients:
                return True
            await asyncio.sleep(0.02)
        return False

    assert _on_test_server(server, body)


def test_the_console_process_reads_its_pipes_from_argv(monkeypatch, sigint_kept):
    import os
    import sys

    from traction.console.feed import frame

    data_r, data_w = os.pipe()
    act_r, act_w = os.pipe()
    os.write(data_w, frame(("row", [0.0], {})))
    os.close(data_w)
    monkeypatch.setattr(sys, "argv", ["traction.console.server", str(data_r), str(act_w)])
    assert _run_console(None) == 1  # the same refusal of a first frame that is not settings
    assert "first frame must be its settings" in os.fdopen(act_r).readline()


def test_the_addresses_parse_as_written():
    from traction.console.server import parse_address

    assert parse_address("8765") == ("127.0.0.1", 8765)  # this machine only
    assert parse_address("[::1]:8765") == ("::1", 8765)
    assert parse_address("XBOX:80") == ("XBOX", 80)  # a name as it is written
    assert parse_address("0:65535") == ("0", 65535)
    with pytest.raises(ValueError, match=r"the port must be 0\.\.65535"):
        parse_address("65536")


def test_a_missing_plotly_says_how_to_install_it(monkeypatch, tmp_path):
    import sys
    import types

    from traction.console.server import ConsoleError, plotly_js
    from traction.extras import install_hint

    monkeypatch.setitem(sys.modules, "plotly", None)  # not installed
    with pytest.raises(ConsoleError) as exc:
        plotly_js()
    assert str(exc.value) == (
        f"the console needs the plotly package (its JavaScript): {install_hint('console')}"
    )
    fake = types.ModuleType("plotly")
    fake.__file__ = str(tmp_path / "plotly" / "__init__.py")  # a plotly without its bundle
    monkeypatch.setitem(sys.modules, "plotly", fake)
    with pytest.raises(ConsoleError) as exc:
        plotly_js()
    js = tmp_path / "plotly" / "package_data" / "plotly.min.js"
    assert str(exc.value) == f"plotly's JavaScript is missing from the plotly package ({js})"


def test_an_action_refused_for_control_carries_its_value_and_long_names_are_cut_at_40():
    server, sent = _server()
    page = Page(1)
    server.clients = {1: page}
    value = {"Fg_N": 0.4}
    server.message(page, json.dumps({"type": "action", "action": "set_targets", "value": value}))
    assert sent[-1]["value"] == str(value) and sent[-1]["kind"] == "set_targets"
    assert sent[-1]["reason"] == "no valid control token (it is printed on the lab PC's terminal)"
    server.message(page, json.dumps({"type": "a" * 50}))
    assert sent[-1]["reason"] == f"unknown message type {'a' * 40!r}"
    server.message(page, json.dumps({"type": "action", "action": "b" * 50, "token": "tok"}))
    assert sent[-1]["kind"] == "?" + "b" * 40


def test_pages_are_numbered_from_one_and_a_window_is_kept_of_25_hz_without_a_rate():
    from traction.console.server import Server

    server = Server(lambda m: None, "127.0.0.1", 0, "tok", {}, history_s=2.0)
    assert server._history.maxlen == 50  # 2 s at 25 Hz
    assert next(server._ids) == 1


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
def test_the_welcome_has_every_second_row_and_the_last_once(n):
    server, _ = _server()
    for k in range(n):
        server.on_frame(("row", [float(k), 7], {}))
    times = [row[0] for row in server.welcome_history()]
    assert times == sorted(set(list(range(0, n, 2)) + [n - 1]))


def test_the_console_process_listens_on_its_own_address_only(sigint_kept):
    """Bound to 127.0.0.2 (loopback too, on Linux), the console takes no connection on
    127.0.0.1: it listens where it was asked, not on every interface."""
    import os

    pytest.importorskip("aiohttp")
    from traction.console.feed import frame

    try:
        port = _free_port("127.0.0.2")
    except OSError:
        pytest.skip("127.0.0.2 cannot be bound here")
    data_r, data_w = os.pipe()
    act_r, act_w = os.pipe()
    lines = os.fdopen(act_r)
    cfg = {"host": "127.0.0.2", "port": port, "token": "t", "info": {}}
    os.write(data_w, frame(("config", cfg)))
    join = _start_console([str(data_r), str(act_w)])
    try:
        assert json.loads(lines.readline()) == {"type": "ready", "port": port}
        with socket.create_connection(("127.0.0.2", port), timeout=10):
            pass  # its own address: taken
        with pytest.raises(ConnectionRefusedError), socket.socket() as other:
            other.settimeout(10)
            other.connect(("127.0.0.1", port))
    finally:
        os.close(data_w)
    assert join() == 0


def test_a_token_that_cannot_be_encoded_is_refused_not_raised():
    # a lone surrogate (a query string's bytes may decode to one) is no token of ours: the
    # comparison says no, it does not raise out of the handler
    from traction.console.server import _same

    assert _same("t\ud800k", "tok") is False
    assert _same("tok", "tok") is True


def test_a_console_on_every_interface_answers_to_this_machines_full_name(monkeypatch):
    # the machine's full name need not start with its host name (a name of the lab's DNS)
    import traction.console.server as server

    monkeypatch.setattr(socket, "gethostname", lambda: "vm")
    monkeypatch.setattr(socket, "getfqdn", lambda *a: "Lab-PC.example.org")
    assert server.host_allowed("0.0.0.0", "lab-pc.example.org:8765")
    assert server.host_allowed("0.0.0.0", "vm.local")
    assert not server.host_allowed("0.0.0.0", "pc.example.org")
