"""The mapper on a moving robot, through real Zenoh: odometry on ``<prefix>/odom`` (and as
``nav_msgs/msg/Odometry`` on the bridge key) while scans flow; the grid carries the pose it was
placed at, the status counts what was used and what was refused, and with ``--memory`` the age
layer comes on ``<prefix>/grid/age``. Every wait is on an event (a sample, a status)."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from typing import Any

import msgpack
import pytest
import zenoh

from common.grid_age import GridAge, decode_grid_age
from common.messages import Status
from common.odometry import Odometry, encode_odometry
from common.ros2 import messages as ros
from common.ros2.cdr import encode_odometry as encode_ros_odometry
from common.ros2.conversions import ros_odometry
from common.ros2.keys import CDR, Ros2Keys
from common.ros2.messages import ODOMETRY
from common.ros2.rmw_zenoh import data_key
from tests.support.moving_world import (
    STAMP0,
    cell_centres,
    odometry_at,
    on_surfaces,
    room,
    scan_at,
    spin,
)
from tests.support.rig import Rig, make_scan
from tests.support.samples import Samples, decoded
from tests.support.sync import matched_publisher

WORLD = room()


@pytest.fixture
def moving(spawn: Any, router: Any, zsession: zenoh.Session) -> Iterator[Rig]:
    rig = Rig(
        spawn,
        router,
        zsession,
        "--stale-timeout",
        "30",
        "--memory",
        "2",
        "--ros2-namespace",
        "motion_test",
    )
    yield rig
    rig.proc.stop()


def _at(base_ns: int, odom: Odometry) -> Odometry:
    """The moving world's sample (stamped from its epoch) stamped from ``base_ns`` instead."""
    return Odometry(
        stamp_ns=base_ns + (odom.stamp_ns - STAMP0),
        x=odom.x,
        y=odom.y,
        yaw=odom.yaw,
        vx=odom.vx,
        vy=odom.vy,
        wz=odom.wz,
    )


def _count(field: str, kind: str | None = None, at_least: int = 1) -> Any:
    def pred(s: Status) -> bool:
        v = s.fields.get(field, 0 if kind is None else {})
        return bool((v if kind is None else v.get(kind, 0)) >= at_least)

    return pred


def test_odometry_places_the_grid_and_is_counted(moving: Rig, zsession: zenoh.Session) -> None:
    r = moving
    path = spin(1.0)
    base = time.time_ns()
    odom_pub = matched_publisher(zsession, r.keys.odom, zenoh.Encoding(Odometry.ENCODING))
    ages = Samples(zsession, r.keys.grid_age, decoded(decode_grid_age))
    # bad odometry first: none of it may reach a map
    nan = msgpack.unpackb(encode_odometry(_at(base, odometry_at(path, 0.0))))
    nan["yaw"] = math.nan
    odom_pub.put(msgpack.packb(nan))
    odom_pub.put(b"\xc1 not msgpack")
    odom_pub.put(encode_odometry(_at(base + 60 * 10**9, odometry_at(path, 0.0))))  # 1 min ahead
    # then the robot's own, at 50 Hz, from 0.3 s before the scan to 0.15 s after its stamp
    samples = [odometry_at(path, k * 0.02) for k in range(-15, 8)]
    for o in samples:
        odom_pub.put(encode_odometry(_at(base, o)))
    status = r.wait_status(_count("odom_in", at_least=len(samples)))
    rejected = status.fields["odom_rejected"]
    assert rejected == {"non_finite_pose": 1, "not_msgpack": 1, "odom_future": 1}, rejected
    assert status.fields["odom_rejected_total"] == 3
    scan = scan_at(WORLD, path, 0.0, seq=5)
    scan = type(scan)(**{**_fields(scan), "stamp_ns": base})
    # The first scans taken moving are mapped uncorrected, and counted, while the
    # correction's fan table is built off the mapping thread; then every scan is corrected.
    sent = 0
    while True:
        grid = r.send_scan(type(scan)(**{**_fields(scan), "seq": scan.seq + sent}))
        sent += 1
        status = r.wait_status(_count("scans_in", at_least=sent))
        if status.fields["uncorrected"] < sent:
            break
        assert sent < 200, "the fan table never came"
    assert status.fields["uncorrected"] == sent - 1
    scan = type(scan)(**{**_fields(scan), "seq": scan.seq + sent - 1})
    assert grid.odom is not None and grid.odom.frame_id == "odom"
    x, y, yaw = path(0.0)
    assert (grid.odom.pose.x, grid.odom.pose.y, grid.odom.pose.yaw) == pytest.approx(
        (x, y, yaw), abs=1e-9
    )
    pts = cell_centres(grid.data, 100, grid.width, grid.resolution)
    assert on_surfaces(WORLD, pts, path(0.0), 1.5 * grid.resolution) >= 0.98
    age = _age_of(r, ages, scan, grid.seq)
    assert (age.width, age.height) == (grid.width, grid.height)
    assert ((age.age == 0) == (grid.data != grid.values.unknown)).all()  # all observed
    status = r.wait_status(_count("deskewed"))
    assert status.fields["deskew_skipped"] == {}


def test_ros2_odometry_on_the_bridge_key_is_read(moving: Rig, zsession: zenoh.Session) -> None:
    r = moving
    key = Ros2Keys("motion_test").odom
    pub = matched_publisher(zsession, key, zenoh.Encoding(CDR).with_schema(ODOMETRY))
    base = time.time_ns()
    for k in range(3):
        odom = Odometry(stamp_ns=base + k * 20_000_000, x=0.1 * k, y=0.0, yaw=0.0)
        pub.put(encode_ros_odometry(ros_odometry(odom)))
    pub.put(b"\x00\x01\x00\x00\x01")  # not an Odometry
    r.wait_status(_count("odom_in", at_least=3))
    r.wait_status(_count("odom_rejected", "not_cdr"))


def _age_of(r: Rig, ages: Samples[GridAge], scan: Any, seq: int) -> GridAge:
    """The age layer of grid ``seq``, or of a later grid of the same scan sent again: the test's
    subscriber was declared after the mapper's publisher, which drops what it puts before it
    learns of the subscriber (the first grids' layers may be lost, never a later one)."""
    for attempt in range(10):
        age = ages.poll(2.0)
        if age is None:
            grid = r.send_scan(type(scan)(**{**_fields(scan), "seq": scan.seq + attempt + 1}))
            seq = grid.seq
        elif age.seq >= seq:
            return age
    pytest.fail("no age layer came")


def _fields(m: Any) -> dict[str, Any]:
    return {k: getattr(m, k) for k in m.__dataclass_fields__}


def test_without_odometry_the_grid_has_no_pose(moving: Rig) -> None:
    grid = moving.send_scan(make_scan(3))
    assert grid.odom is None
    moving.wait_status(_count("deskew_skipped", "no_odometry"))


def test_rmw_zenoh_odometry_is_read(spawn: Any, router: Any, zsession: zenoh.Session) -> None:
    """With ``--ros2 rmw-zenoh`` the mapper reads ``/odom`` on rmw_zenoh's data key (domain,
    topic, DDS type, RIHS01 hash), as a ROS 2 node on rmw_zenoh publishes it."""
    r = Rig(spawn, router, zsession, "--ros2", "rmw-zenoh", "--ros-domain-id", "7")
    try:
        key = data_key(7, "/odom", ros.Odometry)
        assert key.startswith("7/odom/nav_msgs::msg::dds_::Odometry_/RIHS01_")
        pub = matched_publisher(zsession, key, zenoh.Encoding(CDR).with_schema(ODOMETRY))
        base = time.time_ns()
        for k in range(3):
            odom = Odometry(stamp_ns=base + k * 20_000_000, x=0.0, y=0.1 * k, yaw=0.0)
            pub.put(encode_ros_odometry(ros_odometry(odom)))
        r.wait_status(_count("odom_in", at_least=3))
        # and the ROS graph lists the mapper's node as a subscriber of /odom
        tokens = [str(t.ok.key_expr) for t in zsession.liveliness().get("@ros2_lv/7/**") if t.ok]
        subs = [t for t in tokens if "/MS/" in t and "/%odom/" in t]
        assert len(subs) == 1 and "/localmap_mapper/" in subs[0], tokens
    finally:
        r.proc.stop()


def test_a_second_odometry_publisher_cannot_move_the_pose(
    moving: Rig, zsession: zenoh.Session
) -> None:
    """The robot's odometry at 10 Hz, and two strangers at 50 Hz each beside it: one under
    other frame names, one with a plausible track of its own 20 m away under the robot's
    names. Every grid is placed by the robot's odometry, none at a stranger's pose; the
    strangers' samples are refused by kind (odom_other_source, odom_jump), with no reset."""
    r = moving
    path = spin(1.0)
    base = time.time_ns()
    enc = zenoh.Encoding(Odometry.ENCODING)
    robot = matched_publisher(zsession, r.keys.odom, enc)
    evil = zsession.declare_publisher(r.keys.odom, encoding=enc)
    strangers = 0
    grids = []
    start = time.monotonic()
    for k in range(-5, 25):  # 3 s of the robot at 10 Hz, sent as it goes
        t = k * 0.1
        while (left := start + (k + 5) * 0.1 - time.monotonic()) > 0:
            time.sleep(left)  # (the senders' own pace, not a wait for the mapper)
        robot.put(encode_odometry(_at(base - 500_000_000, odometry_at(path, t))))
        for j in range(5):  # each stranger at 50 Hz, stamped between the robot's samples
            ts = base - 500_000_000 + round((t + 0.02 * j + 0.01) * 1e9)
            renamed = Odometry(stamp_ns=ts, frame_id="evil", x=5.0, y=5.0, yaw=1.0)
            track = Odometry(stamp_ns=ts, x=20.0 + t, y=20.0, yaw=0.0, vx=1.0, vy=0.0, wz=0.0)
            evil.put(encode_odometry(renamed))
            evil.put(encode_odometry(track))
            strangers += 2
        if k >= 0:  # a scan of 0.3 s ago each step: its odometry went out well before it
            then = t - 0.3
            scan = scan_at(WORLD, path, then, seq=100 + k)
            stamp = base - 500_000_000 + round(then * 1e9)
            scan = type(scan)(**{**_fields(scan), "stamp_ns": stamp})
            grids.append((then, r.send_scan(scan)))
    status = r.wait_status(
        lambda s: sum(s.fields["odom_rejected"].values()) + s.fields["odom_in"] >= 30 + strangers
    )
    rejected = status.fields["odom_rejected"]
    assert set(rejected) == {"odom_other_source", "odom_jump"}, rejected
    assert sum(rejected.values()) == strangers and status.fields["odom_in"] == 30
    assert status.fields["odom_resets"] == 0
    # Placed by the robot's odometry, nine in ten at least (a sample the mapper's receiving
    # thread had not yet taken, on a loaded machine, leaves a grid unplaced, and counted as
    # stale_odometry), and never at a stranger's pose.
    placed = [(t, g) for t, g in grids if g.odom is not None]
    skipped = status.fields["deskew_skipped"]
    assert len(grids) - len(placed) <= sum(skipped.values()), skipped  # each one counted
    assert len(placed) >= 0.9 * len(grids), (len(placed), len(grids), status.fields)
    for t, grid in placed:
        assert grid.odom is not None
        x, y, yaw = path(t)
        assert (grid.odom.pose.x, grid.odom.pose.y) == pytest.approx((x, y), abs=1e-6), t
        assert math.remainder(grid.odom.pose.yaw - yaw, math.tau) == pytest.approx(0, abs=1e-6)
    # each kind logged once (then at most every 10 s), not once a sample
    for kind in rejected:
        assert sum(f"kind={kind}" in ln for ln in r.proc.lines) == 1, kind
