"""localmap.client against the running services (emulator, scanner and mapper subprocesses on a
loopback router, scouting off), and its queue, malformed-payload and close behaviour. Every wait
is on an event: a ready line, a sample, a matching subscriber."""

from __future__ import annotations

import collections
import itertools
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from common.door import MAX_GRID_BYTES, MAX_SCAN_BYTES
from common.messages import Grid, Scan, decode_scan, encode_grid, encode_scan
from common.odometry import Odometry
from common.zenoh_setup import ZenohConfigError, ZenohOptions
from localmap.client import Client, Subscription
from tests.conftest import Router, Service, free_port, matched_publisher
from tests.golden import golden_grid

SCAN_ENCODING = zenoh.Encoding(Scan.ENCODING)

_prefixes = itertools.count()
ANGLES = ((np.arange(44, 726) - 384) * (2 * np.pi / 1024)).astype(np.float32)


def make_scan(seq: int) -> Scan:
    ranges = np.random.default_rng(seq).uniform(0.3, 5.0, ANGLES.size).astype(np.float32)
    return Scan(
        seq=seq,
        stamp_ns=1_700_000_000_000_000_000 + seq,
        angle_min=float(ANGLES[0]),
        angle_max=float(ANGLES[-1]),
        angle_increment=2 * np.pi / 1024,
        range_min=0.02,
        range_max=5.6,
        ranges=ranges,
        angles=ANGLES,
    )


def _prefix() -> str:
    return f"client{next(_prefixes)}x{time.monotonic_ns() % 100000}"


def _options(router: Router) -> ZenohOptions:
    return ZenohOptions(mode="client", connect=(router.endpoint,), multicast_scouting=False)


@pytest.fixture
def client(router: Router) -> Iterator[Client]:
    with Client(_options(router), prefix=_prefix()) as c:
        yield c


# --- against the services ---------------------------------------------------------------------


def test_scans_grids_and_latest_grid_from_the_running_services(
    tmp_path: Path, router: Router, spawn: type[Service]
) -> None:
    prefix = _prefix()
    link = tmp_path / "hokuyo"
    emu = spawn(
        ["-m", "scanner_service.emulator", "--link", str(link), "--period", "0.05", "--no-noise"]
    )
    emu.wait_for(r"emulator ready")
    zen = [*router.client_args, "--prefix", prefix]
    spawn(["-m", "mapper_service", *zen]).wait_for(r"mapper ready")
    spawn(["-m", "scanner_service", "--port", str(link), *zen]).wait_for(r"scanner ready")

    with Client(_options(router), prefix=prefix) as c:
        scans = c.scans(timeout=20)
        got = [scans.next() for _ in range(3)]
        assert all(isinstance(s, Scan) for s in got)
        assert [s.seq for s in got] == sorted(s.seq for s in got)
        assert len({s.seq for s in got}) == 3
        for s in got:
            assert s.ranges.dtype == np.float32
            assert s.ranges.size == s.angles.size == 682  # URG-04LX steps 44..725
            assert s.device.model  # the emulator's VV answer made it through

        grid = next(iter(c.grids(timeout=20)))
        assert isinstance(grid, Grid)
        assert grid.data.size == grid.width * grid.height
        assert not grid.stale

        latest = c.latest_grid(timeout=10)
        assert latest.seq >= grid.seq
        assert latest.data.size == latest.width * latest.height
        assert latest.scan_seq >= got[0].seq
        assert sum(c.malformed.values()) == 0
        ledger = c.streams()
        assert set(ledger) >= {"scan", "grid"}, ledger
        assert ledger["scan"].received >= 3 and ledger["grid"].received >= 1
        assert ledger["scan"].last_seq >= got[-1].seq


def test_latest_grid_comes_from_the_mappers_queryable(
    router: Router, spawn: type[Service], zsession: zenoh.Session
) -> None:
    """After the one grid, the mapper publishes nothing (no stale grid for 60 s), so only its
    queryable can answer latest_grid."""
    prefix = _prefix()
    mapper = spawn(
        ["-m", "mapper_service", *router.client_args, "--prefix", prefix, "--stale-timeout", "60"]
    )
    mapper.wait_for(r"mapper ready")
    with Client(_options(router), prefix=prefix) as c:
        grids = c.grids(timeout=20)
        pub = matched_publisher(zsession, c.keys.scan, SCAN_ENCODING)
        pub.put(encode_scan(make_scan(41)))
        first = grids.next()
        assert first.scan_seq == 41
        grids.close()
        latest = c.latest_grid(timeout=10)
        assert latest.scan_seq == 41
        assert latest.seq == first.seq
        np.testing.assert_array_equal(latest.data, first.data)


def test_latest_grid_refuses_an_oversize_reply_unread(
    client: Client, zsession: zenoh.Session
) -> None:
    """A replier on the grid key answering with more than any Grid v1 holds: counted as too
    large, never copied nor decoded, and latest_grid carries on to the next grid published."""
    answered = threading.Event()

    def answer(query: zenoh.Query) -> None:
        query.reply(client.keys.grid, b"\xc1" * (MAX_GRID_BYTES + 1))
        answered.set()

    good = golden_grid()

    def publish_once_answered() -> None:
        # Once this session knows of the client's subscriber (its declaration may trail the
        # query on a loaded machine, and a put no subscriber matches is not sent), and blocking
        # (behind the 16 MB reply, a put with Zenoh's default policy may be dropped here)
        if answered.wait(60):
            pub = matched_publisher(zsession, client.keys.grid, block=True, wait=60)
            try:
                pub.put(encode_grid(good))
            finally:
                pub.undeclare()

    queryable = zsession.declare_queryable(client.keys.grid, answer)
    t = threading.Thread(target=publish_once_answered)
    t.start()
    try:
        # (the get ends once its one reply is in, however long 16 MB take on a loaded machine)
        got = client.latest_grid(timeout=60)
    finally:
        answered.set()
        t.join()
        queryable.undeclare()
    assert got.seq == good.seq
    # (b"\xc1" is no msgpack: decoded, it would have counted as not_msgpack)
    assert client.malformed == {"too_large": 1}


def test_latest_grid_without_a_mapper_times_out_naming_the_key(client: Client) -> None:
    with pytest.raises(TimeoutError, match=rf"no grid on {client.keys.grid} within 0.3 s") as e:
        client.latest_grid(timeout=0.3)
    assert "is the mapper running?" in str(e.value)
    assert client.options.connect[0] in str(e.value)  # names where it looked


# --- several scanners -------------------------------------------------------------------------


def test_scans_of_one_named_scanner_or_of_every_scanner_tagged(
    client: Client, zsession: zenoh.Session
) -> None:
    keys = client.keys
    front = client.scans("front", timeout=10)
    unnamed = client.scans(timeout=10)
    every = client.all_scans(timeout=10)
    pubs = {
        name: matched_publisher(zsession, keys.scan_of(name), SCAN_ENCODING)
        for name in ("", "front", "rear")
    }
    # (each publisher matched the client's session, which declared every subscriber above)
    for seq, name in enumerate(("front", "rear", "", "front"), start=1):
        pubs[name].put(encode_scan(make_scan(seq)))
    tagged = sorted((every.next() for _ in range(4)), key=lambda x: x[1].seq)
    assert [(n, s.seq) for n, s in tagged] == [("front", 1), ("rear", 2), ("", 3), ("front", 4)]
    assert [front.next().seq for _ in range(2)] == [1, 4]  # the front scanner's alone
    assert unnamed.next().seq == 3  # <prefix>/scan: the unnamed scanner's, as before
    with pytest.raises(
        TimeoutError, match=r"nothing on .*/scan/front within 0 s: is the scanner 'front'"
    ):
        front.next(0)
    with pytest.raises(TimeoutError):
        unnamed.next(0)
    # every=(name, scan), the unnamed one as ""; a key that names no scanner is malformed
    bad = matched_publisher(zsession, f"{keys.scan}/not.a-name", SCAN_ENCODING)
    bad.put(encode_scan(make_scan(5)))
    pubs["rear"].put(encode_scan(make_scan(6)))
    name, scan = every.next()
    assert (name, scan.seq) == ("rear", 6)
    deadline = time.monotonic() + 10  # no event announces a refusal: poll, with a deadline
    while every.malformed != {"bad_name": 1}:
        assert time.monotonic() < deadline, f"malformed: {every.malformed}"
        time.sleep(0.01)
    assert every.received == 6
    with pytest.raises(ValueError, match="all_scans"):
        client.scans("*")
    with pytest.raises(ValueError, match="scanner name"):
        client.scans("front/left")
    for pub in (*pubs.values(), bad):
        pub.undeclare()


# --- malformed payloads, the queue, timeouts, close -------------------------------------------


def test_malformed_payloads_are_counted_never_raised(
    client: Client, zsession: zenoh.Session
) -> None:
    scans = client.scans(timeout=10)
    pub = matched_publisher(zsession, client.keys.scan, SCAN_ENCODING)
    pub.put(b"\xc1 not msgpack")
    pub.put(b"\x81\xa6schema\xadlocalmap.Grid")  # a map, but another schema
    pub.put(encode_scan(make_scan(7)))
    assert scans.next().seq == 7  # the two bad ones were skipped, not raised
    assert scans.malformed == {"not_msgpack": 1, "schema": 1}
    assert client.malformed == {"not_msgpack": 1, "schema": 1}
    assert scans.received == 3


def test_a_payload_larger_than_its_message_is_refused_unread(
    client: Client, zsession: zenoh.Session
) -> None:
    """One byte over Scan v1's largest (common.door): counted as ``too_large`` (decoded, it
    would be ``not_msgpack``) and in the ledger; the next scan comes."""
    scans = client.scans(timeout=10)
    pub = matched_publisher(zsession, client.keys.scan, SCAN_ENCODING, block=True)
    pub.put(b"\xc1" * (MAX_SCAN_BYTES + 1))
    pub.put(encode_scan(make_scan(8)))
    assert scans.next().seq == 8
    assert scans.malformed == {"too_large": 1} and scans.received == 2
    assert scans.streams()["scan"].lost == {"malformed": 1}


def test_a_slow_consumer_gets_the_newest_messages_in_order() -> None:
    sub = Subscription("k/scan", decode_scan, depth=3)
    for seq in range(10):
        sub.offer(encode_scan(make_scan(seq)))
    assert [sub.next(0).seq for _ in range(3)] == [7, 8, 9]
    assert sub.dropped == 7
    with pytest.raises(TimeoutError, match="nothing on k/scan within 0 s"):
        sub.next(0)


def test_the_ledger_counts_what_never_came_and_what_was_not_handed_over() -> None:
    """Every message sent is received or a gap; every one received is read, dropped from the
    FIFO, or malformed: nothing lost uncounted."""
    sub = Subscription("lm/scan", decode_scan, depth=2, stream_of=lambda k: k.split("/", 1)[1])
    sent = [0, 1, 2, 5, 6, 9]  # 3, 4, 7 and 8 are lost on the way
    for seq in sent:
        sub.offer(encode_scan(make_scan(seq)), "lm/scan")
    sub.offer(b"\xc1 not msgpack", "lm/scan")
    read = [sub.next(0).seq for _ in range(2)]
    s = sub.streams()["scan"]
    assert read == [6, 9]
    assert (s.received, s.gaps, s.last_seq) == (7, 4, 9)
    assert s.lost == {"dropped": 4, "malformed": 1}
    # every seq from the first is a good message received or a gap
    assert s.received - s.lost["malformed"] + s.gaps == sent[-1] - sent[0] + 1
    assert s.received == len(read) + s.lost_total  # and every arrival was read or is a cause


def test_latest_wins_with_depth_one() -> None:
    sub = Subscription("k/scan", decode_scan, depth=1)
    sub.offer(encode_scan(make_scan(1)))
    sub.offer(encode_scan(make_scan(2)))
    assert sub.next(0).seq == 2
    with pytest.raises(ValueError, match="depth 0"):
        Subscription("k/scan", decode_scan, depth=0)


def test_iteration_times_out_with_a_hint(client: Client) -> None:
    scans = client.scans(timeout=0.2)
    with pytest.raises(TimeoutError, match=r"nothing on .*/scan within 0.2 s: is the scanner") as e:
        next(iter(scans))
    assert client.options.connect[0] in str(e.value)


def test_close_ends_a_blocked_iterator(client: Client) -> None:
    scans = client.scans()  # no timeout: blocks until close
    seen: list[Scan] = []
    started = threading.Event()

    def consume() -> None:
        started.set()
        seen.extend(scans)

    t = threading.Thread(target=consume)
    t.start()
    assert started.wait(5)
    client.close()
    t.join(5)
    assert not t.is_alive(), "close did not wake the iterator"
    assert seen == []
    assert scans.closed
    client.close()  # twice is fine


def test_options_and_errors(router: Router) -> None:
    c = Client()
    assert c.options == ZenohOptions()  # the tools' default rendezvous
    assert Client(connect=["tcp/127.0.0.1:1"], mode="client").options.connect == (
        "tcp/127.0.0.1:1",
    )
    with pytest.raises(ValueError, match="not both"):
        Client(_options(router), mode="peer")
    with pytest.raises(ZenohConfigError, match="an endpoint looks like"):
        Client(connect=["127.0.0.1:7447"])
    with pytest.raises(ValueError, match="prefix"):
        Client(prefix="bad prefix")
    with pytest.raises(RuntimeError, match="not open"):
        c.scans()


def test_no_router_is_a_connection_error_naming_the_endpoint() -> None:
    port = free_port()  # nobody listens there
    c = Client(mode="client", connect=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False)
    with pytest.raises(ConnectionError, match=str(port)):
        c.open()
    c.close()  # nothing was opened: closing is still fine


def test_odometry_published_and_read_back(client: Client) -> None:
    odom = Odometry(
        stamp_ns=1_765_000_000_000_000_001, x=1.0, y=-2.0, yaw=0.5, vx=0.3, vy=0.0, wz=0.1
    )
    with client.odometry(timeout=10) as sub:
        client.publish_odometry(odom)  # (a local subscriber: delivered in the session)
        got = sub.next()
    assert got == odom
    assert client.malformed == collections.Counter()
