"""``localmap record`` and ``localmap replay`` on a live emulated session.

One 5 s recording is made per module: a private router, the emulator, the scanner and the
mapper (subprocesses, the mapper with a robot mount so that it publishes ``/tf_static``), and
``localmap record`` until it has five seconds, then Ctrl-C. The tests read it back with rosbags
(an independent MCAP + CDR reader), mcap_ros2 and ROS 2's own rclpy, check the rosbag2 channel
metadata and metadata record, replay it into a fresh mapper, and damage it. Every wait is on a
log line, a sample or a process exit; every process is stopped.
"""

from __future__ import annotations

import os
import re
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import lz4.frame  # type: ignore[import-untyped]
import numpy as np
import pytest
import zenoh
import zstandard
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from common.messages import Grid, Scan, decode_grid, decode_scan, decode_status, encode_grid
from common.ros2.messages import LASER_SCAN, OCCUPANCY_GRID
from common.ros2.messages import TF_MESSAGE as TF
from common.status import MapperStatus
from localmap.record.bag import (
    CHUNK_LIMIT,
    GRID_TOPIC,
    SCAN_TOPIC,
    TF_STATIC_TOPIC,
    BagError,
    BagMessage,
    BagWriter,
    read_bag,
)
from scanner_service.emulator import DeviceConfig, Emulator
from tests.conftest import ROOT, Router, Service
from tests.rclpy_support import rclpy_serialization, share_json
from tests.ros2_support import (
    check_laser_scan,
    check_occupancy_grid,
    check_tf_message,
    rclpy_class,
)
from tests.support.samples import Samples, decoded, with_encoding
from tests.support.services import MOUNT_ARGS, MOUNT_POSE
from tests.support.uncovered import uncovered

TS = get_typestore(Stores.ROS2_JAZZY)

# "recording: N scans, M grids, SIZE, T s" five seconds in, with N ≥ 40 and M ≥ 30
ENOUGH = r"recording: (?:[4-9]\d|\d{3,}) scans, (?:[3-9]\d|\d{3,}) grids, .*, (?:[5-9]|\d\d+)\.\d s"
SUMMARY = r"wrote .*: (\d+) scans, (\d+) grids"


@dataclass
class Live:
    router: Router
    path: Path
    scans: int  # as the recorder's summary line says
    grids: int
    msgpack_scans: dict[int, Scan]  # everything the test saw on the network, by stamp
    msgpack_grids: dict[int, Grid]


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    tmp = tmp_path_factory.mktemp("record")
    router = Router()
    emu = Emulator(DeviceConfig(period=0.05), link=tmp / "hokuyo")
    procs: list[Service] = []
    session = router.client()
    try:
        emu.start()
        scans, grids = (
            Samples(session, "localmap/scan", with_encoding),
            Samples(session, "localmap/grid", with_encoding),
        )
        for args, ready in (
            (["-m", "scanner_service", "--port", str(emu.link)], "scanner ready"),
            (["-m", "mapper_service", *MOUNT_ARGS], "mapper ready"),
        ):
            procs.append(Service([*args, *router.client_args]))
            procs[-1].wait_for(ready)
        out = tmp / "session.mcap"
        rec = Service(["-m", "localmap.record", str(out), *router.client_args])
        procs.append(rec)
        ready = r"^recording localmap/scan, localmap/scan/\*, localmap/grid and localmap/odom into "
        rec.wait_for(ready)
        rec.wait_for(ENOUGH, timeout=30)
        assert rec.stop(signal.SIGINT) == 0, rec.lines
        m = rec.wait_for(SUMMARY)
        for p in procs:
            p.stop()
        yield Live(
            router=router,
            path=out,
            scans=int(m.group(1)),
            grids=int(m.group(2)),
            msgpack_scans={s.stamp_ns: s for s in (decode_scan(p) for p, _ in scans.values())},
            msgpack_grids={g.stamp_ns: g for g in (decode_grid(p) for p, _ in grids.values())},
        )
    finally:
        for p in procs:
            p.stop()
        emu.stop()
        session.close()
        router.close()


def exit_code(svc: Service, timeout: float) -> int:
    assert svc.proc is not None
    return svc.proc.wait(timeout)


def recorded(path: Path, topic: str) -> list[BagMessage]:
    with path.open("rb") as f:
        return list(read_bag(f, {topic}))


# --- the file ----------------------------------------------------------------------------------


def test_recording_opens_with_rosbags(live: Live) -> None:
    counts = {SCAN_TOPIC: 0, GRID_TOPIC: 0, TF_STATIC_TOPIC: 0}
    with AnyReader([live.path], default_typestore=TS) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types == {SCAN_TOPIC: LASER_SCAN, GRID_TOPIC: OCCUPANCY_GRID, TF_STATIC_TOPIC: TF}
        for conn, log_time, raw in reader.messages():
            msg: Any = reader.deserialize(raw, conn.msgtype)
            if conn.topic == TF_STATIC_TOPIC:
                check_tf_message(msg, "base_link", "laser", MOUNT_POSE)
                counts[conn.topic] += 1
                continue
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            if conn.topic == SCAN_TOPIC:
                check_laser_scan(msg, live.msgpack_scans[stamp])
                assert msg.ranges.size == 682
            else:
                check_occupancy_grid(msg, live.msgpack_grids[stamp])
                assert (msg.info.width, msg.info.height) == (300, 300)
            assert abs(log_time - stamp) < 5e9  # received within seconds of its stamp
            counts[conn.topic] += 1
    assert counts == {SCAN_TOPIC: live.scans, GRID_TOPIC: live.grids, TF_STATIC_TOPIC: 1}
    assert live.scans >= 40 and live.grids >= 30


def test_file_is_ros2_profile_with_publish_time_the_stamp(live: Live) -> None:
    from mcap.reader import make_reader

    with live.path.open("rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary is not None
        assert {s.name: s.encoding for s in summary.schemas.values()} == {
            LASER_SCAN: "ros2msg",
            OCCUPANCY_GRID: "ros2msg",
            TF: "ros2msg",
        }
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        assert summary.statistics is not None and summary.statistics.chunk_count >= 2
    for m in recorded(live.path, SCAN_TOPIC):
        assert m.publish_time_ns == live.msgpack_scans[_stamp(m)].stamp_ns


def test_mcap_ros2_decodes_it_too(live: Live) -> None:
    """A third CDR implementation (Foxglove's, which builds its decoder from the file's own
    message definitions) reads every message."""
    decoder = pytest.importorskip("mcap_ros2.decoder")
    from mcap.reader import make_reader

    counts = {SCAN_TOPIC: 0, GRID_TOPIC: 0}
    with live.path.open("rb") as f, uncovered():  # its decoder is pure Python, none of it ours
        reader = make_reader(f, decoder_factories=[decoder.DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages():
            if channel.topic == TF_STATIC_TOPIC:
                check_tf_message(msg, "base_link", "laser", MOUNT_POSE)
                continue
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            if channel.topic == SCAN_TOPIC:
                got = np.asarray(msg.ranges, np.float32).tobytes()
                assert got == live.msgpack_scans[stamp].ranges.tobytes()
            else:
                assert bytes(np.asarray(msg.data, np.int8)) == bytes(live.msgpack_grids[stamp].data)
            counts[channel.topic] += 1
    assert counts == {SCAN_TOPIC: live.scans, GRID_TOPIC: live.grids}


def test_rclpy_decodes_every_recorded_message(live: Live) -> None:
    """ROS 2's own type support reads the file's scans and maps as the msgpack messages were
    (TFMessage has no wheel: rosbags and mcap_ros2 read it above)."""
    rclpy = rclpy_serialization()
    counts = {SCAN_TOPIC: 0, GRID_TOPIC: 0}
    tables: dict[str, Any] = {SCAN_TOPIC: live.msgpack_scans, GRID_TOPIC: live.msgpack_grids}
    checks: dict[str, Any] = {SCAN_TOPIC: check_laser_scan, GRID_TOPIC: check_occupancy_grid}
    with live.path.open("rb") as f:
        for m in read_bag(f, {SCAN_TOPIC, GRID_TOPIC}):
            msg = rclpy.deserialize_message(m.data, rclpy_class(m.type_name))
            checks[m.topic](msg, tables[m.topic][_stamp(m)])
            counts[m.topic] += 1
    assert counts == {SCAN_TOPIC: live.scans, GRID_TOPIC: live.grids}


def test_channels_carry_rosbag2_qos_and_type_hashes(live: Live) -> None:
    import yaml
    from mcap.reader import make_reader

    with live.path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    channels = {c.topic: c for c in summary.channels.values()}
    assert set(channels) == {SCAN_TOPIC, GRID_TOPIC, TF_STATIC_TOPIC}
    qos = {t: yaml.safe_load(c.metadata["offered_qos_profiles"]) for t, c in channels.items()}

    def policies(topic: str) -> list[tuple[int, ...]]:
        # rmw enums: reliability 1 reliable; durability 1 transient local, 2 volatile; history
        # 1 keep last
        return [(q["reliability"], q["durability"], q["history"], q["depth"]) for q in qos[topic]]

    assert policies(GRID_TOPIC) == [(1, 1, 1, 1)]
    assert policies(TF_STATIC_TOPIC) == [(1, 1, 1, 1)]
    assert policies(SCAN_TOPIC) == [(1, 2, 1, 20)]
    for q in qos[GRID_TOPIC] + qos[SCAN_TOPIC]:
        assert q["deadline"] == {"sec": 9_223_372_036, "nsec": 854_775_807}
        assert q["liveliness"] == 1 and q["avoid_ros_namespace_conventions"] is False
    for c in channels.values():  # rosbags' hashes, then those the ROS 2 packages ship
        assert c.metadata["topic_type_hash"] == TS.hash_rihs01(summary.schemas[c.schema_id].name)
    for topic in (SCAN_TOPIC, GRID_TOPIC):  # tf2_msgs has no wheel
        type_name = summary.schemas[channels[topic].schema_id].name
        shipped = share_json(type_name)["type_hashes"][0]["hash_string"]
        assert channels[topic].metadata["topic_type_hash"] == shipped


def test_rosbag2_metadata_record_matches_the_file(live: Live) -> None:
    import yaml
    from mcap.reader import make_reader

    with live.path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        records = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
    assert summary is not None and summary.statistics is not None and len(records) == 1
    assert records[0].metadata["ROS_DISTRO"] == "kilted"
    doc = yaml.safe_load(records[0].metadata["serialized_metadata"])
    info = doc["rosbag2_bagfile_information"]
    stats = summary.statistics
    assert info["version"] == 8 and info["storage_identifier"] == "mcap"
    assert info["message_count"] == stats.message_count
    assert info["starting_time"]["nanoseconds_since_epoch"] == stats.message_start_time
    assert info["duration"]["nanoseconds"] == stats.message_end_time - stats.message_start_time
    assert info["relative_file_paths"] == [live.path.name] and info["ros_distro"] == "kilted"
    channels = {c.id: c for c in summary.channels.values()}
    in_file = {channels[i].topic: n for i, n in stats.channel_message_counts.items()}
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert {name: t["message_count"] for name, t in topics.items()} == in_file
    for c in channels.values():
        meta = topics[c.topic]["topic_metadata"]
        assert meta["type"] == summary.schemas[c.schema_id].name
        assert meta["serialization_format"] == "cdr"
        assert meta["offered_qos_profiles"] == c.metadata["offered_qos_profiles"]
        assert meta["type_description_hash"] == c.metadata["topic_type_hash"]


def test_rosbags_reads_the_metadata_record_as_a_bags_metadata_yaml(
    live: Live, tmp_path: Path
) -> None:
    """An independent parser of rosbag2's metadata (rosbags' rosbag2 reader): the record's
    YAML, written as the ``metadata.yaml`` of a bag directory beside the file, opens it with
    every topic's type, count, QoS and type hash."""
    import shutil

    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader

    with live.path.open("rb") as f:
        record = next(m for m in make_reader(f).iter_metadata() if m.name == "rosbag2")
    bag = tmp_path / "bag"
    bag.mkdir()
    shutil.copy(live.path, bag / live.path.name)
    (bag / "metadata.yaml").write_text(record.metadata["serialized_metadata"])
    with Reader(bag) as reader:
        got = {c.topic: (c.msgtype, c.msgcount, c.digest) for c in reader.connections}
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}  # type: ignore[union-attr]
        assert sum(1 for _ in reader.messages()) == live.scans + live.grids + 1
    assert got == {
        SCAN_TOPIC: (LASER_SCAN, live.scans, TS.hash_rihs01(LASER_SCAN)),
        GRID_TOPIC: (OCCUPANCY_GRID, live.grids, TS.hash_rihs01(OCCUPANCY_GRID)),
        TF_STATIC_TOPIC: (TF, 1, TS.hash_rihs01(TF)),
    }
    durability = {t: [q.durability.name for q in profiles] for t, profiles in qos.items()}
    assert durability == {
        SCAN_TOPIC: ["VOLATILE"],
        GRID_TOPIC: ["TRANSIENT_LOCAL"],
        TF_STATIC_TOPIC: ["TRANSIENT_LOCAL"],
    }


def _stamp_of(data: bytes) -> int:
    """The header stamp of a little-endian CDR LaserScan or OccupancyGrid, in ns."""
    sec = int.from_bytes(data[4:8], "little", signed=True)
    nsec = int.from_bytes(data[8:12], "little")
    return sec * 1_000_000_000 + nsec


def _stamp(m: BagMessage) -> int:
    return _stamp_of(m.data)


# --- replay ------------------------------------------------------------------------------------


def replay(live: Live, *args: str) -> Service:
    svc = Service(["-m", "localmap.replay", *args, *live.router.client_args])
    return svc


def test_replay_into_a_fresh_mapper_gives_the_recorded_grids(live: Live) -> None:
    """The fresh mapper runs with its defaults, the scan-rate ceiling included: a replay that
    falls behind slips its clock instead of catching up in a burst (which the ceiling would
    rightly throttle, the last scan among them), so every replayed scan is mapped or counted
    by the mapper under its cause, and every grid it made is the recorded one, bit for bit."""
    session = live.router.client()
    procs: list[Service] = []
    try:
        grids = Samples(session, "again/grid", with_encoding)
        cdr = Samples(session, "scan", with_encoding)
        status = Samples(session, "again/status/mapper", decoded(decode_status))
        args = ["--prefix", "again", *MOUNT_ARGS]
        mapper = Service(["-m", "mapper_service", *args, *live.router.client_args])
        procs.append(mapper)
        mapper.wait_for("mapper ready")
        scans_in = recorded(live.path, SCAN_TOPIC)
        last = _stamp(scans_in[-1])
        span = (scans_in[-1].log_time_ns - scans_in[0].log_time_ns) / 1e9
        player = replay(
            live, str(live.path), "--prefix", "again", "--wait", "--rate", "2", "--ros2"
        )
        procs.append(player)
        player.wait_for(r"^replay ready: .* -> again/scan, scan, tf_static at 2x")
        t0 = time.monotonic()
        assert exit_code(player, 30) == 0
        took = time.monotonic() - t0
        player.stop()
        assert player.wait_for(r"^replayed (\d+) scans in").group(1) == str(live.scans)
        assert took >= span / 2 * 0.9, (took, span)  # the recorded pace, twice as fast
        grids.wait(lambda s: decode_grid(s[0]).stamp_ns == last)
        # The mapper's own account, once it has taken every replayed scan in.
        counts = status.wait(lambda st: MapperStatus.parse(st).received >= live.scans, timeout=20)
        mapper.stop()
    finally:
        for p in procs:
            p.stop()
        session.close()

    # The recorded LaserScan bytes went out on the bridge key as they were.
    assert [p for p, _ in cdr.values()] == [m.data for m in scans_in]
    fresh = MapperStatus.parse(counts)
    assert fresh.received == live.scans
    # Every scan was mapped, or counted as not mapped with its cause (replaced by a newer one
    # in the mailbox on a loaded machine; refused or throttled by kind).
    made = {g.stamp_ns: g for g in (decode_grid(p) for p, _ in grids.values()) if not g.stale}
    not_mapped = fresh.dropped + fresh.rejected_total
    assert len(made) == live.scans - not_mapped, (len(made), live.scans, fresh)
    # The same scan stamps give the same cells, bit for bit; a recorded grid the fresh mapper
    # did not make is one of the scans it counted.
    missing = 0
    replayed = {_stamp(m) for m in scans_in}
    for m in recorded(live.path, GRID_TOPIC):
        stamp = _stamp(m)
        original = live.msgpack_grids[stamp]
        if original.stale or stamp not in replayed:
            continue  # a stale grid has no scan; the recorder joined after this one's scan
        if stamp not in made:
            missing += 1
            continue
        np.testing.assert_array_equal(made[stamp].data, original.data)
    assert missing <= not_mapped, (missing, fresh)
    assert last in made


def test_replay_with_grids(live: Live) -> None:
    session = live.router.client()
    try:
        grids, cdr, scans = (
            Samples(session, "g/grid", with_encoding),
            Samples(session, "local_map", with_encoding),
            Samples(session, "g/scan", with_encoding),
        )
        player = replay(live, str(live.path), "--prefix", "g", "--grids", "--rate", "4", "--ros2")
        try:
            player.wait_for(
                "replay ready: .* -> g/scan, scan, g/grid, g/costmap, local_map, local_costmap, "
                "tf_static at 4x"
            )
            assert exit_code(player, 30) == 0
        finally:
            player.stop()
        assert player.wait_for(r"^replayed (\d+) scans, (\d+) grids in").groups() == (
            str(live.scans),
            str(live.grids),
        )
        # the publishers were declared before "ready", and the tap before them: nothing is lost
        grids.wait_count(live.grids)
        cdr.wait_count(live.grids)
        scans.wait_count(live.scans)
    finally:
        session.close()
    recorded_grids = recorded(live.path, GRID_TOPIC)
    assert [p for p, _ in cdr.values()] == [m.data for m in recorded_grids]
    for (payload, enc), m in zip(grids.values(), recorded_grids, strict=True):
        g = decode_grid(payload)
        original = live.msgpack_grids[_stamp(m)]
        assert enc == Grid.ENCODING and g.stamp_ns == original.stamp_ns
        assert (g.width, g.height, g.resolution, g.position) == (300, 300, 0.04, original.position)
        np.testing.assert_array_equal(g.data, original.data)
    for payload, _ in scans.values():
        s = decode_scan(payload)
        original_scan = live.msgpack_scans[s.stamp_ns]
        np.testing.assert_array_equal(s.ranges, original_scan.ranges)
        np.testing.assert_array_equal(s.angles, original_scan.angles)  # rebuilt exactly
        assert s.raw.size == 0
        assert (s.range_min, s.range_max) == (original_scan.range_min, original_scan.range_max)


# --- damage ------------------------------------------------------------------------------------


def many_chunks(live: Live, out: Path) -> list[BagMessage]:
    """The recording rewritten with small chunks, so a cut leaves several whole ones."""
    with live.path.open("rb") as f:
        messages = list(read_bag(f))
    with out.open("wb") as f:
        w = BagWriter(f, chunk_size=16_000)
        for m in messages:
            w.write(m.topic, m.data, log_time_ns=m.log_time_ns, publish_time_ns=m.publish_time_ns)
        w.close()
    return messages


def test_truncated_file_replays_its_readable_part(live: Live, tmp_path: Path) -> None:
    path = tmp_path / "cut.mcap"
    messages = many_chunks(live, path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])

    with path.open("rb") as f, pytest.raises(BagError, match="truncated") as err:
        readable = []
        for m in read_bag(f):
            readable.append(m)
    assert 0 < len(readable) < len(messages) and err.value.messages == len(readable)
    assert readable == messages[: len(readable)]  # a prefix, in order, nothing invented

    n_scans = sum(m.topic == SCAN_TOPIC for m in readable)
    player = replay(live, str(path), "--prefix", "cut", "--rate", "8")
    try:
        assert exit_code(player, 30) == 1
    finally:
        player.stop()
    assert player.wait_for(r"^replayed (\d+) scans in").group(1) == str(n_scans)
    player.wait_for(
        rf"error: .*cut\.mcap is damaged after {n_scans} messages \(the file ends in the "
        r"middle of a record \(truncated\?\)\); replayed the readable part"
    )


def test_corrupt_chunk_and_not_mcap_files(live: Live, tmp_path: Path) -> None:
    path = tmp_path / "flipped.mcap"
    messages = many_chunks(live, path)
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 64] = bytes(b ^ 0xFF for b in data[middle : middle + 64])
    path.write_bytes(bytes(data))
    with path.open("rb") as f, pytest.raises(BagError) as err:
        list(read_bag(f))
    assert 0 < err.value.messages < len(messages)
    # a CRC mismatch, a decompression error, or a record length that runs past the end
    assert not err.value.not_mcap and err.value.reason, err.value.reason

    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not a recording at all\n")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    for bad, reason in ((junk, "not an MCAP file"), (empty, "ends before an MCAP header")):
        player = replay(live, str(bad))
        try:
            assert exit_code(player, 30) == 1
        finally:
            player.stop()
        assert len(player.lines) == 1 and reason in player.lines[0], player.lines
        assert "nothing to replay" in player.lines[0]


# --- the recorder's own rules ------------------------------------------------------------------


def test_existing_file_needs_force(live: Live, tmp_path: Path) -> None:
    path = tmp_path / "exists.mcap"
    path.write_bytes(b"keep me")
    rec = Service(["-m", "localmap.record", str(path), *live.router.client_args])
    try:
        assert exit_code(rec, 30) == 1
    finally:
        rec.stop()
    assert path.read_bytes() == b"keep me"
    assert len(rec.lines) == 1 and "already exists (use --force" in rec.lines[0], rec.lines

    # --force overwrites; SIGTERM closes the file cleanly, and rosbags opens it. Nothing runs
    # now, so the recording is empty, which the recorder reports as a failure (exit 1).
    rec = Service(["-m", "localmap.record", str(path), "--force", *live.router.client_args])
    try:
        rec.wait_for("^recording ")
        assert rec.stop(signal.SIGTERM) == 1, rec.lines
    finally:
        rec.stop()
    rec.wait_for(r"recorded nothing: .*exists\.mcap holds an empty recording")
    with AnyReader([path], default_typestore=TS) as reader:
        assert {c.topic for c in reader.connections} == {SCAN_TOPIC, GRID_TOPIC, TF_STATIC_TOPIC}
        assert reader.message_count == 0


def test_duration_stops_by_itself(live: Live, tmp_path: Path) -> None:
    path = tmp_path / "short.mcap"
    rec = Service(
        ["-m", "localmap.record", str(path), "--duration", "0.2", *live.router.client_args]
    )
    try:
        assert exit_code(rec, 30) == 1  # it stopped by itself, with nothing recorded
    finally:
        rec.stop()
    rec.wait_for("holds an empty recording")
    with path.open("rb") as f:
        assert list(read_bag(f)) == []  # a complete, empty recording (nothing is running)


def test_localmap_command_lists_record_and_replay() -> None:
    from localmap.__main__ import COMMANDS

    assert COMMANDS["record"][0] == "localmap.record.__main__"
    assert COMMANDS["replay"][0] == "localmap.replay.__main__"


# --- bounded memory (issue 12, item 7) ----------------------------------------------------------

GIB = 1 << 30
PEAK_LIMIT_MB = 300
MAGIC = b"\x89MCAP0\r\n"


def _expanding_chunk(compression: str, size: int) -> tuple[bytes, int]:
    """A chunk body whose records expand to ``size`` bytes (one message on channel 1, all
    zeros), compressed piece by piece so the test never holds them; with its CRC."""
    header = struct.pack("<BQHIQQ", 0x05, size - 9, 1, 0, 1, 1)  # MESSAGE record, 22-byte head
    block = bytes(1 << 20)
    crc = zlib.crc32(header)
    if compression == "zstd":
        zc = zstandard.ZstdCompressor(level=3).compressobj()
        parts = [zc.compress(header)]
        feed, flush = zc.compress, zc.flush
    else:
        lc = lz4.frame.LZ4FrameCompressor()
        parts = [lc.begin(), lc.compress(header)]
        feed, flush = lc.compress, lc.flush
    left = size - len(header)
    while left > 0:
        piece = block[: min(left, len(block))]
        parts.append(feed(piece))
        crc = zlib.crc32(piece, crc)
        left -= len(piece)
    parts.append(flush())
    return b"".join(parts), crc


def zip_bomb(path: Path, compression: str, *, declared: int | None = None) -> int:
    """A small MCAP file (header, a channel, one chunk, data end, footer) whose chunk expands to
    1 GiB; ``declared`` is the uncompressed size the chunk says it has (default: the truth)."""
    from mcap.data_stream import RecordBuilder
    from mcap.records import Channel, Chunk, Header

    data, crc = _expanding_chunk(compression, GIB)
    b = RecordBuilder()
    Header(profile="ros2", library="bomb").write(b)
    Channel(id=1, schema_id=0, topic=SCAN_TOPIC, message_encoding="cdr", metadata={}).write(b)
    Chunk(
        compression=compression,
        data=data,
        message_start_time=1,
        message_end_time=1,
        uncompressed_crc=crc,
        uncompressed_size=GIB if declared is None else declared,
    ).write(b)
    return finish_mcap(b, path)


def finish_mcap(b: Any, path: Path) -> int:
    """Data end, footer and the magics around the records built in ``b``, into ``path``; its
    size."""
    from mcap.records import DataEnd, Footer

    DataEnd(data_section_crc=0).write(b)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(b)
    body: bytes = b.end()
    path.write_bytes(MAGIC + body + MAGIC)
    return path.stat().st_size


# Runs its arguments as a child, writes the child's pid to argv[1].pid, then the child's peak RSS
# (kB) and exit code to argv[1]: measured in a small process of its own, because a child forked
# from this test process starts out with (and the kernel's ru_maxrss keeps) the test process's
# own resident size.
_MEASURE = (
    "import resource, subprocess, sys\n"
    "p = subprocess.Popen(sys.argv[2:])\n"
    "open(sys.argv[1] + '.pid', 'w').write(str(p.pid))\n"
    "code = p.wait()\n"
    "peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss\n"
    "open(sys.argv[1], 'w').write(f'{peak} {code}')\n"
)


def peak_rss_mb(args: list[str], timeout: float = 120) -> tuple[int, str, float]:
    """Run ``python ARGS`` to its end: exit code, stderr, and its peak resident memory (MB),
    from the kernel's accounting of that child (ru_maxrss, kB on Linux)."""
    with tempfile.TemporaryDirectory() as tmp:
        result = Path(tmp) / "peak"
        done = subprocess.run(
            [sys.executable, "-c", _MEASURE, str(result), sys.executable, *args],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
        )
        assert done.returncode == 0, done.stderr
        peak_kb, code = (int(x) for x in result.read_text().split())
    return code, done.stderr, peak_kb / 1024


@pytest.mark.parametrize(
    ("compression", "declared"),
    [("zstd", None), ("zstd", 4096), ("zstd", CHUNK_LIMIT), ("lz4", None), ("lz4", 4096)],
    ids=["zstd", "zstd-lying-size", "zstd-declares-the-limit", "lz4", "lz4-lying-size"],
)
def test_replay_of_a_zip_bomb_exits_1_in_one_line_with_bounded_memory(
    tmp_path: Path, compression: str, declared: int | None
) -> None:
    """A chunk that expands to 1 GiB, whether it says so (the declared size is checked) or
    claims 4 kB or the most a chunk may hold (decompression stops past what it declared): one
    line, exit 1, < 300 MB. (Before the bound: exit 0 after a 2.1 GB peak.)"""
    path = tmp_path / f"bomb-{compression}.mcap"
    size = zip_bomb(path, compression, declared=declared)
    assert size < 5_000_000  # small: zstd ~33 kB, lz4 ~4 MB
    args = ["-m", "localmap", "replay", str(path), "-m", "peer", "--no-multicast-scouting"]
    code, err, peak = peak_rss_mb(args)
    lines = err.strip().splitlines()
    assert code == 1 and len(lines) == 1, (code, lines)
    assert "chunk" in lines[0] and "nothing to replay" in lines[0], lines
    assert peak < PEAK_LIMIT_MB, f"peak {peak:.0f} MB"


# 150 grids of 2000 x 2000 cells (4 MB each, 600 MB in all), as fast as the link takes them
FLOOD = 150
FLOOD_SIDE = 2000
RECORD_PEAK_MB = 300  # measured: ~175 MB with the bound, 633 MB without


def _flood_grid(seq: int, data: np.ndarray) -> bytes:
    return encode_grid(
        Grid(
            seq=seq,
            stamp_ns=time.time_ns(),
            frame_id="laser",
            resolution=0.05,
            width=FLOOD_SIDE,
            height=FLOOD_SIDE,
            position=(-50.0, -50.0, 0.0),
            data=data,
            scan_seq=seq,
        )
    )


def test_record_under_a_flood_of_large_grids_stays_bounded_and_says_what_it_dropped(
    router: Router, zsession: Any, tmp_path: Path
) -> None:
    """Grids arrive faster than the file takes them: the recorder keeps a bounded queue (the
    oldest waiting grids go first), its memory stays bounded, and the summary line counts what
    it dropped: recorded + dropped = sent (the publisher blocks rather than lose any on the
    way). Before the bound it queued them all: 633 MB here, 1.7 GB for the issue's grids."""
    out, result = tmp_path / "flood.mcap", tmp_path / "peak"
    rec = subprocess.Popen(
        [sys.executable, "-c", _MEASURE, str(result), sys.executable, "-m", "localmap",
         "record", str(out), *router.client_args],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        pub = zsession.declare_publisher(
            "localmap/grid",
            encoding=zenoh.Encoding(Grid.ENCODING),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        matched = threading.Event()

        def on_matching(status: Any) -> None:
            if status.matching:
                matched.set()

        listener = pub.declare_matching_listener(on_matching)
        assert matched.wait(30) or pub.matching_status.matching, "the recorder never subscribed"
        rng = np.random.default_rng(7)
        data = rng.choice(np.array([0, 25, 50, 100], np.int8), FLOOD_SIDE * FLOOD_SIDE)
        for seq in range(FLOOD):
            pub.put(_flood_grid(seq, data))
        # A marker after the flood, through the same link: when the recorder logs that it
        # rejected it (it is no scan), every grid before it has been written or dropped.
        listener.undeclare()
        pub.undeclare()
        marker = zsession.declare_publisher(
            "localmap/scan", congestion_control=zenoh.CongestionControl.BLOCK
        )
        marker.put(b"not a scan")  # rejected by the recorder, and counted: it came after all
        marker.undeclare()
        assert rec.stderr is not None
        for line in rec.stderr:
            if "not recorded" in line:
                break
        pid = int(Path(str(result) + ".pid").read_text())
        os.kill(pid, signal.SIGINT)
        stdout, stderr = rec.communicate(timeout=60)
    finally:
        if rec.poll() is None:
            rec.kill()
            rec.wait()
    peak_kb, code = (int(x) for x in result.read_text().split())
    assert code == 0, stderr
    summary = re.search(r"wrote .*: (\d+) scans, (\d+) grids, .*, (\d+) dropped", stdout)
    assert summary, (stdout, f"peak {peak_kb / 1024:.0f} MB")
    grids, dropped = int(summary.group(2)), int(summary.group(3))
    assert grids == len(recorded(out, GRID_TOPIC))
    assert grids + dropped == FLOOD and dropped > 0, (grids, dropped)
    assert "never came" not in stdout, stdout  # a grid the queue dropped is no gap in the seq
    assert peak_kb / 1024 < RECORD_PEAK_MB, f"peak {peak_kb / 1024:.0f} MB"
