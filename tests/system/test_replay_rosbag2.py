"""``localmap replay`` on bags that ROS 2 recorded, and odometry through ``localmap record``.

The bags are written by an independent writer (rosbags' rosbag2 writer, in both storages:
sqlite3, the default up to Humble, and MCAP, the default since Iron) holding messages
serialized by ROS 2's own type support (rclpy.serialization on the Kilted wheels' sensor_msgs
and nav_msgs): urg_node's ``/scan`` beside a base's ``/odom``, for a robot driving a circle at a
known speed and turn rate, recorded years ago. Replayed into a real mapper (a subprocess on a
loopback router), every grid it makes carries the recorded pose of its scan's stamp, on the
replay's clock. Every wait is on a line, a sample or a process exit; every process is stopped.
"""

from __future__ import annotations

import array
import math
import signal
import sqlite3
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from common.messages import decode_grid, decode_scan, decode_status
from common.odometry import Odometry, decode_odometry, encode_odometry
from common.status import MapperStatus
from localmap.replay.__main__ import main as replay_main
from tests.conftest import Router, Service
from tests.rclpy_support import rclpy_serialization
from tests.ros2_support import rclpy_class
from tests.support.samples import Samples, decoded, raw
from tests.support.sync import matched_publisher

TS = get_typestore(Stores.ROS2_JAZZY)
T0 = 1_700_000_000 * 10**9  # the first scan's stamp: November 2023, years before any "now"
V, W = 0.4, 0.5  # m/s and rad/s: a circle of 0.8 m radius, 2 rad in the recording
SCANS = 40
SCAN_NS = 100_000_000  # urg_node on a URG-04LX: 10 Hz
ODOM_NS = 50_000_000  # the base's odometry: 20 Hz, a sample at every scan's stamp
BEAMS = 181
SCAN_LAG_NS = 112_000_000  # a scan reaches the recorder after its sweep (0.1 s) and the link
ODOM_LAG_NS = 3_000_000


def pose(stamp_ns: int) -> tuple[float, float, float]:
    """The robot's pose at ``stamp_ns``: on the circle from the origin, heading +x at T0."""
    yaw = W * (stamp_ns - T0) / 1e9
    return V / W * math.sin(yaw), V / W * (1.0 - math.cos(yaw)), yaw


def scan_stamp(k: int) -> int:
    return T0 + k * SCAN_NS


def ranges_of(k: int) -> np.ndarray:
    """Scan ``k``'s readings: a wall 2.5 m away, a little different in each scan."""
    return (2.5 + 0.01 * np.sin(np.arange(BEAMS) * 0.3 + k)).astype(np.float32)


def intensities_of(k: int) -> np.ndarray:
    return ((np.arange(BEAMS) * 7 + k) % 1000).astype(np.float32)


def _stamp(msg: Any, ns: int) -> None:
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 10**9)


def laser_scan(k: int) -> bytes:
    """urg_node's LaserScan of scan ``k``, serialized by rclpy."""
    msg = rclpy_class("sensor_msgs/msg/LaserScan")()
    _stamp(msg, scan_stamp(k))
    msg.header.frame_id = "laser"
    msg.angle_min, msg.angle_max = -math.pi / 2, math.pi / 2
    msg.angle_increment = math.pi / (BEAMS - 1)  # 2π/360: a whole fraction of a turn
    msg.time_increment = 0.1 / 360
    msg.scan_time = 0.1
    msg.range_min, msg.range_max = 0.02, 5.6
    msg.ranges = array.array("f", ranges_of(k).tolist())
    msg.intensities = array.array("f", intensities_of(k).tolist())
    return bytes(rclpy_serialization().serialize_message(msg))


def odometry(stamp_ns: int) -> bytes:
    """The base's nav_msgs/Odometry at ``stamp_ns``, serialized by rclpy."""
    msg = rclpy_class("nav_msgs/msg/Odometry")()
    _stamp(msg, stamp_ns)
    msg.header.frame_id, msg.child_frame_id = "odom", "base_footprint"
    x, y, yaw = pose(stamp_ns)
    p = msg.pose.pose
    p.position.x, p.position.y = x, y
    p.orientation.z, p.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    msg.twist.twist.linear.x, msg.twist.twist.angular.z = V, W
    msg.pose.covariance = [0.01 * i for i in range(36)]  # (not ours to read)
    return bytes(rclpy_serialization().serialize_message(msg))


def odom_stamps() -> list[int]:
    """From 0.3 s before the first scan to past the last one's sweep."""
    first, last = T0 - 6 * ODOM_NS, scan_stamp(SCANS - 1) + 4 * ODOM_NS
    return list(range(first, last + 1, ODOM_NS))


def write_bag(path: Path, storage: StoragePlugin, *, with_odometry: bool = True) -> Path:
    """A rosbag2 bag as ``ros2 bag record /scan /odom`` leaves it: messages in the order the
    recorder received them, each at its receive time."""
    messages: list[tuple[int, str, bytes]] = [
        (scan_stamp(k) + SCAN_LAG_NS, "/scan", laser_scan(k)) for k in range(SCANS)
    ]
    if with_odometry:
        messages += [(t + ODOM_LAG_NS, "/odom", odometry(t)) for t in odom_stamps()]
    messages.sort()
    with Writer(path, version=8, storage_plugin=storage) as w:
        conns = {
            "/scan": w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=TS),
            "/odom": w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=TS),
        }
        for log_time, topic, data in messages:
            w.write(conns[topic], log_time, data)
    return path


@pytest.fixture(scope="module")
def router() -> Iterator[Router]:
    yield from Router.opened()


@dataclass
class Replayed:
    grids: dict[int, Any]  # by scan seq: the mapper's grids
    scans: list[Any]  # the replayed Scan v1s
    status: MapperStatus
    closing: str


def _all_in(s: MapperStatus) -> bool:
    """The mapper has had every scan and every odometry sample of the bag (used or refused;
    the last samples can come after the last scan)."""
    return s.received >= SCANS and s.odom_in + sum(s.odom_rejected.values()) >= len(odom_stamps())


def replay_into_mapper(router: Router, bag: Path, prefix: str, *args: str) -> Replayed:
    session = router.client()
    procs: list[Service] = []
    try:
        grids = Samples(session, f"{prefix}/grid", decoded(decode_grid))
        scans = Samples(session, f"{prefix}/scan", decoded(decode_scan))
        status = Samples(session, f"{prefix}/status/mapper", decoded(decode_status))
        mapper = Service(["-m", "mapper_service", "--prefix", prefix, *router.client_args])
        procs.append(mapper)
        mapper.wait_for("mapper ready")
        play = ["-m", "localmap.replay", str(bag), "--prefix", prefix, "--wait", *args]
        player = Service([*play, *router.client_args])
        procs.append(player)
        player.wait_for(rf"^replay ready: .* -> {prefix}/scan, {prefix}/odom at 1x")
        assert player.proc is not None and player.proc.wait(60) == 0, player.output()
        closing = player.wait_for(r"^replayed .*").group(0)
        scans.wait_count(SCANS)
        got = status.wait(lambda s: _all_in(MapperStatus.parse(s)), timeout=20)
        last = grids.values()[-1].seq if grids.values() else -1
        mapper.stop()
        return Replayed(
            grids={g.scan_seq: g for g in grids.values() if not g.stale},
            scans=scans.values(),
            status=MapperStatus.parse(got),
            closing=f"{closing} (last grid {last})",
        )
    finally:
        for p in procs:
            p.stop()
        session.close()


@pytest.mark.parametrize(
    ("storage", "whole"),
    [
        (StoragePlugin.SQLITE3, True),
        (StoragePlugin.SQLITE3, False),
        (StoragePlugin.MCAP, True),
        (StoragePlugin.MCAP, False),
    ],
    ids=["sqlite3-directory", "sqlite3-file", "mcap-directory", "mcap-file"],
)
def test_a_rosbag2_bag_replays_into_the_mapper_with_its_poses(
    router: Router, tmp_path: Path, storage: StoragePlugin, whole: bool
) -> None:
    """The bag (the directory ``ros2 bag record`` made, or its one storage file) replays into a
    mapper: every scan back as a Scan v1 (ranges and intensities as recorded), every odometry
    sample taken (none refused: the stamps are on the replay's clock, so none is "old"), and
    every grid placed at the recorded pose of its scan's stamp, its stamp the recorded one
    moved by the one offset of the pass."""
    bag = write_bag(tmp_path / "bag", storage)
    files = sorted(p for p in bag.iterdir() if p.suffix in (".db3", ".mcap"))
    assert len(files) == 1
    prefix = f"r{storage.name.lower()}{int(whole)}"
    got = replay_into_mapper(router, bag if whole else files[0], prefix)
    n_odom = len(odom_stamps())
    assert got.closing.startswith(f"replayed {SCANS} scans, {n_odom} odometry in"), got.closing

    # The scans, as urg_node's LaserScans said, on one clock moved by one offset.
    assert [s.seq for s in got.scans] == list(range(SCANS))
    offset = got.scans[0].stamp_ns - scan_stamp(0)
    assert offset > 0  # (recorded years ago)
    for k, s in enumerate(got.scans):
        assert s.stamp_ns == scan_stamp(k) + offset
        assert s.frame_id == "laser"
        np.testing.assert_array_equal(s.ranges, ranges_of(k))
        np.testing.assert_array_equal(s.intensities, intensities_of(k))

    # The mapper's account: every odometry sample used, none refused.
    st = got.status
    assert st.odom_in == n_odom and st.odom_rejected == {}, st
    assert st.deskew_skipped == {}, st
    not_mapped = st.dropped + st.rejected_total
    assert len(got.grids) == SCANS - not_mapped >= SCANS // 2, (len(got.grids), st)
    for k, g in got.grids.items():
        assert g.stamp_ns == scan_stamp(k) + offset
        assert g.odom is not None, k
        x, y, yaw = pose(scan_stamp(k))
        assert g.odom.frame_id == "odom"
        assert g.odom.pose.x == pytest.approx(x, abs=1e-9), k
        assert g.odom.pose.y == pytest.approx(y, abs=1e-9), k
        assert g.odom.pose.yaw == pytest.approx(yaw, abs=1e-9), k
    assert st.deskewed >= len(got.grids)
    # (the robot really moved: the last grid is placed 2 rad round the circle)
    assert max(got.grids) >= SCANS - 3 and got.grids[max(got.grids)].odom.pose.yaw > 1.8


def test_a_bag_without_odometry_replays_its_scans_and_says_so(
    router: Router, tmp_path: Path
) -> None:
    bag = write_bag(tmp_path / "bag", StoragePlugin.SQLITE3, with_odometry=False)
    session = router.client()
    try:
        scans = Samples(session, "noodom/scan", decoded(decode_scan))
        play = ["-m", "localmap.replay", str(bag), "--prefix", "noodom", "--rate", "10"]
        player = Service([*play, *router.client_args])
        try:
            player.wait_for(r"^no odometry on /odom in .*: replaying the scans only")
            player.wait_for(r"^replay ready: .* -> noodom/scan at 10x$")
            assert player.proc is not None and player.proc.wait(30) == 0, player.output()
            player.wait_for(rf"^replayed {SCANS} scans in")
        finally:
            player.stop()
        got = scans.wait_count(SCANS)
        assert [s.stamp_ns for s in got] == [scan_stamp(k) for k in range(SCANS)]  # as recorded
    finally:
        session.close()


def test_other_topic_names(router: Router, tmp_path: Path) -> None:
    """``--scan-topic`` and ``--odom-topic`` name the bag's topics; the defaults then find
    neither."""
    bag = tmp_path / "bag"
    with Writer(bag, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        scan = w.add_connection("/front/scan", "sensor_msgs/msg/LaserScan", typestore=TS)
        odom = w.add_connection("/wheel/odom", "nav_msgs/msg/Odometry", typestore=TS)
        w.write(odom, T0, odometry(T0 - ODOM_NS))
        w.write(scan, T0 + 1, laser_scan(0))
    session = router.client()
    try:
        scans = Samples(session, "named/scan", decoded(decode_scan))
        odoms = Samples(session, "named/odom", decoded(decode_odometry))
        play = ["-m", "localmap.replay", str(bag), "--prefix", "named", "--wait"]
        topics = ["--scan-topic", "/front/scan", "--odom-topic", "/wheel/odom"]
        player = Service([*play, *topics, *router.client_args])
        try:
            assert player.proc is not None and player.proc.wait(30) == 0, player.output()
            player.wait_for(r"^replayed 1 scans, 1 odometry in")
        finally:
            player.stop()
        (s,) = scans.wait_count(1)
        (o,) = odoms.wait_count(1)
        assert s.stamp_ns - o.stamp_ns == ODOM_NS  # one clock for both
        assert (o.frame_id, o.child_frame_id) == ("odom", "base_footprint")
        assert (o.vx, o.vy, o.wz) == (V, 0.0, W)
    finally:
        session.close()


# --- bags that cannot be replayed: one line, exit 1, no Zenoh session ---------------------------


def _refused(capfd: pytest.CaptureFixture[str], *args: str) -> str:
    assert replay_main([*args, "-m", "peer", "--no-multicast-scouting"]) == 1
    out, err = capfd.readouterr()
    assert "Traceback" not in err and not out, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def test_bags_that_cannot_be_read_are_refused_in_one_line(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    line = _refused(capfd, str(empty))
    assert "a directory with no .db3 or .mcap file" in line, line

    other = tmp_path / "other.db3"  # an sqlite3 file, but no rosbag2 bag
    with sqlite3.connect(other) as db:
        db.execute("CREATE TABLE t (x)")
    db.close()
    line = _refused(capfd, str(other))
    assert "an sqlite3 file that is not a rosbag2 bag (no such table: topics)" in line, line

    compressed = tmp_path / "compressed"
    compressed.mkdir()
    (compressed / "compressed_0.db3.zstd").write_bytes(b"\x28\xb5\x2f\xfd")
    line = _refused(capfd, str(compressed))
    assert "a compressed rosbag2 bag" in line, line

    cut = write_bag(tmp_path / "cut", StoragePlugin.SQLITE3)
    db3 = next(cut.glob("*.db3"))
    db3.write_bytes(db3.read_bytes()[:100])  # the sqlite3 header, then nothing
    line = _refused(capfd, str(cut))
    assert line.startswith("localmap replay: error: ") and "nothing to replay" in line, line


# --- a project recording round-trips odometry ------------------------------------------------


def test_record_then_replay_round_trips_odometry_sample_for_sample(
    router: Router, tmp_path: Path
) -> None:
    """Odometry v1 on ``<prefix>/odom`` into ``localmap record`` (nav_msgs/Odometry on
    ``/odom``, which rosbags and rclpy read back as the same samples), and ``localmap replay``
    puts every sample back on ``<prefix>/odom``: the same poses, twists and frames, every
    interval as recorded."""
    session = router.client()
    out = tmp_path / "odom.mcap"
    sent = [
        Odometry(
            stamp_ns=T0 + i * ODOM_NS + (i % 3) * 7_000_000,  # (irregular, as real odometry)
            frame_id="odom",
            child_frame_id="base_link",
            x=pose(T0 + i * ODOM_NS)[0],
            y=pose(T0 + i * ODOM_NS)[1],
            yaw=math.remainder(pose(T0 + i * ODOM_NS)[2] * 6, math.tau),  # (round the wrap)
            vx=V,
            vy=0.0,
            wz=W * 6,
        )
        for i in range(30)
    ]
    procs: list[Service] = []
    try:
        rec = Service(["-m", "localmap.record", str(out), *router.client_args])
        procs.append(rec)
        rec.wait_for(r"^recording .* localmap/odom into ")
        # (once the recorder's subscription has reached this publisher: a sample put before
        # that goes nowhere, and the recorder could not count what never came)
        pub = matched_publisher(session, "localmap/odom", block=True)
        for o in sent:
            pub.put(encode_odometry(o))
        rec.wait_for(rf"recording: 0 scans, 0 grids, {len(sent)} odometry, ", timeout=30)
        assert rec.stop(signal.SIGINT) == 0, rec.output()
        rec.wait_for(rf"^wrote .*: 0 scans, 0 grids, {len(sent)} odometry, ")
        pub.undeclare()

        # Read back by rosbags and rclpy: nav_msgs/msg/Odometry, sample for sample.
        deserialize = rclpy_serialization().deserialize_message
        cls = rclpy_class("nav_msgs/msg/Odometry")
        with AnyReader([out], default_typestore=TS) as reader:
            (conn,) = [c for c in reader.connections if c.topic == "/odom"]
            assert conn.msgtype == "nav_msgs/msg/Odometry"
            rows: list[tuple[Any, bytes]] = [
                (reader.deserialize(data, conn.msgtype), bytes(data))
                for _, _, data in reader.messages(connections=[conn])
            ]
        assert len(rows) == len(sent)
        for (theirs, data), o in zip(rows, sent, strict=True):
            ros = deserialize(data, cls)
            m: Any
            for m in (theirs, ros):
                assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == o.stamp_ns
                assert (m.pose.pose.position.x, m.pose.pose.position.y) == (o.x, o.y)
                q = m.pose.pose.orientation
                assert math.atan2(2 * q.w * q.z, 1 - 2 * q.z * q.z) == pytest.approx(o.yaw)
                assert (m.twist.twist.linear.x, m.twist.twist.angular.z) == (o.vx, o.wz)

        back = Samples(session, "again/odom", decoded(decode_odometry))
        waiter = Samples(session, "again/scan", raw)  # what --wait waits for
        play = ["-m", "localmap.replay", str(out), "--prefix", "again", "--wait"]
        player = Service([*play, *router.client_args])
        procs.append(player)
        assert player.proc is not None and player.proc.wait(30) == 0, player.output()
        player.wait_for(rf"^replayed 0 scans, {len(sent)} odometry in")
        got = back.wait_count(len(sent))
        waiter.close()
    finally:
        for p in procs:
            p.stop()
        session.close()
    offset = got[0].stamp_ns - sent[0].stamp_ns
    for a, b in zip(got, sent, strict=True):
        assert a.stamp_ns - b.stamp_ns == offset  # every interval as recorded
        assert (a.frame_id, a.child_frame_id) == (b.frame_id, b.child_frame_id)
        assert (a.x, a.y, a.vx, a.vy, a.wz) == (b.x, b.y, b.vx, b.vy, b.wz)
        assert a.yaw == pytest.approx(b.yaw, abs=1e-12)
