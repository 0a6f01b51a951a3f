"""ROS 2 nodes on rmw_zenoh see ``/scan``, ``/local_map`` and ``/tf_static`` with no bridge.

No rmw_zenoh_cpp binary installs here, so the ROS 2 side is played by this file, written from
rmw_zenoh_cpp's sources rather than from our implementation:

- :class:`Graph` does what rmw_zenoh's graph cache does: a liveliness subscriber on
  ``@ros2_lv/<domain>/**`` with history (the tokens already there, then PUT and DELETE), each
  token parsed as ``liveliness::Entity::make(keyexpr)`` and its QoS as ``keyexpr_to_qos`` parse
  them (liveliness_utils.cpp): 13 chunks for a publisher, none empty, names demangled, empty
  QoS fields meaning rmw_zenoh's defaults (qos.cpp);
- the data keys are spelt here from the ROS names, the DDS type names and the hashes the ROS 2
  packages ship (``share/<pkg>/msg/<Type>.json``; TFMessage's from rosbags: tf2_msgs has no
  wheel);
- each attachment is read as ``AttachmentData(const zenoh::Bytes &)`` reads it, with zenoh-ext's
  deserializer (int64, int64, a 16-byte sequence); each payload is decoded by rclpy;
- a late reader is declared as rmw_zenoh's ``SubscriptionData::init`` declares one for a
  RELIABLE + TRANSIENT_LOCAL subscription (AdvancedSubscriber: history with late-publisher
  detection, recovery by heartbeat, subscriber detection).

Through a router, and peer to peer. Waits are on samples, tokens and log lines.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import logging
import os
import queue
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import xxhash
import zenoh
import zenoh.ext
from rosbags.typesys import Stores, get_typestore

from common.messages import decode_grid, decode_scan
from common.pubsub import undeclare_all
from common.ratelimit import RateLimitedLog
from common.ros2.copies import Ros2Copies
from common.ros2.messages import LASER_SCAN, OCCUPANCY_GRID, TF_MESSAGE, OccupancyGrid
from common.ros2.options import Ros2Mode, ros2_output
from common.ros2.qos import MAP_QOS, SCAN_QOS, Durability, QoS, Reliability
from common.ros2.rmw_zenoh import (
    Attachment,
    RmwNode,
    entity_gid,
    latching_of,
    parse_attachment,
    qos_keyexpr,
)
from common.settings import resolve
from common.zenoh_setup import ZenohOptions, open_session
from scanner_service.emulator import Emulator
from tests.conftest import Router, Service, free_port
from tests.conftest import late_sample as conftest_late_sample
from tests.rclpy_support import rclpy_serialization, share_json
from tests.ros2_support import (
    check_laser_scan,
    check_occupancy_grid,
    check_tf_message,
    rclpy_class,
)
from tests.support.samples import Samples, with_encoding
from tests.support.services import MOUNT_ARGS, MOUNT_POSE

TS = get_typestore(Stores.ROS2_KILTED)
NS = 1_000_000_000

# --- what rmw_zenoh's sources say, written out here -------------------------------------------

DDS = {
    LASER_SCAN: "sensor_msgs::msg::dds_::LaserScan_",
    OCCUPANCY_GRID: "nav_msgs::msg::dds_::OccupancyGrid_",
    TF_MESSAGE: "tf2_msgs::msg::dds_::TFMessage_",
}
# rmw_qos_*_policy_e; rmw_zenoh's defaults for an empty field (qos.cpp)
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2
AUTOMATIC = 1
INFINITE = (9_223_372_036, 854_775_807)  # RMW_DURATION_INFINITE as sec, nsec
DEFAULTS = {"reliability": RELIABLE, "durability": VOLATILE, "history": KEEP_LAST, "depth": 42}


def shipped_hash(type_name: str) -> str:
    """The RIHS01 hash the ROS 2 package ships (rosbags' for tf2_msgs, which has no wheel)."""
    if type_name == TF_MESSAGE:
        return str(TS.hash_rihs01(type_name))
    return str(share_json(type_name)["type_hashes"][0]["hash_string"])


def data_key(domain: int, topic: str, type_name: str) -> str:
    return f"{domain}/{topic.strip('/')}/{DDS[type_name]}/{shipped_hash(type_name)}"


@dataclass(frozen=True)
class Entity:
    """One token, as ``liveliness::Entity::make(const std::string & keyexpr)`` reads it."""

    key: str
    domain: int
    zid: str
    nid: str
    id: str
    kind: str
    enclave: str
    namespace: str
    node: str
    topic: str = ""
    type: str = ""
    type_hash: str = ""
    qos: dict[str, Any] | None = None

    @property
    def gid(self) -> bytes:
        """What rmw_zenoh's ``Entity`` computes from the key: XXH3-128's two 64-bit halves,
        ``low64`` then ``high64``, each copied in the machine's (little-endian) order."""
        h = xxhash.xxh3_128_intdigest(self.key.encode())
        return struct.pack("<QQ", h & (1 << 64) - 1, h >> 64)


def _size(text: str, default: Any) -> Any:
    return default if text == "" else int(text)  # str_to_size_t: empty is the default


def parse_qos(text: str) -> dict[str, Any]:
    """``keyexpr_to_qos``: six ':' parts; history, deadline, lifespan 2 ',' parts, liveliness 3."""
    parts = text.split(":")
    assert len(parts) >= 6, text
    history, deadline, lifespan = (parts[i].split(",") for i in (2, 3, 4))
    liveliness = parts[5].split(",")
    assert len(history) >= 2 and len(deadline) >= 2 and len(lifespan) >= 2, text
    assert len(liveliness) >= 3, text
    return {
        "reliability": _size(parts[0], DEFAULTS["reliability"]),
        "durability": _size(parts[1], DEFAULTS["durability"]),
        "history": _size(history[0], DEFAULTS["history"]),
        "depth": _size(history[1], DEFAULTS["depth"]),
        "deadline": (_size(deadline[0], INFINITE[0]), _size(deadline[1], INFINITE[1])),
        "lifespan": (_size(lifespan[0], INFINITE[0]), _size(lifespan[1], INFINITE[1])),
        "liveliness": _size(liveliness[0], AUTOMATIC),
        "lease": (_size(liveliness[1], INFINITE[0]), _size(liveliness[2], INFINITE[1])),
    }


def parse_token(key: str) -> Entity:
    parts = key.split("/")
    assert len(parts) >= 9 and all(parts), key  # KEYEXPR_INDEX_MIN + 1 parts, none empty
    assert parts[0] == "@ros2_lv", key
    kind = parts[5]
    assert kind in ("NN", "MP", "MS", "SS", "SC"), key
    demangle = str.maketrans("%", "/")
    e = Entity(
        key=key,
        domain=int(parts[1]),
        zid=parts[2],
        nid=parts[3],
        id=parts[4],
        kind=kind,
        enclave=parts[6].translate(demangle),
        namespace=parts[7].translate(demangle),
        node=parts[8].translate(demangle),
    )
    if kind == "NN":
        assert len(parts) == 9, key
        return e
    assert len(parts) == 13, key  # KEYEXPR_INDEX_MAX + 1
    return dataclasses.replace(
        e,
        topic=parts[9].translate(demangle),
        type=parts[10].translate(demangle),
        type_hash=parts[11].translate(demangle),
        qos=parse_qos(parts[12]),
    )


class Graph:
    """rmw_zenoh's graph cache, as far as publishers and nodes go."""

    def __init__(self, session: zenoh.Session, domain: int = 0) -> None:
        self.entities: dict[str, Entity] = {}
        self.events: list[tuple[str, str]] = []
        self._cond = threading.Condition()
        self._sub = session.liveliness().declare_subscriber(
            f"@ros2_lv/{domain}/**", self._on, history=True
        )

    def _on(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with self._cond:
            if sample.kind == zenoh.SampleKind.DELETE:
                self.entities.pop(key, None)
                self.events.append(("DELETE", key))
            else:
                self.entities[key] = parse_token(key)
                self.events.append(("PUT", key))
            self._cond.notify_all()

    def wait(self, pred: Callable[[list[Entity]], bool], what: str, timeout: float = 20.0) -> None:
        with self._cond:
            ok = self._cond.wait_for(lambda: pred(list(self.entities.values())), timeout)
            assert ok, f"graph: {what}; has {sorted(self.entities)}"

    def of_node(self, node: str) -> list[Entity]:
        with self._cond:
            return [e for e in self.entities.values() if e.node == node]

    def close(self) -> None:
        self._sub.undeclare()


def node_present(node: str, publishers: int) -> Callable[[list[Entity]], bool]:
    def pred(es: list[Entity]) -> bool:
        mine = [e for e in es if e.node == node]
        return sum(e.kind == "NN" for e in mine) == 1 and sum(e.kind == "MP" for e in mine) == (
            publishers
        )

    return pred


def check_node(
    graph: Graph,
    session_zids: set[str],
    node: str,
    namespace: str,
    topics: dict[str, tuple[str, dict[str, Any]]],
) -> dict[str, Entity]:
    """The node and its publishers: one NN token, one MP per topic with the right type, hash
    and QoS, all of one session and node id. Returns the publishers by topic."""
    es = graph.of_node(node)
    (nn,) = [e for e in es if e.kind == "NN"]
    assert (nn.namespace, nn.enclave, nn.id) == (namespace, "/", nn.nid), nn
    assert nn.zid in session_zids, (nn.zid, session_zids)
    pubs = {e.topic: e for e in es if e.kind == "MP"}
    assert set(pubs) == set(topics), pubs
    for topic, (type_name, qos) in topics.items():
        p = pubs[topic]
        assert (p.zid, p.nid, p.namespace, p.enclave) == (nn.zid, nn.nid, namespace, "/"), p
        assert p.id != nn.id
        assert p.type == DDS[type_name] and p.type_hash == shipped_hash(type_name), p
        assert p.qos is not None
        assert {k: p.qos[k] for k in qos} == qos, (topic, p.qos)
        # everything else is rmw_zenoh's default
        assert p.qos["deadline"] == p.qos["lifespan"] == p.qos["lease"] == INFINITE
        assert p.qos["liveliness"] == AUTOMATIC and p.qos["history"] == KEEP_LAST
    return pubs


SCAN_OFFERED = {"reliability": RELIABLE, "durability": VOLATILE, "depth": 20}
LATCHED_OFFERED = {"reliability": RELIABLE, "durability": TRANSIENT_LOCAL, "depth": 1}


RawData = tuple[bytes, bytes | None, int]  # payload, attachment, time received (ns)
Received = tuple[bytes, tuple[int, int, bytes], int]  # the attachment as (seq, stamp, gid)


def raw_data(sample: zenoh.Sample) -> RawData:
    """A sample on an rmw_zenoh data key, stamped with the wall clock on arrival (to compare
    with the attachment's source timestamp)."""
    att = sample.attachment
    return sample.payload.to_bytes(), att.to_bytes() if att is not None else None, time.time_ns()


def attached(tap: Samples[RawData]) -> list[Received]:
    """Every sample so far, its attachment read as rmw_zenoh reads it: zenoh::ext::Deserializer,
    int64, int64, array<uint8, 16> (33 bytes)."""
    out: list[Received] = []
    for payload, att, now in tap.values():
        assert att is not None and len(att) == 33, att
        seq, stamp, gid = zenoh.ext.z_deserialize(
            tuple[zenoh.ext.Int64, zenoh.ext.Int64, bytes], zenoh.ZBytes(att)
        )
        out.append((payload, (int(seq), int(stamp), gid), now))
    return out


def check_attachments(items: list[Received]) -> bytes:
    """Sequence +1 per message, source timestamp within 1 s of arrival, one 16-byte gid.

    A gap in the sequence would be a message Zenoh dropped on the way (our copies, like
    rmw_zenoh's KEEP_LAST publishers, use the DROP congestion control), which a ROS 2
    subscriber reports as lost from exactly that number. The gaps once seen in a mapper's first
    second came from Zenoh's default link queue (2 batches: a grid's burst overflowed it); with
    the 16 every session and profile now has, none is lost (bench_links_first_second.py: none
    in any set-up at 16 batches; 32 sequences of this test, idle and beside busy loops, lost
    none), so none is allowed, nor a step back or a repeat. That a first message is number 1
    is shown by the late readers below (and by test_qos_component_and_attachment_bytes)."""
    assert items
    seqs = [a[0] for _, a, _ in items]
    steps = [b - a for a, b in itertools.pairwise(seqs)]
    assert all(d == 1 for d in steps), seqs  # none lost, none repeated, none out of order
    for _, (_, stamp, _), arrived in items:
        assert abs(arrived - stamp) < NS, (arrived, stamp)
    gids = {gid for _, (_, _, gid), _ in items}
    assert len(gids) == 1 and len(next(iter(gids))) == 16, gids
    return next(iter(gids))


def rmw_late_reader(
    session: zenoh.Session, key: str, got: Callable[[zenoh.Sample], Any], depth: int = 1
) -> Any:
    """What rmw_zenoh declares for a RELIABLE + TRANSIENT_LOCAL subscription of ``depth``."""
    return zenoh.ext.declare_advanced_subscriber(
        session,
        key,
        got,
        history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=depth),
        recovery=zenoh.ext.RecoveryConfig(periodic_queries=None, heartbeat=True),
        subscriber_detection=True,
    )


def late_sample(session: zenoh.Session, key: str, timeout: float = 10.0) -> zenoh.Sample:
    return conftest_late_sample(session, key, timeout, declare=rmw_late_reader)


def decoded(payload: bytes, type_name: str) -> Any:
    return rclpy_serialization().deserialize_message(payload, rclpy_class(type_name))


# --- through a router ---------------------------------------------------------------------------


def test_rmw_zenoh_nodes_see_scan_map_and_tf_through_a_router(
    router: Router, zsession: zenoh.Session, spawn: type[Service], capture_emu: Emulator
) -> None:
    rclpy_serialization()  # the decoding below needs ROS 2's own type support
    graph = Graph(zsession)
    scan_key = data_key(0, "/scan", LASER_SCAN)
    map_key = data_key(0, "/local_map", OCCUPANCY_GRID)
    tf_key = data_key(0, "/tf_static", TF_MESSAGE)
    scans, grids = Samples(zsession, scan_key, raw_data), Samples(zsession, map_key, raw_data)
    ours = {
        k: Samples(zsession, k, with_encoding)
        for k in ("localmap/scan", "localmap/grid", "scan", "local_map")
    }
    rmw = ["--ros2", "rmw-zenoh"]
    scanner = spawn(
        ["-m", "scanner_service", "--port", str(capture_emu.link), *router.client_args, *rmw]
    )
    mapper = spawn(["-m", "mapper_service", *router.client_args, *rmw, *MOUNT_ARGS])
    ready = scanner.wait_for("scanner ready").string
    assert f"and {scan_key} (sensor_msgs/msg/LaserScan)" in ready
    assert f"and {map_key} (nav_msgs/msg/OccupancyGrid)" in mapper.wait_for("mapper ready").string
    mapper.wait_for(f"static transform base_link -> laser on {tf_key}")

    # The graph: both nodes and their publishers, with what a ROS 2 node matches on.
    graph.wait(node_present("localmap_scanner", 1), "the scanner node and /scan")
    graph.wait(node_present("localmap_mapper", 2), "the mapper node, /local_map, /tf_static")
    zids = {e.zid for e in graph.entities.values()}
    assert len(zids) == 2  # one session per service
    pubs = check_node(graph, zids, "localmap_scanner", "/", {"/scan": (LASER_SCAN, SCAN_OFFERED)})
    pubs |= check_node(
        graph,
        zids,
        "localmap_mapper",
        "/",
        {
            "/local_map": (OCCUPANCY_GRID, LATCHED_OFFERED),
            "/tf_static": (TF_MESSAGE, LATCHED_OFFERED),
        },
    )
    example = next(e.key for e in graph.of_node("localmap_mapper") if e.topic == "/local_map")
    assert example.split("/")[5:] == [
        "MP", "%", "%", "localmap_mapper", "%local_map", DDS[OCCUPANCY_GRID],
        shipped_hash(OCCUPANCY_GRID), ":1:,1:,:,:,,",
    ]  # fmt: skip

    scans.wait_count(15, timeout=20)
    grids.wait_count(15, timeout=20)
    # A late TRANSIENT_LOCAL reader of /tf_static gets the transform published at start.
    tf = late_sample(zsession, tf_key)
    assert tf.attachment is not None
    tf_seq, _, tf_gid = parse_attachment(tf.attachment.to_bytes())
    assert tf_seq == 1  # put once
    tf_msg = TS.deserialize_cdr(tf.payload.to_bytes(), TF_MESSAGE)  # tf2_msgs has no wheel
    check_tf_message(tf_msg, "base_link", "laser", MOUNT_POSE)

    stopped = ours["localmap/grid"].mark()  # (a loaded start-up may have gone stale once)
    scanner.stop()  # the mapper publishes one stale grid, then nothing until scans return
    graph.wait(lambda es: not any(e.node == "localmap_scanner" for e in es), "scanner gone")
    ours["localmap/grid"].wait(lambda s: decode_grid(s[0]).stale, after=stopped, timeout=15)
    last_grid = decode_grid(ours["localmap/grid"].values()[-1][0])
    stale_stamp = (last_grid.stamp_ns // NS, last_grid.stamp_ns % NS)
    grids.wait(lambda d: stamp_of(d[0], OCCUPANCY_GRID) == stale_stamp, timeout=20)  # its copy

    # A late reader gets the current (stale) map at once, from the publisher's cache.
    late = late_sample(zsession, map_key)
    assert late.attachment is not None
    check_occupancy_grid(decoded(late.payload.to_bytes(), OCCUPANCY_GRID), last_grid)

    mapper.stop()
    graph.wait(lambda es: not es, "every token gone once the services stopped")

    # Every sample: attachment as rmw_zenoh writes it, CDR that rclpy decodes, the same
    # message as the msgpack one of that stamp.
    by_stamp_scan = {
        s.stamp_ns: s for s in (decode_scan(p) for p, _ in ours["localmap/scan"].values())
    }
    by_stamp_grid = {
        g.stamp_ns: g for g in (decode_grid(p) for p, _ in ours["localmap/grid"].values())
    }
    gids = []
    cases: tuple[tuple[Samples[RawData], str, dict[int, Any], Callable[[Any, Any], None]], ...] = (
        (scans, LASER_SCAN, by_stamp_scan, check_laser_scan),
        (grids, OCCUPANCY_GRID, by_stamp_grid, check_occupancy_grid),
    )
    for tap, type_name, table, check in cases:
        items = attached(tap)
        gids.append(check_attachments(items))
        matched = 0
        for payload, _, _ in items:
            msg = decoded(payload, type_name)
            stamp = msg.header.stamp.sec * NS + msg.header.stamp.nanosec
            if stamp in table:
                check(msg, table[stamp])
                matched += 1
        assert matched >= max(15, 0.9 * len(items)), (type_name, matched, len(items))
    # One gid per publisher, the one the graph computes from its token: a subscriber's
    # message_info.publisher_gid is the gid ``ros2 topic info -v`` shows.
    assert [*gids, tf_gid] == [pubs[t].gid for t in ("/scan", "/local_map", "/tf_static")]
    assert len({*gids, tf_gid}) == 3
    # rmw-zenoh only: nothing on the bridge keys
    assert ours["scan"].values() == [] and ours["local_map"].values() == []
    for t in (scans, grids, graph):
        t.close()


def stamp_of(payload: bytes, type_name: str) -> tuple[int, int]:
    stamp = decoded(payload, type_name).header.stamp
    return (stamp.sec, stamp.nanosec)


# --- peer to peer -------------------------------------------------------------------------------


def _peer(*extra: str) -> list[str]:
    return ["-m", "peer", "--no-multicast-scouting", *extra]


def test_peer_to_peer_both_outputs_and_a_first_late_reader(
    spawn: type[Service], capture_emu: Emulator
) -> None:
    """No router: the scanner listens, the mapper dials it, our reader dials both. ``--ros2
    both``: the bridge keys and rmw_zenoh's. The first reader of the map is a late
    TRANSIENT_LOCAL one: the map nobody had asked for goes out the moment it appears."""
    rclpy_serialization()
    a, b = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    both = ["--ros2", "both"]
    scanner = spawn(
        ["-m", "scanner_service", "--port", str(capture_emu.link), *_peer("-l", a), *both]
    )
    scanner.wait_for("scanner ready")
    mapper = spawn(["-m", "mapper_service", *_peer("-l", b, "-e", a), *both])
    mapper.wait_for("mapper ready")
    session = open_session(ZenohOptions(mode="peer", connect=(a, b), multicast_scouting=False))
    try:
        graph = Graph(session)
        graph.wait(node_present("localmap_scanner", 1), "the scanner node")
        graph.wait(node_present("localmap_mapper", 1), "the mapper node (no transform)")
        zids = {e.zid for e in graph.entities.values()}
        check_node(graph, zids, "localmap_scanner", "/", {"/scan": (LASER_SCAN, SCAN_OFFERED)})
        check_node(
            graph, zids, "localmap_mapper", "/", {"/local_map": (OCCUPANCY_GRID, LATCHED_OFFERED)}
        )
        map_key = data_key(0, "/local_map", OCCUPANCY_GRID)
        # Grids are being made (the bridge copy's reader below is not on the rmw_zenoh key).
        grid_payloads: queue.Queue[bytes] = queue.Queue()
        msgpack = session.declare_subscriber(
            "localmap/grid", lambda s: grid_payloads.put(s.payload.to_bytes())
        )
        grid_payloads.get(timeout=20)
        late = late_sample(session, map_key)
        assert late.attachment is not None
        seq, _, _ = parse_attachment(late.attachment.to_bytes())
        assert seq == 1  # nothing went out on that key before this reader came
        ros = decoded(late.payload.to_bytes(), OCCUPANCY_GRID)
        assert (ros.info.width, ros.info.height) == (300, 300)  # the default grid
        # Both scan copies flow, each only because it has a reader.
        scans = Samples(session, data_key(0, "/scan", LASER_SCAN), raw_data)
        bridge: queue.Queue[bytes] = queue.Queue()
        bridge_sub = session.declare_subscriber("scan", lambda s: bridge.put(s.payload.to_bytes()))
        scans.wait_count(10, timeout=20)
        bridged: Any = TS.deserialize_cdr(bridge.get(timeout=10), LASER_SCAN)
        assert bridged.ranges.size == 682
        check_attachments(attached(scans))
        for item in attached(scans):
            assert np.asarray(decoded(item[0], LASER_SCAN).ranges).size == 682
        scans.close()
        bridge_sub.undeclare()
        msgpack.undeclare()
        scanner.stop()
        mapper.stop()
        graph.wait(lambda es: not es, "every token gone once the services stopped")
        graph.close()
    finally:
        session.close()


# --- names, namespace, domain -----------------------------------------------------------------


def test_domain_namespace_and_node_name(
    router: Router, zsession: zenoh.Session, spawn: type[Service]
) -> None:
    """``ROS_DOMAIN_ID``, ``--ros2-namespace`` and ``--ros2-node``: the tokens and the key
    move with them (a mapper alone: after the stale timeout it publishes one stale grid)."""
    rclpy_serialization()
    graph = Graph(zsession, domain=7)
    env = {**os.environ, "ROS_DOMAIN_ID": "7"}
    args = [*router.client_args, "--ros2", "rmw-zenoh", "--ros2-namespace", "/bot1"]
    mapper = spawn(["-m", "mapper_service", *args, "--ros2-node", "mapper_a"], env)
    key = data_key(7, "/bot1/local_map", OCCUPANCY_GRID)
    assert f"and {key} (" in mapper.wait_for("mapper ready").string
    graph.wait(node_present("mapper_a", 1), "node mapper_a in domain 7")
    (nn,) = [e for e in graph.of_node("mapper_a") if e.kind == "NN"]
    assert nn.key.endswith("/NN/%/%bot1/mapper_a") and nn.namespace == "/bot1"
    (mp,) = [e for e in graph.of_node("mapper_a") if e.kind == "MP"]
    assert mp.topic == "/bot1/local_map" and "/%bot1%local_map/" in mp.key
    ros = decoded(late_sample(zsession, key, timeout=15).payload.to_bytes(), OCCUPANCY_GRID)
    assert len(set(ros.data)) == 1  # the stale grid: every cell unknown
    # One of several scanners (--name): its own node and topic, '-' made a ROS name's '_'
    # (its tokens exist while it runs, device or not).
    scanner = spawn(
        ["-m", "scanner_service", "--port", "/nonexistent/hokuyo", "--name", "front-1", *args],
        env,
    )
    scanner.wait_for("scanner ready")
    graph.wait(node_present("localmap_scanner_front_1", 1), "the named scanner's node")
    (mp,) = [e for e in graph.of_node("localmap_scanner_front_1") if e.kind == "MP"]
    assert (mp.topic, mp.namespace) == ("/bot1/scan/front_1", "/bot1")
    scanner.stop()
    mapper.stop()
    graph.wait(lambda es: not es, "tokens gone")
    graph.close()


# --- options and formats (no Zenoh) ------------------------------------------------------------


def _scanner(argv: list[str], env: dict[str, str]) -> dict[str, Any]:
    from scanner_service.__main__ import COMMAND

    ns = COMMAND.parser().parse_args(["--port", "x", *argv])
    return resolve(ns, COMMAND.options, section="scanner", env=env)


def test_ros2_mode_flag_env_file_and_the_no_ros2_alias(tmp_path: Path) -> None:
    def out(argv: list[str], env: dict[str, str] | None = None) -> Any:
        return ros2_output(_scanner(argv, env or {}), node="n", env=env or {})

    assert out([]).mode is Ros2Mode.BRIDGE and out([]).rmw_zenoh is None  # the default
    assert out(["--ros2", "rmw-zenoh"]).rmw_zenoh is not None
    assert not out(["--ros2", "rmw-zenoh"]).bridge
    assert out(["--ros2", "both"]).bridge and out(["--ros2", "both"]).rmw_zenoh is not None
    off = out(["--ros2", "off"])
    assert not off.bridge and off.rmw_zenoh is None
    assert out(["--no-ros2"]) == off  # the alias
    assert out([], {"LOCALMAP_NO_ROS2": "true"}) == off
    assert out([], {"LOCALMAP_ROS2": "Both"}).mode is Ros2Mode.BOTH
    toml = tmp_path / "s.toml"
    toml.write_text('[scanner]\nros2 = "rmw-zenoh"\nros2_node = "front"\n')
    rmw = out(["--settings", str(toml)]).rmw_zenoh
    assert rmw is not None and (rmw.node, rmw.domain_id, rmw.namespace) == ("front", 0, "")
    # the domain: the flag, else ROS_DOMAIN_ID, else 0
    assert out(["--ros2", "both"], {"ROS_DOMAIN_ID": "5"}).domain_id == 5
    assert out(["--ros-domain-id", "9"], {"ROS_DOMAIN_ID": "5"}).domain_id == 9
    assert out([], {"LOCALMAP_ROS_DOMAIN_ID": "3"}).domain_id == 3
    assert out([]).node == "n"


@pytest.mark.parametrize(
    ("args", "env", "names"),
    [
        (["--ros2", "dds"], {}, "--ros2"),
        (["--ros-domain-id", "233"], {}, "--ros-domain-id"),
        (["--ros2-node", "1node"], {}, "--ros2-node"),
        ([], {"ROS_DOMAIN_ID": "x"}, "ROS_DOMAIN_ID"),
    ],
)
def test_bad_ros2_settings_exit_2_with_one_line(
    spawn: type[Service], args: list[str], env: dict[str, str], names: str
) -> None:
    svc = spawn(["-m", "mapper_service", *args], {**os.environ, **env})
    assert svc.proc is not None and svc.proc.wait(15) == 2
    svc.stop()
    assert len(svc.lines) == 1 and names in svc.lines[0], svc.lines


def test_qos_component_and_attachment_bytes() -> None:
    # qos_to_keyexpr with rmw_zenoh's defaults (RELIABLE, VOLATILE, KEEP_LAST 42, infinite)
    assert qos_keyexpr(SCAN_QOS) == "::,20:,:,:,,"
    assert qos_keyexpr(MAP_QOS) == ":1:,1:,:,:,,"
    assert qos_keyexpr(QoS(depth=42)) == "::,:,:,:,,"
    assert parse_qos(qos_keyexpr(MAP_QOS))["durability"] == TRANSIENT_LOCAL
    # The attachment: zenoh-ext's serialization of (int64, int64, 16 bytes)
    gid = bytes(range(16))
    att = Attachment(gid, clock=lambda: 1_700_000_000_123_456_789)
    first, second = att(), att()
    expected = zenoh.ext.z_serialize(
        (zenoh.ext.Int64(1), zenoh.ext.Int64(1_700_000_000_123_456_789), gid)
    )
    assert first == expected.to_bytes() and len(first) == 33
    assert parse_attachment(second) == (2, 1_700_000_000_123_456_789, gid)
    with pytest.raises(ValueError, match="33 bytes"):
        parse_attachment(first[:-1])


def test_latching_follows_the_qos() -> None:
    """rmw_publisher_data.cpp: the cache holds ``depth`` samples; RELIABLE adds the sporadic
    heartbeat of SAMPLE_MISS_DETECTION_HEARTBEAT_PERIOD (500 ms)."""
    reliable = latching_of(QoS(depth=7, durability=Durability.TRANSIENT_LOCAL))
    assert (reliable.depth, reliable.miss_detection, reliable.heartbeat) == (7, True, 0.5)
    best = latching_of(QoS(2, Reliability.BEST_EFFORT, Durability.TRANSIENT_LOCAL))
    assert (best.depth, best.heartbeat) == (2, None)
    assert latching_of(MAP_QOS).depth == 1


def test_gid_is_xxh3_128_of_the_token_low_half_first() -> None:
    # xxHash's published XXH3-128 of no input, 0x99AA06D3014798D8_6001C324468D497F (high64,
    # low64), laid out as rmw_zenoh copies it: low64 first, each half little-endian.
    assert entity_gid("") == bytes.fromhex("7f498d4624c30160d8984701d306aa99")
    # A map publisher's token (202 bytes, XXH3's 129-240 byte path), hashed by ppxxh 1.0.0, a
    # pure-Python xxHash, outside this code: 0x79c59cd0478bc830_22a1be0c2c18b758.
    token = (
        "@ros2_lv/0/a1b2c3d4e5f60718293a4b5c6d7e8f90/0/1/MP/%/%/localmap_mapper/%local_map/"
        "nav_msgs::msg::dds_::OccupancyGrid_/"
        "RIHS01_8d348150c12913a31ee0ec170fbf25089e4745d17035792a1ba94d6f0bc0cfc7/:1:,1:,:,:,,"
    )
    assert entity_gid(token) == bytes.fromhex("58b7182c0cbea12230c88b47d09cc579")


@pytest.mark.parametrize("reliability", [Reliability.RELIABLE, Reliability.BEST_EFFORT])
def test_a_latched_copy_caches_the_qos_depth(router: Router, reliability: Reliability) -> None:
    """As rmw_zenoh's TRANSIENT_LOCAL publisher: a cache of the QoS depth (a late reader gets
    the last three of five), RELIABLE or not."""
    a, b = router.client(), router.client()
    node = RmwNode(a, "depth_test")
    qos = QoS(depth=3, reliability=reliability, durability=Durability.TRANSIENT_LOCAL)
    rl = RateLimitedLog(logging.getLogger("test"))
    copies = Ros2Copies(a, "deep", OccupancyGrid, qos, rl, bridge_key=None, node=node)
    assert copies.rmw is not None
    key = copies.rmw.key
    live: queue.Queue[zenoh.Sample] = queue.Queue()
    late_got: queue.Queue[zenoh.Sample] = queue.Queue()
    late = None
    copies.put(lambda: b"1", 1)  # nobody listens: kept, and sent once someone does
    sub = b.declare_subscriber(key, live.put)
    try:
        received = [live.get(timeout=10)]  # the listener is matched: every put goes out now
        for n in range(2, 6):
            copies.put(functools.partial(str.encode, str(n)), n)
        received += [live.get(timeout=10) for _ in range(4)]
        assert [s.payload.to_bytes() for s in received] == [b"1", b"2", b"3", b"4", b"5"]
        late = rmw_late_reader(b, key, late_got.put, depth=10)
        history = sorted(late_got.get(timeout=10).payload.to_bytes() for _ in range(3))
        assert history == [b"3", b"4", b"5"]
        copies.put(lambda: b"6", 6)  # the next one is live: no fourth sample was cached
        assert late_got.get(timeout=10).payload.to_bytes() == b"6"
    finally:
        undeclare_all(late, sub, copies, node)
        a.close()
        b.close()
