"""``localmap foxglove`` judged by a Foxglove WebSocket client written here from the protocol's
specification (in the public foxglove/ws-protocol repository), not by the SDK that serves it:
JSON text frames (serverInfo, advertise, status, subscribe), binary Message Data frames
(opcode 0x01, uint32 subscription id, uint64 receive time, little-endian, then the payload),
and protobuf payloads decoded with the google.protobuf runtime from the FileDescriptorSet
each channel advertises. The SDK speaks subprotocol ``foxglove.sdk.v1`` (it answers the older
``foxglove.websocket.v1`` with HTTP 400, checked below).

The services run as in the other end-to-end tests: the emulator, the scanner and the mapper
on a loopback router with scouting off; every wait is on an event (a ready line, a frame, a
sample), with a deadline.
"""

from __future__ import annotations

import base64
import contextlib
import itertools
import json
import math
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.exceptions import InvalidStatus
from websockets.sync.client import ClientConnection, connect
from websockets.typing import Subprotocol

from common.keys import Keys
from common.messages import (
    Grid,
    Scan,
    decode_grid,
    decode_scan,
    encode_grid,
    encode_scan,
    encode_status,
)
from tests.conftest import ROOT, Router, Service, matched_publisher
from tests.support.samples import Samples, decoded

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01
HEADER = struct.Struct("<BIQ")  # opcode, subscription id, receive time (ns)
NS = 1_000_000_000
WAIT = 20.0  # s, the longest any one event may take

_prefixes = itertools.count()


def _prefix() -> str:
    return f"fox{next(_prefixes)}x{time.monotonic_ns() % 100000}"


# --- the client, from the specification ---------------------------------------------------------


def message_class(schema_name: str, schema_b64: str) -> Any:
    """The protobuf class of ``schema_name`` from an advertised base64 FileDescriptorSet."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    pending, added = list(fds.file), set[str]()
    while pending:  # add each file after the files it imports
        ready = [f for f in pending if set(f.dependency) <= added]
        assert ready, f"unresolvable imports in the schema of {schema_name}"
        for f in ready:
            pool.Add(f)
            added.add(f.name)
            pending.remove(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


@dataclass
class Channel:
    id: int
    topic: str
    encoding: str
    schema_name: str
    schema_encoding: str
    cls: Any


@dataclass
class Received:
    topic: str
    log_time: int
    message: Any
    size: int  # bytes of the payload


class FoxgloveClient:
    """A client of the protocol, from its specification: connect with the subprotocol, take
    in serverInfo, advertise and status, subscribe, decode Message Data frames."""

    def __init__(self, url: str, *, reads_slowly: bool = False) -> None:
        """``reads_slowly``: a client that holds one frame and a small socket buffer (no
        autotuning), so that what it does not read backs up to the server at once."""
        self._stack = contextlib.ExitStack()
        kw: dict[str, Any] = {}
        if reads_slowly:
            host, port = url.removeprefix("ws://").split("/")[0].rsplit(":", 1)
            sock = socket.socket()
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 64 * 1024)
            sock.settimeout(WAIT)
            sock.connect((host, int(port)))
            kw = {"sock": sock, "max_queue": 1}
        self.ws: ClientConnection = self._stack.enter_context(
            connect(
                url,
                subprotocols=[Subprotocol(SUBPROTOCOL)],
                max_size=None,
                open_timeout=WAIT,
                **kw,
            )
        )
        self.server_info: dict[str, Any] | None = None
        self.channels: dict[str, Channel] = {}
        self.statuses: list[dict[str, Any]] = []
        self.withdrawn: set[str] = set()  # topics unadvertised (their channels stay listed)
        self._subs: dict[int, Channel] = {}
        self._ids = itertools.count(1)

    def close(self) -> None:
        self._stack.close()

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _text(self, text: str) -> None:
        m = json.loads(text)
        op = m["op"]
        if op == "serverInfo":
            self.server_info = m
        elif op == "advertise":
            for c in m["channels"]:
                assert c["encoding"] == "protobuf", c
                assert c.get("schemaEncoding", "protobuf") == "protobuf", c
                self.channels[c["topic"]] = Channel(
                    c["id"],
                    c["topic"],
                    c["encoding"],
                    c["schemaName"],
                    c.get("schemaEncoding", ""),
                    message_class(c["schemaName"], c["schema"]),
                )
        elif op == "unadvertise":
            ids = set(m["channelIds"])
            self.withdrawn |= {t for t, c in self.channels.items() if c.id in ids}
        elif op == "status":
            self.statuses.append(m)

    def _binary(self, frame: bytes) -> Received | None:
        if frame[0] != MESSAGE_DATA:
            return None
        _, sub, log_time = HEADER.unpack_from(frame)
        ch = self._subs[sub]
        payload = frame[HEADER.size :]
        return Received(ch.topic, log_time, ch.cls.FromString(payload), len(payload))

    def _next(self, deadline: float) -> Received | None:
        """One frame: text is taken in (None returned), a data frame is decoded."""
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError
        frame = self.ws.recv(timeout=left)
        if isinstance(frame, str):
            self._text(frame)
            return None
        return self._binary(frame)

    def until(self, done: Callable[[], bool], what: str, timeout: float = WAIT) -> None:
        deadline = time.monotonic() + timeout
        try:
            while not done():
                self._next(deadline)
        except TimeoutError:
            pytest.fail(f"no {what} within {timeout:.0f} s")

    def subscribe(self, *topics: str) -> None:
        self.until(lambda: all(t in self.channels for t in topics), f"advertisement of {topics}")
        subs = []
        for t in topics:
            sid = next(self._ids)
            self._subs[sid] = self.channels[t]
            subs.append({"id": sid, "channelId": self.channels[t].id})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def messages(self, timeout: float = WAIT) -> Iterator[Received]:
        deadline = time.monotonic() + timeout
        try:
            while True:
                if (r := self._next(deadline)) is not None:
                    yield r
        except TimeoutError:
            return


def stamp_ns(t: Any) -> int:
    return int(t.seconds) * NS + int(t.nanos)


def stamped(stamp: int) -> Callable[[Any], bool]:
    """A predicate: the message has this stamp."""
    return lambda m: bool(m.stamp_ns == stamp)


def _same_stamp(
    client: FoxgloveClient,
    topic: str,
    collector: Samples[Any],
    accept: Callable[[Any], bool] = lambda m: True,
) -> tuple[Received, Any]:
    """The first Foxglove message on ``topic`` whose msgpack twin (same stamp) the collector
    has and ``accept``s. The first may predate the collector (a new subscriber gets the latest
    grid at once): its twin never comes, and the next message is tried."""
    for r in client.messages():
        if r.topic != topic:
            continue
        stamp = stamp_ns(r.message.timestamp)
        twin = collector.lookup(stamped(stamp), timeout=2.0)
        if twin is not None and accept(twin):
            return r, twin
    pytest.fail(f"no message on {topic} with a msgpack twin")


def _foxglove(
    spawn: type[Service], router: Router, prefix: str, *extra: str
) -> tuple[Service, str]:
    fox = spawn(["-m", "localmap.foxglove", *router.client_args, "--prefix", prefix, *extra])
    url = fox.wait_for(r"foxglove ready: (ws://\S+)").group(1)
    return fox, url


def _eventually(condition: Callable[[], bool], what: str) -> None:
    """Poll a condition no event announces (the SDK's subscription state) until it holds."""
    deadline = time.monotonic() + WAIT
    while not condition():
        assert time.monotonic() < deadline, f"no {what} within {WAIT:.0f} s"
        time.sleep(0.01)


def _exit_code(child: Service) -> int:
    assert child.proc is not None
    return child.proc.wait(WAIT)


def _listening(port: int) -> set[str]:
    """The IPv4 addresses a socket listens on at ``port`` (this network namespace)."""
    out = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        addr, p = local.split(":")
        if state == "0A" and int(p, 16) == port:  # TCP_LISTEN
            out.add(".".join(str(b) for b in reversed(bytes.fromhex(addr))))
    return out


# --- against the running services ---------------------------------------------------------------


def test_a_foxglove_client_gets_the_grid_scan_and_frames(
    tmp_path: Path, router: Router, spawn: type[Service], zsession: zenoh.Session
) -> None:
    prefix = _prefix()
    keys = Keys(prefix)
    link = tmp_path / "hokuyo"
    spawn(
        ["-m", "scanner_service.emulator", "--link", str(link), "--period", "0.05", "--no-noise"]
    ).wait_for(r"emulator ready")
    zen = [*router.client_args, "--prefix", prefix]
    mount = ["--frame-id", "base_link", "--mount-x", "0.2", "--mount-y", "-0.1"]
    spawn(["-m", "mapper_service", *zen, *mount, "--mount-yaw", "0.3"]).wait_for("mapper ready")
    spawn(["-m", "scanner_service", "--port", str(link), *zen]).wait_for(r"scanner ready")
    _, url = _foxglove(spawn, router, prefix, "--port", "0")
    assert url.startswith("ws://127.0.0.1:")

    grids = Samples(zsession, keys.grid, decoded(decode_grid))
    scans = Samples(zsession, keys.scan, decoded(decode_scan))
    try:
        with FoxgloveClient(url) as c:
            c.subscribe("/local_map", "/scan", "/tf")
            assert c.server_info is not None
            assert c.server_info["capabilities"] == []  # read-only: subscribe, nothing else
            names = {t: ch.schema_name for t, ch in c.channels.items()}
            assert names == {
                "/local_map": "foxglove.Grid",
                "/scan": "foxglove.LaserScan",
                "/tf": "foxglove.FrameTransforms",
            }

            r, local = _same_stamp(c, "/local_map", grids, lambda g: not g.stale)
            _check_grid(r.message, local)
            assert r.size > local.width * local.height * 5

            r, scan = _same_stamp(c, "/scan", scans)
            _check_scan(r.message, scan)

            tf = next(m for m in c.messages() if m.topic == "/tf").message
            (t,) = tf.transforms
            assert (t.parent_frame_id, t.child_frame_id) == ("base_link", "laser")
            assert (t.translation.x, t.translation.y, t.translation.z) == (0.2, -0.1, 0.0)
            q = (t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w)
            assert q == pytest.approx((0.0, 0.0, math.sin(0.15), math.cos(0.15)), abs=1e-12)
            at = stamp_ns(t.timestamp)
            assert scans.lookup(stamped(at), timeout=2.0)  # one per scan
    finally:
        grids.close()
        scans.close()


def test_a_scan_with_intensities_reaches_foxglove_with_them(
    tmp_path: Path, router: Router, spawn: type[Service], zsession: zenoh.Session
) -> None:
    """``--intensity`` on a UTM-30LX: foxglove.LaserScan's intensities are the scan's."""
    prefix, link = _prefix(), tmp_path / "utm"
    emulator = ["-m", "scanner_service.emulator", "--model", "UTM-30LX", "--link", str(link)]
    spawn([*emulator, "--period", "0.05"]).wait_for(r"emulator ready")
    zen = [*router.client_args, "--prefix", prefix]
    spawn(["-m", "scanner_service", "--port", str(link), "--intensity", *zen]).wait_for("ready")
    _, url = _foxglove(spawn, router, prefix, "--port", "0")
    scans = Samples(zsession, Keys(prefix).scan, decoded(decode_scan))
    try:
        with FoxgloveClient(url) as c:
            c.subscribe("/scan")
            r, scan = _same_stamp(c, "/scan", scans)
            assert scan.intensities.size == scan.ranges.size == 1081
            _check_scan(r.message, scan)  # value for value
            assert max(r.message.intensities) > 0
    finally:
        scans.close()


def _check_grid(msg: Any, local: Grid) -> None:
    w, h = local.width, local.height
    assert msg.frame_id == local.frame_id == "base_link"
    assert stamp_ns(msg.timestamp) == local.stamp_ns
    assert msg.column_count == w
    assert (msg.cell_size.x, msg.cell_size.y) == (local.resolution, local.resolution)
    p, o = msg.pose.position, msg.pose.orientation
    assert (p.x, p.y, p.z) == local.position
    assert (o.x, o.y, o.z, o.w) == local.orientation
    numeric = type(msg.fields[0]).NumericType
    fields = {f.name: (f.offset, numeric.Name(f.type)) for f in msg.fields}
    assert fields == {
        "value": (0, "INT8"),
        "red": (1, "UINT8"),
        "green": (2, "UINT8"),
        "blue": (3, "UINT8"),
        "alpha": (4, "UINT8"),
    }
    assert (msg.cell_stride, msg.row_stride) == (5, 5 * w)
    assert len(msg.data) == 5 * w * h
    cells = np.frombuffer(msg.data, np.uint8).reshape(h * w, 5)
    values = cells[:, 0].view(np.int8)
    np.testing.assert_array_equal(values, local.data)  # the cells, equal to the msgpack grid's
    # The article's palette: white free, black occupied, grey unknown, light grey probably free.
    v = local.values
    article = {v.free: 255, v.occupied: 0, v.unknown: 128, v.probably_free: 192}
    assert {v.free, v.occupied, v.unknown} <= set(np.unique(values).tolist())
    for value, grey in article.items():
        rgba = cells[values == value, 1:]
        assert (rgba == (grey, grey, grey, 255)).all(), value


def _check_scan(msg: Any, scan: Scan) -> None:
    assert msg.frame_id == scan.frame_id == "laser"
    assert stamp_ns(msg.timestamp) == scan.stamp_ns
    assert (msg.start_angle, msg.end_angle) == (scan.angle_min, scan.angle_max)
    ranges = np.asarray(msg.ranges, np.float64)
    np.testing.assert_array_equal(ranges, scan.ranges.astype(np.float64))  # +inf, NaN alike
    intensities = np.asarray(msg.intensities, np.float64)
    np.testing.assert_array_equal(intensities, scan.intensities.astype(np.float64))


# --- exposure -----------------------------------------------------------------------------------


def test_serves_on_loopback_only_by_default_and_binds_where_told(
    router: Router, spawn: type[Service]
) -> None:
    fox, url = _foxglove(spawn, router, _prefix(), "--port", "0")
    port = int(url.rsplit(":", 1)[1])
    assert url == f"ws://127.0.0.1:{port}"
    assert _listening(port) == {"127.0.0.1"}
    with FoxgloveClient(url) as c:
        c.until(lambda: c.server_info is not None, "serverInfo")
    old = [Subprotocol("foxglove.websocket.v1")]
    with pytest.raises(InvalidStatus) as e, connect(url, subprotocols=old, open_timeout=WAIT):
        pass  # the protocol's old name is refused
    assert e.value.response.status_code == 400
    fox.stop()

    _, url = _foxglove(spawn, router, _prefix(), "--port", "0", "--bind", "127.0.0.2")
    port = int(url.rsplit(":", 1)[1])
    assert url == f"ws://127.0.0.2:{port}"
    assert _listening(port) == {"127.0.0.2"}
    with pytest.raises(OSError), connect(f"ws://127.0.0.1:{port}", open_timeout=WAIT):
        pass  # nothing listens there


def test_a_busy_port_is_one_line_and_exit_1(router: Router, spawn: type[Service]) -> None:
    _, url = _foxglove(spawn, router, _prefix(), "--port", "0")
    port = url.rsplit(":", 1)[1]
    second = spawn(["-m", "localmap.foxglove", *router.client_args, "--port", port])
    second.wait_for(r"error: cannot serve on 127\.0\.0\.1:\d+: the port is in use")
    assert _exit_code(second) == 1


def test_without_the_sdk_it_says_how_to_install_it_and_exits_2(
    router: Router, spawn: type[Service]
) -> None:
    code = (
        "import sys; sys.modules['foxglove'] = None; "  # as if foxglove-sdk were not installed
        "from localmap.foxglove.__main__ import main; sys.exit(main(sys.argv[1:]))"
    )
    child = spawn(["-c", code, *router.client_args])
    child.wait_for(r"localmap foxglove: error: .*pip install 'localmap\[foxglove\]'")
    assert _exit_code(child) == 2


# --- hostile input ------------------------------------------------------------------------------


def _grid(seq: int) -> Grid:
    data = np.full(40 * 30, 50, np.int8)
    data[:600] = 0
    data[::7] = 100
    return Grid(
        seq=seq,
        stamp_ns=1_700_000_000_000_000_000 + seq,
        frame_id="laser",
        resolution=0.05,
        width=40,
        height=30,
        position=(-1.0, -0.75, 0.0),
        data=data,
        scan_seq=seq,
    )


def _bridge_with_a_grid_publisher(
    router: Router, spawn: type[Service], zsession: zenoh.Session
) -> tuple[Service, str, zenoh.Publisher]:
    """``localmap foxglove`` on a fresh prefix, and a publisher its grid subscriber matches
    (one that blocks: each test's grids must all arrive, a 4 MB one among them)."""
    prefix = _prefix()
    fox, url = _foxglove(spawn, router, prefix, "--port", "0")
    return fox, url, matched_publisher(zsession, Keys(prefix).grid, wait=WAIT, block=True)


@contextlib.contextmanager
def _map_client(fox: Service, url: str) -> Iterator[FoxgloveClient]:
    """A client subscribed to the map, once the bridge has seen the subscription."""
    with FoxgloveClient(url) as c:
        c.subscribe("/local_map")
        fox.wait_for(r"client \d+ subscribed to /local_map")
        yield c


def test_bad_grids_are_counted_logged_once_and_the_server_keeps_serving(
    router: Router, spawn: type[Service], zsession: zenoh.Session
) -> None:
    fox, url, pub = _bridge_with_a_grid_publisher(router, spawn, zsession)
    short = msgpack.unpackb(encode_grid(_grid(1)))
    short["data"] = short["data"][:-1]  # one cell missing: array_size
    with _map_client(fox, url) as c:
        for _ in range(3):
            pub.put(msgpack.packb(short))
        pub.put(b"\xc1 not msgpack")
        good = _grid(2)
        pub.put(encode_grid(good))

        got = next(r for r in c.messages() if r.topic == "/local_map").message
        assert stamp_ns(got.timestamp) == good.stamp_ns  # the bad ones never reached the client
        cells = np.frombuffer(got.data, np.uint8).reshape(-1, 5)[:, 0].view(np.int8)
        np.testing.assert_array_equal(cells, good.data)

        # The banner is updated at most once a second: wait for the one that counts all four.
        c.until(
            lambda: any("ignored 4 bad message" in s["message"] for s in c.statuses),
            "status banner counting the bad grids",
        )
        (status,) = [s for s in c.statuses if "ignored 4 bad message" in s["message"]]
        assert status["level"] == 1  # warning
        assert "grid:array_size 3, grid:not_msgpack 1" in status["message"]

        pub.put(encode_grid(_grid(3)))  # still serving
        # Grid 2 may come again first: the new subscriber's resend of the latest grid, when
        # the worker got to it after grid 2 had arrived.
        got = next(
            r.message
            for r in c.messages()
            if r.topic == "/local_map" and stamp_ns(r.message.timestamp) != good.stamp_ns
        )
        assert stamp_ns(got.timestamp) == _grid(3).stamp_ns
    pub.undeclare()
    lines = [x for x in fox.lines if "ignored (grid:array_size)" in x]
    assert len(lines) == 1, fox.output()  # logged once, then rate-limited
    assert not fox.exited()


def test_a_grid_beyond_the_cell_cap_is_refused(
    router: Router, spawn: type[Service], zsession: zenoh.Session
) -> None:
    fox, url, pub = _bridge_with_a_grid_publisher(router, spawn, zsession)
    big = replace(_grid(5), width=2049, height=2048, data=np.zeros(2049 * 2048, np.int8))
    with _map_client(fox, url) as c:
        pub.put(encode_grid(big))
        pub.put(encode_grid(_grid(6)))
        got = next(r for r in c.messages() if r.topic == "/local_map").message
        assert stamp_ns(got.timestamp) == _grid(6).stamp_ns
    fox.wait_for(r"ignored \(grid:too_large\): 2049 x 2048 cells")
    pub.undeclare()


# --- latest-only to a slow client ---------------------------------------------------------------


def test_a_client_that_reads_slowly_gets_the_newest_messages_and_a_bounded_queue() -> None:
    """The bridge's server (its backlog setting) against a client that stops reading: 600
    grids of 300 x 300 cells (450 kB each) logged while it reads nothing. It then gets a few
    (what the sockets held plus the backlog), the newest among them, not all 600."""
    import foxglove
    from foxglove.channels import GridChannel

    from localmap.foxglove.bridge import BACKLOG, start_server
    from localmap.foxglove.convert import to_foxglove_grid
    from localmap.foxglove.sdk_server import CONTROL_BURST

    ctx = foxglove.Context()
    server = start_server(bind="127.0.0.1", port=0, name="slow", context=ctx)
    channel = GridChannel("/local_map", context=ctx)
    base = _grid(0)
    try:
        with FoxgloveClient(f"ws://127.0.0.1:{server.port}", reads_slowly=True) as c:
            c.subscribe("/local_map")
            _eventually(channel.has_sinks, "the subscription")
            n = 600
            cells = np.zeros(300 * 300, np.int8)
            for i in range(n):
                g = replace(base, stamp_ns=base.stamp_ns + i, width=300, height=300, data=cells)
                channel.log(to_foxglove_grid(g))
            got = []
            for r in c.messages():
                got.append(stamp_ns(r.message.timestamp) - base.stamp_ns)
                if got[-1] == n - 1:
                    break
    finally:
        server.stop()
    assert got, "nothing arrived"
    assert got[-1] == n - 1  # the newest always arrives
    assert len(got) < n // 4, got  # most were dropped: the queue is bounded
    assert got == sorted(got)
    # the queue holds the bridge's largest burst of control messages, and little more
    assert CONTROL_BURST <= BACKLOG <= CONTROL_BURST + 8


def test_grid_rate_sends_the_newest_grid_at_most_that_often(router: Router) -> None:
    from localmap.foxglove.bridge import FoxgloveBridge, FoxgloveServing

    session = router.client()
    bridge = FoxgloveBridge(session, Keys(_prefix()), FoxgloveServing(port=0, grid_rate=1.0))
    try:
        subscribed = threading.Event()
        on_subscribe = bridge._listener._on_subscribe

        def seen(topic: str) -> None:
            on_subscribe(topic)
            subscribed.set()

        bridge._listener._on_subscribe = seen
        url = bridge.open()
        with FoxgloveClient(url) as c:
            c.subscribe("/local_map")
            assert subscribed.wait(WAIT), "the subscription never reached the listener"
            # The new subscriber's resend is done (nothing to resend yet), so the grids that
            # follow are only the ones logged below.
            _eventually(lambda: not bridge._resend, "the worker's resend")
            assert bridge._grids.has_sinks()
            bridge._take_grid(_grid(0))  # the first goes at once
            first = next(r for r in c.messages() if r.topic == "/local_map")
            assert stamp_ns(first.message.timestamp) == _grid(0).stamp_ns
            for seq in range(1, 10):  # nine more at once: only the newest goes, a second on
                bridge._take_grid(_grid(seq))
            second = next(r for r in c.messages() if r.topic == "/local_map")
            assert stamp_ns(second.message.timestamp) == _grid(9).stamp_ns
            assert second.log_time - first.log_time >= 0.9 * NS
            assert sum(bridge.latest.replaced.values()) == 8
    finally:
        bridge.close()
        session.close()


def test_the_layout_shows_what_the_bridge_serves() -> None:
    from localmap.demo import DEMO_SCANNERS
    from localmap.foxglove.bridge import GRID_TOPIC, SCAN_TOPIC, TF_TOPIC, scan_topic

    assert [m.name for m in DEMO_SCANNERS] == ["front", "rear"]
    layout = json.loads((ROOT / "config" / "foxglove" / "localmap-layout.json").read_text())
    panels = layout["configById"]

    def leaves(node: Any) -> list[str]:
        return (
            [node] if isinstance(node, str) else [*leaves(node["first"]), *leaves(node["second"])]
        )

    assert sorted(leaves(layout["layout"])) == sorted(panels)
    three_d = panels["3D!localmap"]
    # the unnamed scanner's scans, and those of the demo's two named ones (demo --scanners 2)
    scans = {scan_topic(""), scan_topic("front"), scan_topic("rear")}
    assert set(three_d["topics"]) == {GRID_TOPIC, *scans}
    assert SCAN_TOPIC in scans
    assert three_d["topics"][GRID_TOPIC]["colorMode"] == "rgba-fields"  # the article's palette
    raw = {p["topicPath"] for k, p in panels.items() if k.startswith("RawMessages!")}
    assert raw == {GRID_TOPIC, TF_TOPIC}


# --- several scanners ---------------------------------------------------------------------------


def _named_scan(frame_id: str, stamp: int) -> Scan:
    angles = np.linspace(-2.0, 2.0, 5, dtype=np.float32)
    return Scan(
        seq=stamp % 1000,
        stamp_ns=stamp,
        frame_id=frame_id,
        angle_min=-2.0,
        angle_max=2.0,
        angle_increment=1.0,
        range_min=0.02,
        range_max=5.6,
        ranges=np.array([1.0, 2.0, np.inf, np.nan, 3.0], np.float32),
        angles=angles,
    )


def test_a_channel_and_a_transform_per_named_scanner(
    router: Router, zsession: zenoh.Session
) -> None:
    """Two named scanners: /scan/front and /scan/rear advertised when each one's first scan
    comes, each carrying its own scans; /tf holds each scanner frame at its mount in the
    mapper's ``mounts``, height (``--mount-z``) included; past MAX_SCAN_CHANNELS names besides
    those, a scan is refused and counted."""
    from common.keys import MAX_SCANNERS as MAX_SCAN_CHANNELS
    from common.status import MapperState, MapperStatus, Mount
    from localmap.foxglove.bridge import FoxgloveBridge, FoxgloveServing

    keys = Keys(_prefix())
    session = router.client()
    bridge = FoxgloveBridge(session, keys, FoxgloveServing(port=0))
    mounts = {
        "front": Mount(x=0.2, y=0.0, yaw=0.0, z=0.3),
        "rear": Mount(x=-0.2, y=0.1, yaw=math.pi, upside_down=True, z=0.3),
    }
    status = MapperStatus(state=MapperState.MAPPING, mounts=mounts)
    try:
        url = bridge.open()
        pubs = {
            "status": matched_publisher(zsession, keys.status("mapper"), wait=WAIT),
            "grid": matched_publisher(zsession, keys.grid, wait=WAIT),
            "front": matched_publisher(zsession, keys.scan_of("front"), wait=WAIT),
            "rear": matched_publisher(zsession, keys.scan_of("rear"), wait=WAIT),
        }
        with FoxgloveClient(url) as c:
            pubs["status"].put(encode_status(status.to_status(time.time_ns())))
            pubs["grid"].put(encode_grid(replace(_grid(1), frame_id="base_link")))
            c.subscribe("/local_map")
            next(r for r in c.messages() if r.topic == "/local_map")  # the grid frame is known
            _eventually(lambda: set(bridge._mounts) == set(mounts), "the mapper's mounts")
            stamp = itertools.count(1_700_000_000_000_000_000)
            pubs["front"].put(encode_scan(_named_scan("front_laser", next(stamp))))
            pubs["rear"].put(encode_scan(_named_scan("rear_laser", next(stamp))))
            c.subscribe("/scan/front", "/scan/rear", "/tf")  # advertised on their first scans
            names = {t: ch.schema_name for t, ch in c.channels.items()}
            assert names["/scan/front"] == names["/scan/rear"] == "foxglove.LaserScan"
            assert "/scan" in names  # the unnamed scanner's, as ever
            # the transforms known so far, resent at once to the new /tf subscriber
            channels: list[Any] = [bridge._scans["front"], bridge._scans["rear"], bridge._tfs]
            _eventually(lambda: all(ch.has_sinks() for ch in channels), "the subscriptions")
            scans: dict[str, Any] = {}
            tfs: dict[str, Any] = {}
            sent: dict[str, int] = {}
            for name in ("front", "rear"):
                sent[name] = next(stamp)
                pubs[name].put(encode_scan(_named_scan(f"{name}_laser", sent[name])))
            for r in c.messages():
                if r.topic.startswith("/scan/"):
                    scans[r.topic] = r.message
                elif r.topic == "/tf":
                    tfs.update({t.child_frame_id: t for t in r.message.transforms})
                if len(scans) == 2 and {stamp_ns(t.timestamp) for t in tfs.values()} >= set(
                    sent.values()
                ):
                    break
            else:
                pytest.fail(f"scans {sorted(scans)}, transforms {sorted(tfs)}")
            for name in ("front", "rear"):
                msg = scans[f"/scan/{name}"]
                assert msg.frame_id == f"{name}_laser"
                assert stamp_ns(msg.timestamp) == sent[name]
            front, rear = tfs["front_laser"], tfs["rear_laser"]
            assert front.parent_frame_id == rear.parent_frame_id == "base_link"
            assert (front.translation.x, front.translation.y, front.translation.z) == (
                0.2,
                0.0,
                0.3,
            )
            assert (rear.translation.x, rear.translation.y, rear.translation.z) == (-0.2, 0.1, 0.3)
            # yaw π, then roll π (upside down): the quaternion (1, 0, 0, 0) up to sign and rounding
            q = (rear.rotation.x, rear.rotation.y, rear.rotation.z, rear.rotation.w)
            assert np.allclose(np.abs(q), (0.0, 1.0, 0.0, 0.0), atol=1e-12), q

            # A channel per name: the mapper's (front, rear) and at most MAX_SCAN_CHANNELS
            # others; past that, refused and counted.
            extra = [f"x{i}" for i in range(MAX_SCAN_CHANNELS + 1)]
            for name in extra:
                pub = matched_publisher(zsession, keys.scan_of(name), wait=WAIT)
                pub.put(encode_scan(_named_scan("laser", next(stamp))))
                pub.undeclare()
            c.until(
                lambda: any("scan:too_many_scanners 1" in s["message"] for s in c.statuses),
                "the refused ninth name counted in the app's status",
            )
            # (each advertisement comes on its own; the status may overtake the last of them)
            c.until(
                lambda: sum(t.startswith("/scan/") for t in c.channels) >= MAX_SCAN_CHANNELS + 2,
                "every accepted name's channel",
            )
            advertised = {t for t in c.channels if t.startswith("/scan/")}
            assert len(advertised) == MAX_SCAN_CHANNELS + 2, advertised
            assert f"/scan/x{MAX_SCAN_CHANNELS}" not in advertised
        for pub in pubs.values():
            pub.undeclare()
    finally:
        bridge.close()
        session.close()


def test_the_costmap_has_its_own_grid_channel(router: Router, zsession: zenoh.Session) -> None:
    """``<prefix>/costmap`` (the mapper's costmap) goes out on ``/local_costmap``, advertised
    with the first one: its values as they are, coloured as RViz's costmap scheme (cost 0
    transparent); a new subscriber gets the latest at once."""
    from localmap.foxglove.bridge import FoxgloveBridge, FoxgloveServing
    from localmap.foxglove.costmap_feed import COSTMAP_TOPIC
    from localmap.render import costmap_palette
    from mapper_service.costmap import Inflater, Inflation, costmap_grid

    keys = Keys(_prefix())
    session = router.client()
    bridge = FoxgloveBridge(session, keys, FoxgloveServing(port=0))
    try:
        url = bridge.open()
        pub = matched_publisher(zsession, keys.costmap, zenoh.Encoding(Grid.ENCODING))
        grid = _grid(3)
        grid.data[:] = 0
        grid.data[grid.width * 5 + 5] = 100
        inflater = Inflater(Inflation(inflation_radius=0.3, inscribed_radius=0.05), grid.width,
                            grid.height, grid.resolution)  # fmt: skip
        cost = costmap_grid(grid, inflater)
        with FoxgloveClient(url) as c:
            c.until(lambda: "/local_map" in c.channels, "the first advertisements")
            assert COSTMAP_TOPIC not in c.channels  # no costmap yet: no channel
            pub.put(encode_grid(cost))  # the first costmap: advertised, then sent on subscribing
            c.subscribe(COSTMAP_TOPIC)
            got = next(r for r in c.messages() if r.topic == COSTMAP_TOPIC)
        cells = np.frombuffer(got.message.data, np.uint8).reshape(-1, 5)
        np.testing.assert_array_equal(cells[:, 0].view(np.int8), cost.data)
        np.testing.assert_array_equal(cells[:, 1:], costmap_palette()[cost.data.view(np.uint8)])
        assert stamp_ns(got.message.timestamp) == cost.stamp_ns
        assert got.message.column_count == cost.width
        assert bridge.costmap.sent == 1 and bridge.counts.received.get("costmap") == 1
    finally:
        bridge.close()
        session.close()
