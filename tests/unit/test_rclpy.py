"""Our CDR and type hashes judged by ROS 2's own code: rclpy's type support (Kilted wheels).

Both directions, for every message type that has a wheel (LaserScan, OccupancyGrid, Odometry,
and TransformStamped, the element of TFMessage):

- rclpy's ``deserialize_message`` decodes what we serialize, to the same values;
- we decode what rclpy's ``serialize_message`` writes (Fast CDR), to the same values. Fast CDR
  leaves padding bytes unset, so values are compared, not bytes;
- the edge cases: ±inf and NaN ranges, empty arrays, frame ids of every length modulo 8.

The RIHS01 hashes and type descriptions we compute equal the ones the packages ship.
``tf2_msgs`` has no wheel: TFMessage itself (a count, then TransformStamped elements) is checked
against rosbags (test_cdr.py, and its hash here).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_typestore

from common.ros2 import messages as msgs
from common.ros2.cdr import deserialize, serialize
from common.ros2.conversions import laser_scan_from_scan, odometry_from_ros, ros_odometry
from common.ros2.typehash import dds_type_name, type_description, type_hash
from tests.golden import golden_scan_intensity
from tests.rclpy_support import rclpy_serialization, share_json
from tests.ros2_support import assert_same, check_laser_scan, messages, rclpy_class, to_rclpy

# TFMessage's element type, TransformStamped, is in the geometry_msgs wheel (a dependency of
# nav_msgs), so rclpy judges every part of a TFMessage but its sequence framing.
WITH_WHEELS = (msgs.LaserScan, msgs.OccupancyGrid, msgs.TransformStamped, msgs.Odometry)
FRAMES = ["", "l", "ab", "map", "base", "laser", "laser_", "laser_l", "laser_li"]  # len % 8


def rclpy_decodes_ours(m: Any) -> None:
    ser = rclpy_serialization()
    theirs = ser.deserialize_message(serialize(m), rclpy_class(m.TYPE))
    assert_same(m, theirs)


def we_decode_rclpys(m: Any) -> None:
    ser = rclpy_serialization()
    payload = ser.serialize_message(to_rclpy(m))
    ours = deserialize(type(m), payload)
    assert_same(ours, m)


def edge_scan(frame_id: str, ranges: list[float]) -> msgs.LaserScan:
    return msgs.LaserScan(
        header=msgs.Header(msgs.Time(1_765_000_000, 123), frame_id),
        angle_min=-2.08,
        angle_max=2.09,
        angle_increment=0.00613,
        time_increment=0.1 / 1024,
        scan_time=0.1,
        range_min=0.02,
        range_max=5.6,
        ranges=np.array(ranges, np.float32),
        intensities=np.arange(len(ranges) % 3, dtype=np.float32),
    )


def edge_grid(frame_id: str, width: int, height: int) -> msgs.OccupancyGrid:
    stamp = msgs.Time(2**31 - 1, 999_999_999)
    return msgs.OccupancyGrid(
        header=msgs.Header(stamp, frame_id),
        info=msgs.MapMetaData(stamp, 0.04, width, height, msgs.Pose(msgs.Point(-6.0, -6.0, 0.1))),
        data=(np.arange(width * height) % 256 - 128).astype(np.int8),
    )


EDGE_RANGES = [[], [np.inf], [np.nan, -np.inf, np.inf, 0.0, 5.6, 1e-30, 3.4e38]]


@pytest.mark.parametrize("frame_id", FRAMES)
@pytest.mark.parametrize("ranges", EDGE_RANGES)
def test_laser_scans_both_ways(frame_id: str, ranges: list[float]) -> None:
    m = edge_scan(frame_id, ranges)
    rclpy_decodes_ours(m)
    we_decode_rclpys(m)


def test_rclpy_reads_a_scans_intensities_value_for_value() -> None:
    """Scan v1 with intensities (the golden vector's) → our LaserScan → rclpy's type support."""
    scan = golden_scan_intensity()
    ros = laser_scan_from_scan(scan)
    theirs = rclpy_serialization().deserialize_message(serialize(ros), rclpy_class(ros.TYPE))
    check_laser_scan(theirs, scan)
    assert list(theirs.intensities) == scan.intensities.tolist()


@pytest.mark.parametrize("frame_id", FRAMES)
@pytest.mark.parametrize(("width", "height"), [(0, 0), (1, 1), (3, 2), (300, 300)])
def test_occupancy_grids_both_ways(frame_id: str, width: int, height: int) -> None:
    m = edge_grid(frame_id, width, height)
    rclpy_decodes_ours(m)
    we_decode_rclpys(m)


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(WITH_WHEELS).flatmap(messages))
def test_fuzz_both_ways(m: Any) -> None:
    rclpy_decodes_ours(m)
    we_decode_rclpys(m)


def test_rclpy_padding_is_not_our_business() -> None:
    """Why values are compared in this direction: rclpy's bytes may differ from ours only in
    padding, never in length or in a value."""
    ser = rclpy_serialization()
    for m in (edge_scan("laser_l", [1.0, np.nan]), edge_grid("ab", 3, 2)):
        theirs = ser.serialize_message(to_rclpy(m))
        assert len(theirs) == len(serialize(m))
        assert serialize(deserialize(type(m), theirs)) == serialize(m)


@pytest.mark.parametrize("cls", WITH_WHEELS)
def test_type_hashes_and_descriptions_are_the_packages_own(cls: type[Any]) -> None:
    shipped = share_json(cls.TYPE)
    assert type_hash(cls) == shipped["type_hashes"][0]["hash_string"]

    def no_defaults(desc: dict[str, Any]) -> Any:
        tds = [desc["type_description"], *desc["referenced_type_descriptions"]]
        return [{**td, "fields": [f | {"default_value": ""} for f in td["fields"]]} for td in tds]

    # every field, type id and reference equal (we do not carry .msg default values)
    assert no_defaults(type_description(cls)) == no_defaults(shipped["type_description_msg"])
    # and the hashes of the nested types the package lists
    hashes = {h["type_name"]: h["hash_string"] for h in shipped["type_hashes"]}
    from common.ros2.schema import nested_types

    for t in nested_types(cls):
        assert type_hash(t) == hashes[t.TYPE], t.TYPE


def test_tf_message_hash_equals_rosbags() -> None:
    """tf2_msgs has no wheel: rosbags' own RIHS01 (same for every store since Iron)."""
    for store in ("ROS2_JAZZY", "ROS2_KILTED"):
        assert get_typestore(getattr(Stores, store)).hash_rihs01(msgs.TFMessage.TYPE) == type_hash(
            msgs.TFMessage
        )


def test_dds_type_name() -> None:
    assert dds_type_name(msgs.LaserScan.TYPE) == "sensor_msgs::msg::dds_::LaserScan_"


def test_odometry_from_rclpy_is_read_as_odometry_v1() -> None:
    """A nav_msgs/Odometry made and serialized by rclpy alone becomes the pose and twist the
    mapper uses: the stamp, both frame ids, x, y, the quaternion's yaw, the planar twist."""
    ser = rclpy_serialization()
    cls = rclpy_class(msgs.Odometry.TYPE)
    m = cls()
    m.header.stamp.sec, m.header.stamp.nanosec = 1_765_000_123, 456_789_000
    m.header.frame_id, m.child_frame_id = "odom", "base_footprint"
    m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z = 1.25, -3.5, 0.1
    yaw = 2.9  # beyond pi/2: the quaternion's w is small, the sign of z matters
    m.pose.pose.orientation.z, m.pose.pose.orientation.w = np.sin(yaw / 2), np.cos(yaw / 2)
    m.pose.covariance = np.arange(36, dtype=np.float64)
    m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.angular.z = 0.8, -0.1, 0.5
    ours = deserialize(msgs.Odometry, ser.serialize_message(m))
    assert ours.pose.covariance.tolist() == list(range(36))
    odom = odometry_from_ros(ours)
    assert odom.stamp_ns == 1_765_000_123_456_789_000
    assert (odom.frame_id, odom.child_frame_id) == ("odom", "base_footprint")
    assert (odom.x, odom.y) == (1.25, -3.5)
    assert odom.yaw == pytest.approx(yaw, abs=1e-12)
    assert (odom.vx, odom.vy, odom.wz) == (0.8, -0.1, 0.5)
    # and back: rclpy reads what we make of an Odometry v1
    back = ser.deserialize_message(serialize(ros_odometry(odom)), cls)
    assert back.pose.pose.orientation.z == pytest.approx(np.sin(yaw / 2), abs=1e-12)
    assert back.twist.twist.angular.z == 0.5 and back.child_frame_id == "base_footprint"
