"""``localmap foxglove`` against a hostile local user or web page: each break found on
loopback (issue 23) as a test. The front on the public port refuses cross-origin pages as
the web viewer does, caps connections and handshake time, survives running out of
descriptors, bounds what a client that never reads can hold, slows down subscription churn
and lets SIGTERM end the server at once; the transform table is bounded per scanner.

Every wait is on an event (a ready line, a frame, an HTTP answer, a closed socket), with a
deadline; the client is the one of tests/test_foxglove.py, written from the specification.
"""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import signal
import socket
import struct
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from websockets.exceptions import ConnectionClosedError, InvalidStatus
from websockets.sync.client import connect
from websockets.typing import Origin, Subprotocol

from common import messages as msg
from common.door import server_doors
from common.keys import Keys
from common.status import MapperState, MapperStatus, Mount
from localmap.foxglove.bridge import GRID_TOPIC, SCAN_TOPIC, FoxgloveBridge, FoxgloveServing
from localmap.foxglove.costmap_feed import COSTMAP_TOPIC
from localmap.foxglove.limits import IDLE_GRACE, FrontLimits
from tests.conftest import Router, Service, matched_publisher
from tests.support.samples import Samples, decoded
from tests.system.test_foxglove import (
    SUBPROTOCOL,
    WAIT,
    FoxgloveClient,
    Received,
    _eventually,
    _foxglove,
    _grid,
    _named_scan,
    _prefix,
    stamp_ns,
)

EVIL = "http://evil.example"
APP = "https://app.foxglove.dev"
# Runs ARGS with the descriptor limit lowered, as preexec_fn would: setrlimit, then exec.
LOW_FDS = 256
RLIMIT = (
    "import os, resource, sys; "
    f"resource.setrlimit(resource.RLIMIT_NOFILE, ({LOW_FDS}, {LOW_FDS})); "
    "os.execv(sys.argv[1], sys.argv[1:])"
)


@contextlib.contextmanager
def _bridge(router: Router, **serving: Any) -> Iterator[tuple[FoxgloveBridge, str]]:
    session = router.client()
    bridge = FoxgloveBridge(session, Keys(_prefix()), FoxgloveServing(port=0, **serving))
    try:
        yield bridge, bridge.open()
    finally:
        bridge.close()
        session.close()


def _hostport(url: str) -> tuple[str, int]:
    host, port = url.removeprefix("ws://").rsplit(":", 1)
    return host, int(port)


def _request(host: str, origin: str | None) -> bytes:
    lines = [
        "GET / HTTP/1.1",
        f"Host: {host}",
        "Upgrade: websocket",
        "Connection: Upgrade",
        "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==",
        "Sec-WebSocket-Version: 13",
        f"Sec-WebSocket-Protocol: {SUBPROTOCOL}",
    ]
    if origin is not None:
        lines.append(f"Origin: {origin}")
    return ("\r\n".join(lines) + "\r\n\r\n").encode()


def _answer(sock: socket.socket) -> bytes:
    """The server's answer up to the end of its head (or what came before it closed)."""
    sock.settimeout(WAIT)
    got = b""
    while b"\r\n\r\n" not in got:
        chunk = sock.recv(65536)
        if not chunk:
            break
        got += chunk
    return got


def _handshake(url: str, host: str, origin: str | None) -> bytes:
    with socket.create_connection(_hostport(url), timeout=WAIT) as s:
        s.sendall(_request(host, origin))
        return _answer(s).split(b"\r\n", 1)[0]


def _closed(sock: socket.socket) -> bool:
    """True once the server has closed ``sock`` (EOF or reset), waiting up to WAIT."""
    sock.settimeout(WAIT)
    try:
        while sock.recv(65536):
            pass
    except ConnectionResetError:
        return True
    except TimeoutError:
        return False
    return True


# --- cross-origin -------------------------------------------------------------------------------


def test_a_cross_origin_page_is_refused_and_the_foxglove_app_accepted(router: Router) -> None:
    with _bridge(router) as (_, url):
        host, port = _hostport(url)
        # DNS rebinding: the page's own name as Host, and as Origin.
        assert _handshake(url, "evil.example", EVIL).startswith(b"HTTP/1.1 421")
        # A page of another site, addressing the loopback name.
        assert _handshake(url, f"{host}:{port}", EVIL).startswith(b"HTTP/1.1 403")
        assert _handshake(url, f"localhost:{port}", "null").startswith(b"HTTP/1.1 403")
        # The Foxglove web app (the default allow-list), a page of the server itself, and a
        # client that is no browser (no Origin) are let in.
        for origin in (APP, f"http://{host}:{port}", None):
            assert _handshake(url, f"{host}:{port}", origin).startswith(b"HTTP/1.1 101"), origin
        with connect(
            url, subprotocols=[Subprotocol(SUBPROTOCOL)], origin=Origin(APP), open_timeout=WAIT
        ) as ws:
            assert json.loads(ws.recv(timeout=WAIT))["op"] == "serverInfo"


def test_allow_origin_replaces_the_default(router: Router, spawn: type[Service]) -> None:
    mine, lab = "https://studio.example:8443", "http://lab.example"
    allow = ["--allow-origin", mine, "--allow-origin", lab]  # repeatable
    fox, url = _foxglove(spawn, router, _prefix(), "--port", "0", *allow)
    host, port = _hostport(url)
    for origin in (mine, lab):
        assert _handshake(url, f"{host}:{port}", origin).startswith(b"HTTP/1.1 101"), origin
    assert _handshake(url, f"{host}:{port}", APP).startswith(b"HTTP/1.1 403")
    fox.wait_for(r"client \S+ refused \(403 cross-origin WebSocket refused\).*app\.foxglove")
    with pytest.raises(InvalidStatus) as e, connect(url, origin=Origin(EVIL), open_timeout=WAIT):
        pass
    assert e.value.response.status_code == 403
    bad = spawn(["-m", "localmap.foxglove", *router.client_args, "--allow-origin", "evil"])
    bad.wait_for(r"error: .*'evil' is not an origin")
    assert bad.proc is not None and bad.proc.wait(WAIT) == 2


# --- connections: the cap, the handshake timeout, running out of descriptors --------------------


def test_connections_are_capped_and_a_silent_one_is_closed(router: Router) -> None:
    limits = FrontLimits(max_clients=4, handshake_timeout=1.0)
    with _bridge(router, limits=limits) as (_, url), contextlib.ExitStack() as stack:
        idle = [stack.enter_context(socket.create_connection(_hostport(url))) for _ in range(4)]
        extra = stack.enter_context(socket.create_connection(_hostport(url)))
        assert _answer(extra).startswith(b"HTTP/1.1 503")  # the fifth: refused at once
        for s in idle:  # the four that never send a handshake are closed after its timeout
            assert _closed(s)
        with FoxgloveClient(url) as c:  # and the server serves again
            c.until(lambda: c.server_info is not None, "serverInfo")


def test_at_the_cap_a_new_client_takes_the_place_of_the_longest_idle_one(router: Router) -> None:
    """Clients that complete the handshake and subscribe to nothing cannot lock everyone out:
    at the cap, a new client lets go of the one idle the longest (past the grace), while a
    client that holds a subscription keeps its place and its grids; with none idle, 503."""
    limits = FrontLimits(max_clients=4, idle_grace=0.3)
    with _bridge(router, limits=limits) as (bridge, url), contextlib.ExitStack() as stack:
        front = bridge.front
        assert front is not None
        busy = stack.enter_context(FoxgloveClient(url))
        busy.subscribe("/local_map")
        _eventually(lambda: bridge._listener.subscribed >= 1, "the subscription")
        idle = []
        for _ in range(3):  # handshake done, subscribed to nothing: one after the other
            c = stack.enter_context(FoxgloveClient(url))
            c.until(lambda c=c: c.server_info is not None, "serverInfo")  # type: ignore[misc]
            idle.append(c)
        assert front.clients() == 4

        def idle_past_grace() -> bool:  # the front's own clock: three idle past the grace
            now = time.monotonic()
            since = [c.idle_since for c in list(front._relayed.values())]
            return sum(t is not None and now - t >= limits.idle_grace for t in since) == 3

        _eventually(idle_past_grace, "three clients idle past the grace")
        with FoxgloveClient(url) as new:  # the fifth: served, the oldest idle one let go
            new.subscribe("/local_map")
            _eventually(lambda: bridge._listener.subscribed >= 2, "the new subscription")
            bridge._take_grid(_grid(1))
            assert next(r for r in new.messages() if r.topic == "/local_map")
            assert next(r for r in busy.messages() if r.topic == "/local_map")
            assert front.counts.get("let_go:idle") == 1
            with pytest.raises(Exception):  # noqa: B017  (the oldest idle one is closed)
                idle[0].until(lambda: False, "its close", timeout=WAIT)
        assert "refused:cap" not in front.counts


def _flood_costmaps(session: zenoh.Session, key: str, stop: threading.Event) -> None:
    """A valid-looking 2048 x 2048 Grid v1 on ``key`` ten times a second until ``stop``."""
    side = 2048
    data = np.zeros(side * side, np.int8)
    data[::97] = 100
    pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    seq = 0
    try:
        while not stop.wait(0.1):  # the pace of a mapper's costmap, not a synchronisation
            seq += 1
            big = replace(_grid(seq), width=side, height=side, data=data, stamp_ns=time.time_ns())
            pub.put(msg.encode_grid(big))
    finally:
        pub.undeclare()


def _served_in_window(
    client: FoxgloveClient, grids: Samples[msg.Grid], scans: Samples[msg.Scan], n: int
) -> dict[str, tuple[int, int]]:
    """Of the next ``n`` grids the mapper publishes and the scans meanwhile (as the test's own
    subscription saw them), how many the client got, by topic: (served, published)."""
    g0, s0 = grids.mark(), scans.mark()
    got: dict[str, set[int]] = {GRID_TOPIC: set(), SCAN_TOPIC: set(), COSTMAP_TOPIC: set()}
    window: dict[str, set[int]] | None = None
    for r in client.messages(timeout=WAIT + n / 5):
        got[r.topic].add(stamp_ns(r.message.timestamp))
        if window is None and len(grids.values(g0)) >= n:  # the window closes
            window = {
                GRID_TOPIC: {g.stamp_ns for g in grids.values(g0)[:n]},
                SCAN_TOPIC: {s.stamp_ns for s in scans.values(s0)},
            }
        if window is not None and all(  # and the client has had what came before its end
            max(got[t], default=0) >= max(window[t]) for t in window
        ):
            break
    assert window is not None, f"the mapper published {len(grids.values(g0))} grids"
    return {t: (len(sent & got[t]), len(sent)) for t, sent in window.items()}


def test_sixteen_idle_clients_and_a_costmap_flood_leave_a_new_client_its_rates(
    tmp_path: Path, router: Router, spawn: type[Service], zsession: zenoh.Session
) -> None:
    """The demo's pipeline (the emulated Hokuyo, the scanner, the mapper, ``localmap
    foxglove`` at its defaults); sixteen clients hold every place, subscribed to nothing: a
    seventeenth takes the place of the longest idle one and subscribes to the grid and the
    scan. Then a 2048 x 2048 costmap floods ten times a second: of the grids and scans the
    services publish, counted by the test's own subscription, the client gets as many as in a
    window before the flood, give or take a tenth (issue 35: 2.3 of 10 grids a second, 2 of
    10 scans)."""
    prefix = _prefix()
    keys = Keys(prefix)
    link = tmp_path / "hokuyo"
    spawn(["-m", "scanner_service.emulator", "--link", str(link)]).wait_for(r"emulator ready")
    zen = [*router.client_args, "--prefix", prefix]
    spawn(["-m", "mapper_service", *zen]).wait_for("mapper ready")
    spawn(["-m", "scanner_service", "--port", str(link), *zen]).wait_for(r"scanner ready")
    fox, url = _foxglove(spawn, router, prefix, "--port", "0")
    grids = Samples(zsession, keys.grid, decoded(msg.decode_grid))
    scans = Samples(zsession, keys.scan, decoded(msg.decode_scan))
    stop = threading.Event()
    flood = threading.Thread(target=_flood_costmaps, args=(zsession, keys.costmap, stop))
    with contextlib.ExitStack() as stack:
        stack.callback(grids.close)
        stack.callback(scans.close)
        for _ in range(16):  # the default --max-clients, each done with its handshake
            c = stack.enter_context(FoxgloveClient(url))
            c.until(lambda c=c: c.server_info is not None, "serverInfo")  # type: ignore[misc]
        # A seventeenth is refused (503) until the longest idle one has been idle for the
        # documented grace, then let in in its place: asked until the server says so. (It
        # leaves at once, so the client below takes the place it made.)
        deadline = time.monotonic() + IDLE_GRACE + WAIT
        host, port = _hostport(url)
        while True:
            with socket.create_connection((host, port), timeout=WAIT) as s:
                s.sendall(_request(f"{host}:{port}", None))
                answer = _answer(s)
            if answer.startswith(b"HTTP/1.1 101"):
                break
            assert answer.startswith(b"HTTP/1.1 503"), answer[:80]
            assert time.monotonic() < deadline, "no idle client was let go"
            stop.wait(0.1)  # (between asks)
        fox.wait_for("let go for a new one")
        # Into the place it left, once the front has seen it leave: until then the cap holds,
        # and unless another client has passed the grace (their handshakes spread over seconds
        # on a loaded machine) the new one is refused (503, or the socket closed on it).
        deadline = time.monotonic() + WAIT
        while True:
            try:
                new = stack.enter_context(FoxgloveClient(url))
                break
            except (InvalidStatus, ConnectionClosedError, ConnectionResetError):
                assert time.monotonic() < deadline, "the place the asker left was never freed"
                stop.wait(0.1)
        new.subscribe(GRID_TOPIC, SCAN_TOPIC)
        first = {GRID_TOPIC: False, SCAN_TOPIC: False}
        for r in new.messages():  # both flowing: the windows may start
            first[r.topic] = True
            if all(first.values()):
                break
        n = 40  # the mapper's grids in a window: 4 s at the demo's 10 Hz
        quiet = _served_in_window(new, grids, scans, n)
        flood.start()
        stack.callback(flood.join)
        stack.callback(stop.set)
        fox.wait_for("the mapper publishes a costmap")  # the bridge took the flood's first
        flooded = _served_in_window(new, grids, scans, n)
        stop.set()
        flood.join()
        for topic, (served, sent) in flooded.items():
            assert served / sent >= 0.9 * quiet[topic][0] / quiet[topic][1], (quiet, flooded)


def _connect_and_reset(url: str) -> None:
    """A client that completes its handshake, then ends its connection with a TCP reset
    (SO_LINGER 0), not a close handshake."""
    host, port = _hostport(url)
    with socket.create_connection((host, port), timeout=WAIT) as s:
        s.sendall(_request(f"{host}:{port}", None))
        assert _answer(s).startswith(b"HTTP/1.1 101"), "the handshake"
        s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))


def test_clients_that_reset_their_connection_are_an_info_line_now_and_then(
    router: Router, caplog: pytest.LogCaptureFixture
) -> None:
    """Twenty clients that reset their connection once connected: counted, one INFO line
    (rate limited), no warning nor error from the bridge or the SDK; the server serves on."""
    caplog.set_level(logging.INFO)
    with _bridge(router) as (bridge, url):
        front = bridge.front
        assert front is not None
        n = 20
        for i in range(n):
            _connect_and_reset(url)
            _eventually(lambda i=i: front.counts.get("reset", 0) == i + 1, "the reset counted")  # type: ignore[misc]
        lines = [r for r in caplog.records if "reset its connection" in r.getMessage()]
        assert len(lines) == 1 and lines[0].levelno == logging.INFO, lines
        loud = [r for r in caplog.records if r.levelno >= logging.WARNING]
        assert not loud, [r.getMessage() for r in loud]
        with FoxgloveClient(url) as c:
            c.subscribe("/local_map")
            _eventually(lambda: bridge._listener.subscribed >= 1, "the subscription")
            bridge._take_grid(_grid(3))
            assert next(r for r in c.messages() if r.topic == "/local_map")


def test_running_out_of_descriptors_refuses_then_recovers(
    router: Router, spawn: type[Service]
) -> None:
    """Under a lowered RLIMIT_NOFILE, with a cap above it, idle connections exhaust the
    process's descriptors: the listener refuses (closes) new ones, says so once, and serves
    again once they are closed."""
    prefix = _prefix()
    args = ["-m", "localmap.foxglove", *router.client_args, "--prefix", prefix, "--port", "0"]
    args += ["--max-clients", "4000", "--handshake-timeout", "600"]
    fox = Service(args, prefix=[sys.executable, "-c", RLIMIT], name="foxglove (few fds)")
    try:
        url = fox.wait_for(r"foxglove ready: (ws://\S+)").group(1)
        with contextlib.ExitStack() as stack:
            held = []
            while not any("out of file descriptors" in x for x in fox.lines):
                held.append(stack.enter_context(socket.create_connection(_hostport(url))))
                assert len(held) <= 2 * LOW_FDS, "the descriptors never ran out"
            # Exhausted: a new connection is closed, not left hanging in the kernel's queue.
            late = stack.enter_context(socket.create_connection(_hostport(url)))
            assert _closed(late), fox.output()
        fds = Path(f"/proc/{fox.pid}/fd")
        _eventually(lambda: len(list(fds.iterdir())) < LOW_FDS // 2, "the descriptors freed")
        with FoxgloveClient(url) as c:
            c.until(lambda: c.server_info is not None, "serverInfo")
        fox.wait_for(r"descriptors available again")
        assert sum("out of file descriptors" in x for x in fox.lines) == 1, fox.output()
        assert not fox.exited()
    finally:
        fox.stop()


def _listening_ports(pid: int) -> set[tuple[str, int]]:
    """The (address, port) pairs process ``pid`` listens on (IPv4)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        with contextlib.suppress(OSError):
            link = fd.readlink().name
            if link.startswith("socket:["):
                inodes.add(link[8:-1])
    out = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        f = line.split()
        if f[3] == "0A" and f[9] in inodes:  # TCP_LISTEN, one of its sockets
            addr, port = f[1].split(":")
            out.add((".".join(str(b) for b in reversed(bytes.fromhex(addr))), int(port, 16)))
    return out


def test_a_flood_on_the_sdks_own_port_does_not_end_the_service(
    router: Router, spawn: type[Service]
) -> None:
    """The SDK's server ends its accept loop when the process runs out of descriptors. A local
    user who finds its private port and floods it kills that listener; the front then starts
    a new SDK server, and clients get served again."""
    prefix = _prefix()
    args = ["-m", "localmap.foxglove", *router.client_args, "--prefix", prefix, "--port", "0"]
    fox = Service(args, prefix=[sys.executable, "-c", RLIMIT], name="foxglove (few fds)")
    try:
        url = fox.wait_for(r"foxglove ready: (ws://\S+)").group(1)
        public = _hostport(url)
        (private,) = [a for a in _listening_ports(fox.pid) if a != public and a[0] != "0.0.0.0"]
        assert private[0].startswith("127.") and private[0] != "127.0.0.1", private
        with contextlib.ExitStack() as stack:
            for _ in range(2 * LOW_FDS):
                try:
                    stack.enter_context(socket.create_connection(private))
                except ConnectionRefusedError:  # the SDK's listener has died
                    break
                except ConnectionResetError:  # one it took and dropped (no descriptor)
                    continue
            assert private not in _listening_ports(fox.pid), "the flood never ended its listener"
        with FoxgloveClient(url) as c:
            c.until(lambda: c.server_info is not None, "serverInfo")
        fox.wait_for(r"the SDK's server stopped accepting; started a new one")
        assert not fox.exited()
    finally:
        fox.stop()


# --- a client that never reads ------------------------------------------------------------------


def _silent_subscriber(url: str, topic_id: int) -> socket.socket:
    """A client that subscribes to channel ``topic_id`` and then never reads."""
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect(_hostport(url))
    host, port = _hostport(url)
    s.sendall(_request(f"{host}:{port}", None))
    assert _answer(s).startswith(b"HTTP/1.1 101")
    sub = json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": topic_id}]})
    payload = sub.encode()
    mask = b"\x00\x00\x00\x00"  # a client's frames are masked; a zero mask keeps the bytes
    s.sendall(bytes([0x81, 0x80 | len(payload)]) + mask + payload)
    return s


def _big_grid(seq: int) -> Any:
    g = _grid(seq)
    return replace(g, width=300, height=300, data=np.zeros(300 * 300, np.int8))


def _until_stamp(client: FoxgloveClient, stamp: int) -> Received:
    """The message stamped ``stamp`` (a resend of an older one may come first)."""
    for r in client.messages():
        if stamp_ns(r.message.timestamp) == stamp:
            return r
    pytest.fail(f"no message stamped {stamp}")


def test_a_client_that_never_reads_holds_a_bounded_queue(router: Router) -> None:
    limit = 256 * 1024
    limits = FrontLimits(send_buffer=limit, send_stall=1.0)
    with _bridge(router, limits=limits) as (bridge, url):
        with FoxgloveClient(url) as reader:
            reader.subscribe("/local_map")
            silent = [_silent_subscriber(url, reader.channels["/local_map"].id) for _ in range(6)]
            _eventually(lambda: bridge._listener.subscribed >= 7, "the subscriptions")
            n = 60
            for seq in range(n):
                bridge._take_grid(_big_grid(seq))
                # the reading client gets each one: the silent ones do not hold it back
                got = _until_stamp(reader, _big_grid(seq).stamp_ns)
            queued, dropped = bridge.front.queued() if bridge.front else (0, 0)
            grid_frame = got.size + 64
            assert queued <= len(silent) * (limit + grid_frame), queued
            assert dropped > 0  # the oldest went, for the silent clients only
            # and once they have taken nothing for send_stall, they are let go
            assert bridge.front is not None
            front = bridge.front
            _eventually(lambda: front.counts.get("too_slow", 0) == len(silent), "disconnection")
            for s in silent:
                assert _closed(s)
                s.close()
            assert front.queued()[0] == 0  # nothing held once they are gone
            bridge._take_grid(_big_grid(n))  # and the reader is served as ever
            _until_stamp(reader, _big_grid(n).stamp_ns)


def test_every_scanner_slot_changing_at_once_keeps_the_clients(router: Router) -> None:
    """The largest burst of control messages the bridge makes: each of the scanner slots'
    channels withdrawn and another advertised in one go, and the banner. The SDK disconnects a
    client whose control queue fills; its queue (BACKLOG) holds the burst, so every client
    keeps its connection and sees each change (with the queue at 8, as it was, nine new
    scanners at once disconnected every client)."""
    from foxglove.channels import LaserScanChannel
    from foxglove.websocket import StatusLevel

    from localmap.foxglove.sdk_server import CONTROL_BURST

    slots = (CONTROL_BURST - 1) // 2

    def advertised(c: FoxgloveClient, kind: str) -> bool:
        return all(f"/scan/{kind}{i}" in c.channels for i in range(slots))

    def burst_seen(c: FoxgloveClient) -> bool:
        told = any(s["message"] == "burst" for s in c.statuses)
        return len(c.withdrawn) == slots and advertised(c, "new") and told

    with _bridge(router) as (bridge, url):
        with FoxgloveClient(url) as a, FoxgloveClient(url) as b:
            old = [LaserScanChannel(f"/scan/old{i}", context=bridge.context) for i in range(slots)]
            for c in (a, b):
                c.until(functools.partial(advertised, c, "old"), "the old channels")
            # the burst, faster than any scanner can cause it
            for ch in old:
                ch.close()
            new = [LaserScanChannel(f"/scan/new{i}", context=bridge.context) for i in range(slots)]
            assert bridge.server is not None
            bridge.server.publish_status("burst", StatusLevel.Info, id="burst")
            for c in (a, b):
                c.until(functools.partial(burst_seen, c), "every change of the burst")
                assert c.withdrawn == {f"/scan/old{i}" for i in range(slots)}
                assert not any("backlog" in s["message"] for s in c.statuses)
            assert bridge.front is not None
            assert "closed_by_sdk" not in bridge.front.counts
            del new


def test_a_client_the_sdk_gives_up_is_told_and_counted(
    router: Router, caplog: pytest.LogCaptureFixture
) -> None:
    """When the SDK's control queue does fill (made small here: a queue of 2, and a burst of
    64 channels made faster than the SDK sends them), the SDK says why and closes the
    connection; the front passes both on, counts the client as let go (``closed_by_sdk``, in
    the summary's ``let go``) and logs it once."""
    from foxglove.channels import LaserScanChannel
    from websockets.exceptions import ConnectionClosed

    with _bridge(router, backlog=2) as (bridge, url):
        assert bridge.front is not None
        front = bridge.front
        with FoxgloveClient(url) as c:
            c.until(lambda: "/local_map" in c.channels, "the advertisements")
            burst = [LaserScanChannel(f"/scan/b{i}", context=bridge.context) for i in range(64)]
            with pytest.raises(ConnectionClosed):
                c.until(lambda: False, "the close", timeout=WAIT)
            assert any("backlog" in s["message"] for s in c.statuses), c.statuses
        _eventually(lambda: front.counts.get("closed_by_sdk") == 1, "the count")
        assert "let go 1" in bridge.summary()
        said = [r for r in caplog.records if "disconnected by the SDK's server" in r.message]
        assert len(said) == 1 and said[0].levelno == logging.WARNING
        with FoxgloveClient(url) as again:  # the next client is served as ever
            again.until(lambda: "/scan/b63" in again.channels, "the advertisements")
        assert front.counts.get("closed_by_sdk") == 1
        del burst


def test_sigterm_ends_it_at_once_whatever_the_clients_do(
    router: Router, spawn: type[Service], zsession: zenoh.Session
) -> None:
    for sig in (signal.SIGTERM, signal.SIGINT):
        prefix = _prefix()
        fox, url = _foxglove(spawn, router, prefix, "--port", "0")
        pub = matched_publisher(zsession, Keys(prefix).grid, wait=WAIT)
        with FoxgloveClient(url) as reader:
            reader.subscribe("/local_map")
            silent = _silent_subscriber(url, reader.channels["/local_map"].id)
            fox.wait_for(r"client \d+ subscribed to /local_map")
            for seq in range(40):  # 18 MB the silent client never takes
                pub.put(msg.encode_grid(_big_grid(seq)))
            last = _big_grid(39).stamp_ns
            for r in reader.messages():
                if r.topic == "/local_map" and stamp_ns(r.message.timestamp) == last:
                    break
            assert fox.proc is not None
            fox.proc.send_signal(sig)
            t0 = time.monotonic()
            assert fox.proc.wait(WAIT) == 0
            assert time.monotonic() - t0 < 2.0, f"{sig.name} took {time.monotonic() - t0:.1f} s"
            silent.close()
        pub.undeclare()


# --- amplification ------------------------------------------------------------------------------


def test_subscription_churn_is_slowed_and_costs_others_little(
    router: Router, caplog: pytest.LogCaptureFixture
) -> None:
    """One client subscribes and unsubscribes as fast as it can: the front lets its
    (un)subscriptions through at the bucket's rate, logs that once, and another client gets
    at most one extra grid a second (the resend of the latest grid to each new subscriber)."""
    limits = FrontLimits(sub_rate=40.0, sub_burst=20)
    caplog.set_level(logging.INFO, logger="localmap.foxglove")
    with _bridge(router, limits=limits) as (bridge, url), FoxgloveClient(url) as other:
        other.subscribe("/local_map")
        bridge._take_grid(_grid(1))
        next(r for r in other.messages() if r.topic == "/local_map")
        grids = []
        done = threading.Event()

        def count() -> None:
            with contextlib.suppress(Exception):
                for r in other.messages():
                    grids.append(r)
                    if done.is_set():
                        return

        threading.Thread(target=count, daemon=True).start()
        with FoxgloveClient(url) as churn:
            churn.until(lambda: "/local_map" in churn.channels, "advertisement")
            cid = churn.channels["/local_map"].id
            t0 = time.monotonic()

            def flood() -> None:
                with contextlib.suppress(Exception):
                    for i in range(5000):
                        sub = [{"id": i + 1, "channelId": cid}]
                        churn.ws.send(json.dumps({"op": "subscribe", "subscriptions": sub}))
                        churn.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [i + 1]}))

            threading.Thread(target=flood, daemon=True).start()
            target = 60  # subscriptions to reach: 120 (un)subscriptions, 20 of them at once
            _eventually(lambda: bridge._listener.subscribed >= target + 1, "the churn")
            elapsed = time.monotonic() - t0
            subscribed = bridge._listener.subscribed - 1
            done.set()
            extra = len(grids)
            records = [r.getMessage() for r in caplog.records]
            churn.ws.socket.shutdown(socket.SHUT_RDWR)  # its close frame would wait its turn
        assert elapsed >= (2 * target - limits.sub_burst) / limits.sub_rate * 0.9, elapsed
        assert subscribed <= (limits.sub_burst + limits.sub_rate * elapsed) / 2 + 2
        assert extra <= elapsed + 2, (extra, elapsed)  # at most one resend a second
    assert sum("slowed down" in r for r in records) == 1  # logged once
    lines = sum("subscribed to /local_map" in r for r in records)
    assert lines <= 2 * (elapsed / 10 + 2), lines  # a line per topic per 10 s


def test_a_frame_id_flood_keeps_the_transform_table_and_first_tf_small(
    router: Router, zsession: zenoh.Session
) -> None:
    keys = Keys(_prefix())
    session = router.client()
    bridge = FoxgloveBridge(session, keys, FoxgloveServing(port=0))
    status = MapperStatus(state=MapperState.MAPPING, mount=Mount(x=0.2, y=0.0, yaw=0.0))
    try:
        url = bridge.open()
        status_pub = matched_publisher(zsession, keys.status("mapper"), wait=WAIT)
        grid_pub = matched_publisher(zsession, keys.grid, wait=WAIT)
        scan_pub = matched_publisher(zsession, keys.scan, wait=WAIT)
        with FoxgloveClient(url) as c:
            status_pub.put(msg.encode_status(status.to_status(time.time_ns())))
            grid_pub.put(msg.encode_grid(replace(_grid(1), frame_id="base_link")))
            c.subscribe("/local_map", "/tf")
            next(r for r in c.messages() if r.topic == "/local_map")
            _eventually(lambda: bridge._mount is not None, "the mapper's mount")
            n = 3000
            stamp = 1_700_000_000_000_000_000
            for i in range(n):  # a new frame on every scan
                scan_pub.put(msg.encode_scan(_named_scan(f"frame{i}", stamp + i)))
            for r in c.messages():
                if r.topic == "/tf" and r.message.transforms[0].child_frame_id == f"frame{n - 1}":
                    break
            else:
                pytest.fail("the last scan's transform never came")
            assert len(bridge._tf) <= 2
            scan_pub.put(msg.encode_scan(_named_scan("x" * 300, stamp + n)))  # over FRAME_ID_MAX
            c.until(lambda: any("scan:frame_id" in s["message"] for s in c.statuses), "refusal")
        with FoxgloveClient(url) as late:  # a new /tf subscriber: what is known, in one message
            late.subscribe("/tf")
            first = next(r for r in late.messages() if r.topic == "/tf")
            children = {t.child_frame_id for t in first.message.transforms}
            assert f"frame{n - 1}" in children  # the newest frame, and at most one more
            assert len(children) <= 2, children
            assert first.size < 1024
        bridge.forget_scanner("")  # a scanner's frames go with it
        assert len(bridge._tf) == 0
        for pub in (status_pub, grid_pub, scan_pub):
            pub.undeclare()
    finally:
        bridge.close()
        session.close()


def test_an_oversize_payload_on_each_input_is_refused_unread_and_counted(
    router: Router, zsession: zenoh.Session
) -> None:
    """One byte over each input's door (common.door, for the cells the bridge serves): refused
    by size (``too_large``, not ``not_msgpack``: never decoded), counted by kind and in the
    loss ledger; the next good grid is served."""
    with _bridge(router) as (bridge, url):
        keys = bridge.keys
        inputs = {
            "grid": keys.grid,
            "costmap": keys.costmap,
            "scan": keys.scan,
            "status": keys.status("mapper"),
        }
        doors = server_doors(bridge._max_cells)
        pubs = {  # (blocking: the test's own puts, megabytes each, are not to be dropped)
            what: matched_publisher(zsession, key, wait=WAIT, block=True)
            for what, key in inputs.items()
        }
        for what, pub in pubs.items():
            pub.put(b"\xc1" * (doors[what].max_bytes + 1))
        kinds = {f"{what}:too_large" for what in inputs}
        _eventually(lambda: kinds <= set(bridge.counts.rejected), "every one refused")
        assert bridge.counts.rejected == dict.fromkeys(kinds, 1), bridge.counts.rejected
        assert not bridge.counts.errors
        streams = bridge.streams()
        for what in ("grid", "costmap", "scan"):
            ledger = streams[keys.stream_of(inputs[what])]
            assert ledger.received == 1 and ledger.lost == {"too_large": 1}, (what, ledger)
        with FoxgloveClient(url) as c:
            c.subscribe("/local_map")
            _eventually(lambda: bridge._listener.subscribed >= 1, "the subscription")
            pubs["grid"].put(msg.encode_grid(_grid(5)))
            got = next(r for r in c.messages() if r.topic == "/local_map")
            assert stamp_ns(got.message.timestamp) == _grid(5).stamp_ns
        for pub in pubs.values():
            pub.undeclare()


def test_the_front_s_flags_resolve_as_every_setting(tmp_path: Path) -> None:
    """--allow-origin repeats (or takes commas, or a TOML list); the limits reach the front."""
    from common.settings import resolve
    from localmap.foxglove.__main__ import COMMAND

    def settings(*argv: str, env: dict[str, str] | None = None) -> dict[str, Any]:
        ns = COMMAND.parser().parse_args(list(argv))
        return resolve(ns, COMMAND.options, section="foxglove", env=env or {})

    assert settings()["allow_origin"] == (APP,)
    two = ("https://a.example", "http://b.example:8080")
    assert settings("--allow-origin", two[0], "--allow-origin", two[1])["allow_origin"] == two
    assert settings(env={"LOCALMAP_ALLOW_ORIGIN": ",".join(two)})["allow_origin"] == two
    toml = tmp_path / "s.toml"
    toml.write_text(f"[foxglove]\nallow_origin = {json.dumps(list(two))}\nmax_clients = 3\n")
    got = settings("--settings", str(toml), "--send-buffer", "0.25", "--handshake-timeout", "2")
    assert (got["allow_origin"], got["max_clients"]) == (two, 3)
    assert (got["send_buffer"], got["handshake_timeout"]) == (0.25, 2.0)
