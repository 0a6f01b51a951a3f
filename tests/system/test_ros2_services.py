"""The ROS 2 copies of the services' output, as zenoh-bridge-ros2dds would see them.

A private router, the emulator streaming a *real* URG-04LX capture (682 values, 101 error
codes), the scanner and the mapper with default settings. Every sample on the bridge keys
``scan`` and ``local_map`` must decode with rosbags (an independent CDR implementation) as
``sensor_msgs/msg/LaserScan`` / ``nav_msgs/msg/OccupancyGrid`` and agree with the msgpack
message of the same stamp. Waits are on samples and log lines, never on fixed sleeps.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
import zenoh.ext
from rosbags.typesys import Stores, get_typestore

from common.messages import decode_grid, decode_scan
from common.ros2.cdr import decode_tf_message
from common.ros2.keys import Ros2Keys, ros2_namespace
from common.ros2.messages import LASER_SCAN, OCCUPANCY_GRID, TF_MESSAGE
from common.settings import resolve
from scanner_service.emulator import Emulator
from tests.conftest import CaptureWorld, Router, Service, late_sample
from tests.rclpy_support import UNSUPPORTED, rclpy_or_none
from tests.ros2_support import (
    check_laser_scan,
    check_occupancy_grid,
    check_tf_message,
    rclpy_class,
)
from tests.support.samples import Samples, with_encoding
from tests.support.services import MOUNT_ARGS, MOUNT_POSE, start_mapper, start_scanner

TS = get_typestore(Stores.ROS2_JAZZY)

CAPTURE = CaptureWorld.CAPTURE


def test_bridge_keys_carry_cdr_equal_to_the_msgpack_messages(
    router: Router, zsession: zenoh.Session, spawn: type[Service], capture_emu: Emulator
) -> None:
    rclpy = rclpy_or_none()
    taps = {
        k: Samples(zsession, k, with_encoding)
        for k in ("localmap/scan", "localmap/grid", "scan", "local_map")
    }
    scanner = start_scanner(spawn, str(capture_emu.link), *router.client_args)
    mapper = start_mapper(spawn, *router.client_args)
    assert "and scan (sensor_msgs/msg/LaserScan)" in scanner.wait_for("scanner ready").string
    assert "and local_map (nav_msgs/msg/OccupancyGrid)" in mapper.wait_for("mapper ready").string
    taps["local_map"].wait_count(15, timeout=15)
    taps["scan"].wait_count(15, timeout=15)
    scanner.stop()
    mapper.stop()  # nothing more arrives: every sample below is checked

    scans = {s.stamp_ns: s for s in (decode_scan(p) for p, _ in taps["localmap/scan"].values())}
    grids = {g.stamp_ns: g for g in (decode_grid(p) for p, _ in taps["localmap/grid"].values())}
    matched = {"scan": 0, "local_map": 0}
    cases: tuple[tuple[str, str, dict[int, Any], Callable[[Any, Any], None]], ...] = (
        ("scan", LASER_SCAN, scans, check_laser_scan),
        ("local_map", OCCUPANCY_GRID, grids, check_occupancy_grid),
    )
    for key, type_name, table, check in cases:
        samples = taps[key].values()
        assert samples
        for payload, enc in samples:
            assert enc == f"application/cdr;{type_name}"
            assert payload[:4] == b"\x00\x01\x00\x00"
            ros: Any = TS.deserialize_cdr(payload, type_name)  # every sample decodes, with
            # rosbags and with ROS 2's own type support
            native = rclpy.deserialize_message(payload, rclpy_class(type_name)) if rclpy else None
            stamp = ros.header.stamp.sec * 1_000_000_000 + ros.header.stamp.nanosec
            if stamp in table:
                check(ros, table[stamp])
                if native is not None:
                    check(native, table[stamp])
                matched[key] += 1
        # Both publishers drop rather than queue when a link is congested (the services' policy:
        # stay current), each on its own, so a loaded machine may lose the twin of a sample.
        assert matched[key] >= max(15, 0.9 * len(samples)), (key, matched[key], len(samples))

    # the real capture: 682 beams, and its error codes became +inf (no echo), REP 117
    some = next(iter(scans.values()))
    assert some.ranges.size == 682 and np.isinf(some.ranges).sum() == 101
    if rclpy is None:
        pytest.skip(f"the rosbags checks passed; rclpy's not run: {UNSUPPORTED}")


def test_late_transient_local_subscriber_gets_the_current_map_at_once(
    router: Router, zsession: zenoh.Session, spawn: type[Service], capture_emu: Emulator
) -> None:
    grids = Samples(zsession, "localmap/grid", with_encoding)
    scanner = start_scanner(spawn, str(capture_emu.link), *router.client_args)
    start_mapper(spawn, *router.client_args)
    grids.wait_count(2, timeout=15)
    # (a loaded machine may have gone stale once already, while the first table was built)
    stopped = grids.mark()
    scanner.stop()  # the mapper publishes one stale grid, then nothing until scans return
    grids.wait(lambda s: decode_grid(s[0]).stale, after=stopped, timeout=15)
    last = decode_grid(grids.values()[-1][0])

    # What the bridge declares for a TRANSIENT_LOCAL ROS reader (RViz's Map display); nothing
    # is published now, so the sample comes from the publisher's cache.
    payload = late_sample(zsession, "local_map").payload.to_bytes()
    ros: Any = TS.deserialize_cdr(payload, OCCUPANCY_GRID)
    check_occupancy_grid(ros, last)
    assert (ros.data == last.values.unknown).all()


def test_mapper_publishes_the_static_transform_of_its_mount(
    router: Router, zsession: zenoh.Session, spawn: type[Service]
) -> None:
    mapper = start_mapper(
        spawn, *router.client_args, *MOUNT_ARGS, "--scanner-frame-id", "laser_front"
    )
    mapper.wait_for(r"static transform base_link -> laser_front on tf_static")
    sample = late_sample(zsession, "tf_static")  # joined after it was published: the cache
    mapper.stop()
    assert str(sample.encoding) == f"application/cdr;{TF_MESSAGE}"
    payload = sample.payload.to_bytes()
    check_tf_message(
        TS.deserialize_cdr(payload, TF_MESSAGE), "base_link", "laser_front", MOUNT_POSE
    )
    check_tf_message(decode_tf_message(payload), "base_link", "laser_front", MOUNT_POSE)


def test_no_transform_without_a_base_frame(
    router: Router, zsession: zenoh.Session, spawn: type[Service]
) -> None:
    tf = Samples(zsession, "**/tf_static", with_encoding)
    mapper = start_mapper(
        spawn, *router.client_args, "--mount-x", "0.2"
    )  # grids in the scan's frame
    mapper.stop()
    assert not any("static transform" in line for line in mapper.lines)
    assert tf.values() == []


def test_namespace_and_no_ros2(
    router: Router, zsession: zenoh.Session, spawn: type[Service], capture_emu: Emulator
) -> None:
    bot = Samples(zsession, "bot1/**", with_encoding)
    bare = Samples(zsession, "local_map", with_encoding)
    bare_scan = Samples(zsession, "scan", with_encoding)
    grids = Samples(zsession, "localmap/grid", with_encoding)
    scanner = start_scanner(
        spawn, str(capture_emu.link), *router.client_args, "--ros2-namespace", "/bot1"
    )
    mapper = start_mapper(spawn, *router.client_args, "--no-ros2")
    assert "and bot1/scan (sensor_msgs/msg/LaserScan)" in scanner.wait_for("ready").string
    assert " and " not in mapper.wait_for("mapper ready").string
    grids.wait_count(5, timeout=15)
    bot.wait_count(5, timeout=15)
    scanner.stop()
    mapper.stop()
    for payload, enc in bot.values():  # only scans: the mapper's copy is off
        assert enc == f"application/cdr;{LASER_SCAN}"
        TS.deserialize_cdr(payload, LASER_SCAN)
    assert bare.values() == [] and bare_scan.values() == []


# --- options: flag > LOCALMAP_* > settings file > default ----------------------------------------


def _resolve_scanner(argv: list[str], env: dict[str, str]) -> dict[str, Any]:
    from scanner_service.__main__ import COMMAND

    ns: argparse.Namespace = COMMAND.parser().parse_args(["--port", "x", *argv])
    return resolve(ns, COMMAND.options, section="scanner", env=env)


def test_options_precedence(tmp_path: Path) -> None:
    from mapper_service.__main__ import COMMAND

    mapper_parser = COMMAND.parser
    from mapper_service.config import OPTIONS as MAPPER_OPTIONS
    from mapper_service.config import settings_from

    s = _resolve_scanner([], {})
    assert s["ros2_namespace"] == "" and s["no_ros2"] is False
    env = {"LOCALMAP_ROS2_NAMESPACE": "/robot_a/", "LOCALMAP_NO_ROS2": "true"}
    s = _resolve_scanner([], env)
    assert s["ros2_namespace"] == "robot_a" and s["no_ros2"] is True
    s = _resolve_scanner(["--ros2-namespace", "b"], env)
    assert s["ros2_namespace"] == "b"

    toml = tmp_path / "localmap.toml"
    toml.write_text('ros2_namespace = "shared"\n[mapper]\nno_ros2 = true\n')
    ns = mapper_parser().parse_args(["--settings", str(toml)])
    settings = settings_from(resolve(ns, MAPPER_OPTIONS, section="mapper", env={}))
    assert settings.ros2 is False and settings.ros2_namespace == "shared"
    ns = mapper_parser().parse_args([])
    settings = settings_from(resolve(ns, MAPPER_OPTIONS, section="mapper", env={}))
    assert settings.ros2 is True and settings.ros2_namespace == ""


@pytest.mark.parametrize("bad", ["1bot", "a//b", "a b", "~x", "a-b"])
def test_bad_namespace_is_refused(bad: str) -> None:
    with pytest.raises(ValueError, match="not a ROS 2 namespace"):
        ros2_namespace(bad)


def test_bad_namespace_exits_with_one_line(spawn: type[Service]) -> None:
    svc = spawn(["-m", "mapper_service", "--ros2-namespace", "1bot"])
    assert svc.proc is not None and svc.proc.wait(15) == 2
    svc.stop()  # collects the output
    assert len(svc.lines) == 1 and "ros2-namespace" in svc.lines[0], svc.lines


def test_keys() -> None:
    assert (Ros2Keys().scan, Ros2Keys().local_map) == ("scan", "local_map")
    assert Ros2Keys("/bot1").local_map == "bot1/local_map"
    assert Ros2Keys("a/b/").key("/tf") == "a/b/tf"
