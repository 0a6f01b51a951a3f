"""Hostile input never hangs, silences or floods the viewer: bad grids are refused by kind and
logged a few times, every task carries on, JSON stays JSON, the Host allow-list holds whatever
the viewer is bound to, and a big picture is never drawn on the event loop."""

from __future__ import annotations

import asyncio
import functools
import http.client
import json
import logging
import math
import socket
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh
from websockets.datastructures import Headers
from websockets.http11 import Request
from websockets.sync.client import connect

from common.door import server_doors
from common.keys import Keys
from common.messages import MAX_CELLS, Grid, encode_grid, encode_scan
from localmap.render import grey_image
from localmap.viewer.server import MAX_VIEW_CELLS, Viewer, ViewerServing
from tests.conftest import Router
from tests.support.frames import decode_grid_frame
from tests.support.messages import _grid
from tests.support.png import decode_png
from tests.support.rig import make_scan

KEYS = Keys("hostile")


def _until(what: str, ok: Callable[[], bool], timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not ok():
        if time.monotonic() > deadline:
            pytest.fail(f"{what}: not within {timeout} s")
        time.sleep(0.01)


class Running:
    """A viewer serving on 127.0.0.1 in this process (its own event loop on a thread)."""

    def __init__(self, session: zenoh.Session, **kw: Any) -> None:
        self.viewer = Viewer(session, KEYS, ViewerServing(port=0, get_timeout=0.2, **kw))
        self._ready = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)
        self._thread.start()
        assert self._ready.wait(15), "the viewer did not start"
        self.hostport = self.viewer.url.removeprefix("http://").rstrip("/")

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        await self.viewer.serve(self._stop, on_ready=lambda _: self._ready.set())

    def get(self, path: str, headers: dict[str, str] | None = None) -> tuple[int, bytes, float]:
        conn = http.client.HTTPConnection(self.hostport, timeout=10)
        t0 = time.monotonic()
        try:
            conn.request("GET", path, headers=headers or {})
            r = conn.getresponse()
            return r.status, r.read(), time.monotonic() - t0
        finally:
            conn.close()

    def close(self) -> None:
        assert self._loop is not None and self._stop is not None
        self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(15)
        assert not self._thread.is_alive()


@pytest.fixture
def running(router: Router, zsession: zenoh.Session) -> Iterator[Running]:
    session = router.client()
    r = Running(session)
    try:
        yield r
    finally:
        r.close()
        session.close()


def _payload(grid: Grid, **changes: Any) -> bytes:
    m = msgpack.unpackb(encode_grid(grid), raw=False)
    for key, value in changes.items():
        if key in ("position", "orientation"):
            m["origin"][key] = value
        elif key == "values":
            m["values"].update(value)
        else:
            m[key] = value
    out = msgpack.packb(m, use_bin_type=True)
    assert isinstance(out, bytes)
    return out


HOSTILE: dict[str, dict[str, Any] | None] = {
    "resolution inf": {"resolution": math.inf},
    "resolution 1e308": {"resolution": 1e308 * 10},
    "origin inf": {"position": [math.inf, 0.0, 0.0]},
    "orientation nan": {"orientation": [0.0, 0.0, math.nan, 1.0]},
    "cell values outside int8": {"values": {"free": 1000}},
    "seq beyond int64": {"seq": 2**63},
    "schema of a megabyte": {"schema": "x" * 1_000_000},
    "not msgpack": None,
}


def _shown_or_refused(running: Running, fast: int) -> bool:
    """A grid shown, or one more refused as too fast than ``fast``."""
    too_fast = running.viewer.faults.rejected.get("grid:too_fast", 0)
    return running.viewer.state.grid is not None or too_fast > fast


def test_2000_malformed_grids_are_counted_and_logged_a_few_times(
    running: Running, zsession: zenoh.Session, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="localmap.viewer")
    good = _grid(6, 5, seq=1)
    payloads = [b"\xc1garbage" if c is None else _payload(good, **c) for c in HOSTILE.values()]
    n = 2000
    pub = zsession.declare_publisher(KEYS.grid, congestion_control=zenoh.CongestionControl.BLOCK)
    for i in range(n):
        pub.put(payloads[i % len(payloads)])
    faults = running.viewer.faults
    _until("every bad grid counted", lambda: sum(faults.rejected.values()) >= n)
    # The flood is past the grid input's rate ceiling (common.door): a good grid right after it
    # may find the door shut, refused unread and counted (too_fast); the next one, once the
    # door has room again, is shown.
    seq, refused = 76, 0
    while True:
        seq += 1
        fast = faults.rejected.get("grid:too_fast", 0)
        pub.put(encode_grid(_grid(6, 5, seq=seq)))
        _until(
            "the good grid shown or refused as too fast",
            functools.partial(_shown_or_refused, running, fast),
        )
        if running.viewer.state.grid is not None:
            break
        refused += 1
        assert refused < 20, "the door never had room again"
    grid = running.viewer.state.grid
    assert grid is not None and grid.seq == seq
    rejected, errors = running.viewer.faults.totals()
    assert sum(rejected.values()) == n + refused and not errors, (rejected, errors, refused)
    assert {"grid:bad_resolution", "grid:non_finite_origin", "grid:bad_values"} <= set(rejected)
    lines = [r.getMessage() for r in caplog.records if r.name == "localmap.viewer"]
    bad = [line for line in lines if "ignored" in line]
    assert 0 < len(bad) <= 20, bad
    assert max(len(line) for line in lines) < 400
    assert not any(r.exc_info for r in caplog.records)
    status, body, _ = running.get("/grid.bin", {"Host": running.hostport})
    assert status == 200 and decode_grid_frame(body).seq == seq


def test_info_frames_stay_json_whatever_a_status_says(
    running: Running, zsession: zenoh.Session
) -> None:
    from common.messages import Status, encode_status

    fields: dict[Any, Any] = {"build_ms_p50": math.inf, "rejected_total": math.nan, 7: "key"}
    evil = Status(role="mapper", stamp_ns=0, state="mapping", fields=fields)
    zsession.put(KEYS.status("mapper"), encode_status(evil))
    zsession.put(KEYS.grid, encode_grid(_grid(4, 3, resolution=1e-300)))
    _until("the tiny grid shown", lambda: running.viewer.state.grid is not None)

    def strict(text: str) -> dict[str, Any]:
        def refuse(name: str) -> None:
            raise AssertionError(f"{name} in an info frame")

        out: dict[str, Any] = json.loads(text, parse_constant=refuse)
        return out

    for _ in range(3):
        status, body, _ = running.get("/info.json", {"Host": running.hostport})
        assert status == 200, body
        assert strict(body.decode())["type"] == "info"
    with connect(f"ws://{running.hostport}/ws") as ws:
        texts = 0
        deadline = time.monotonic() + 10
        while texts < 3 and time.monotonic() < deadline:
            frame = ws.recv(timeout=5)
            if isinstance(frame, str):
                strict(frame)
                texts += 1
        assert texts == 3  # the info task goes on


def test_a_failing_task_is_counted_once_and_the_page_keeps_its_figures(
    running: Running, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    caplog.set_level(logging.DEBUG, logger="localmap.viewer")

    def broken(clients: int = 0) -> dict[str, Any]:
        raise RuntimeError("a bug in the figures")

    monkeypatch.setattr(running.viewer.state, "info", broken)
    for _ in range(5):
        status, body, _ = running.get("/info.json", {"Host": running.hostport})
        assert status == 200 and "cannot show its figures" in body.decode()
    with connect(f"ws://{running.hostport}/ws") as ws:
        first = ws.recv(timeout=5)
        assert isinstance(first, str) and "cannot show" in first
    assert running.viewer.faults.errors["info:RuntimeError"] >= 6
    tracebacks = [r for r in caplog.records if r.exc_info]
    assert len(tracebacks) == 1 and tracebacks[0].levelno == logging.DEBUG


def test_two_host_headers_are_a_400_not_a_traceback(
    running: Running, caplog: pytest.LogCaptureFixture
) -> None:
    host, port = running.hostport.rsplit(":", 1)
    with socket.create_connection((host, int(port)), timeout=5) as s:
        s.sendall(
            f"GET / HTTP/1.1\r\nHost: {running.hostport}\r\nHost: evil.example\r\n\r\n".encode()
        )
        reply = s.recv(4096)
    assert reply.startswith(b"HTTP/1.1 400 "), reply[:80]
    assert not any(r.exc_info for r in caplog.records)
    status, _, _ = running.get("/", {"Host": running.hostport})  # and it carries on
    assert status == 200


def test_a_grid_too_large_to_show_is_refused_and_map_png_stays_quick(
    running: Running, zsession: zenoh.Session
) -> None:
    good = _grid(30, 20, seq=3)
    zsession.put(KEYS.grid, encode_grid(good))
    _until("the good grid", lambda: running.viewer.state.grid is not None)
    side = 4000
    assert side * side <= MAX_CELLS and side * side > MAX_VIEW_CELLS
    huge = _grid(side, side, seq=4, data=np.zeros(side * side, np.int8))
    # 16 MB: a put that may be dropped under load unless it blocks for room
    zsession.put(KEYS.grid, encode_grid(huge), congestion_control=zenoh.CongestionControl.BLOCK)
    _until("the huge grid refused", lambda: "grid:too_large" in running.viewer.faults.rejected)
    status, body, _ = running.get("/map.png", {"Host": running.hostport})
    assert status == 200
    np.testing.assert_array_equal(decode_png(body), grey_image(good))  # not the huge one


def test_an_oversize_payload_on_each_input_is_refused_unread_and_counted(
    running: Running, zsession: zenoh.Session
) -> None:
    """One byte over each input's door (common.door): refused by size (``too_large``, not
    ``not_msgpack``: never decoded), counted by kind and in the loss ledger; the next good grid
    and scan are shown."""
    doors = server_doors(MAX_VIEW_CELLS)
    inputs = {
        "grid": KEYS.grid,
        "costmap": KEYS.costmap,
        "age": KEYS.grid_age,
        "scan": KEYS.scan,
        "status": KEYS.status("mapper"),
    }
    block = zenoh.CongestionControl.BLOCK
    for what, key in inputs.items():
        zsession.put(key, b"\xc1" * (doors[what].max_bytes + 1), congestion_control=block)
    viewer = running.viewer
    kinds = {f"{what}:too_large" for what in inputs}
    _until("every one refused", lambda: kinds <= set(viewer.faults.rejected))
    rejected, errors = viewer.faults.totals()
    assert rejected == dict.fromkeys(kinds, 1) and not errors, rejected
    streams = viewer.streams()
    for what in ("grid", "costmap", "scan"):
        ledger = streams[viewer.keys.stream_of(inputs[what])]
        assert ledger.received == 1 and ledger.lost == {"too_large": 1}, (what, ledger)
    zsession.put(KEYS.grid, encode_grid(_grid(6, 5, seq=9)))
    zsession.put(KEYS.scan, encode_scan(make_scan(3)))
    _until("the good grid and scan", lambda: viewer.state.grid is not None
           and viewer.state.scans_in == 1)  # fmt: skip
    assert viewer.state.grid is not None and viewer.state.grid.seq == 9


def test_map_png_is_drawn_off_the_event_loop(
    running: Running, zsession: zenoh.Session, monkeypatch: pytest.MonkeyPatch
) -> None:
    zsession.put(KEYS.grid, encode_grid(_grid(30, 20, seq=3)))
    _until("a grid", lambda: running.viewer.state.grid is not None)
    drawing, release = threading.Event(), threading.Event()
    real = running.viewer._map_png

    def slow() -> bytes | None:
        drawing.set()
        release.wait(10)
        return real()

    monkeypatch.setattr(running.viewer, "_map_png", slow)
    got: list[int] = []
    t = threading.Thread(
        target=lambda: got.append(running.get("/map.png", {"Host": running.hostport})[0])
    )
    t.start()
    try:
        assert drawing.wait(10)
        status, _, took = running.get("/info.json", {"Host": running.hostport})
        assert status == 200 and took < 1.0  # answered while the picture is being drawn
    finally:
        release.set()
        t.join(10)
    assert got == [200]


# --- exposure: the allow-list holds with any --bind -------------------------------------


def _ask(viewer: Viewer, path: str, headers: list[tuple[str, str]]) -> tuple[int | None, Headers]:
    response = asyncio.run(viewer._http(None, Request(path, Headers(headers))))  # type: ignore[arg-type]
    if response is None:
        return None, Headers()  # the WebSocket handshake would go ahead
    return response.status_code, response.headers


@pytest.mark.parametrize("bind", ["0.0.0.0", "::", "192.168.1.10", "127.0.0.1"])
def test_the_host_allow_list_holds_whatever_the_bind(zsession: zenoh.Session, bind: str) -> None:
    v = Viewer(zsession, KEYS, ViewerServing(bind=bind, allow_hosts=("robot.local",)))
    assert _ask(v, "/", [("Host", "evil.example:8765")])[0] == 421  # DNS rebinding
    assert _ask(v, "/", [("Host", "robot.local.evil.example")])[0] == 421
    assert _ask(v, "/", [])[0] == 400
    for ok in ("localhost:8765", "127.0.0.1:8765", "[::1]:8765", "robot.local:8765", "10.1.2.3"):
        assert _ask(v, "/", [("Host", ok)])[0] == 200, ok
    if bind not in ("0.0.0.0", "::"):
        assert _ask(v, "/", [("Host", f"{bind}:8765")])[0] == 200
    ws = [("Host", "robot.local:8765"), ("Origin", "http://robot.local:8765")]
    assert _ask(v, "/ws", ws)[0] is None
    evil = [("Host", "robot.local:8765"), ("Origin", "http://evil.example:8765")]
    assert _ask(v, "/ws", evil)[0] == 403
    two = [("Host", "localhost"), ("Host", "evil.example")]
    assert _ask(v, "/", two)[0] == 400


def test_the_page_may_talk_only_to_its_own_origin_and_sends_no_referrer(
    zsession: zenoh.Session,
) -> None:
    v = Viewer(zsession, KEYS, ViewerServing(bind="0.0.0.0"))
    status, headers = _ask(v, "/", [("Host", "localhost:8765")])
    assert status == 200
    csp = headers["Content-Security-Policy"]
    assert "connect-src 'self';" in csp and "ws:" not in csp
    assert headers["Referrer-Policy"] == "no-referrer"


def test_allow_host_takes_comma_separated_names() -> None:
    from common.settings import InvalidValue
    from localmap.viewer.hosts import host_names

    assert host_names("robot.local, Robot2.LAN.,10.0.0.7") == (
        "robot.local",
        "robot2.lan",
        "10.0.0.7",
    )
    assert host_names("") == ()
    for bad in ("evil example", "a/b", "x:80"):
        with pytest.raises(InvalidValue):
            host_names(bad)
