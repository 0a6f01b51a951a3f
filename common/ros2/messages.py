"""The ROS 2 message types this project speaks, declared once (see :mod:`common.ros2.schema`).

The classes mirror the ROS definitions field for field, nesting included, so that a message
here, one decoded by rosbags and one decoded by rclpy have the same attribute paths
(``msg.header.stamp.sec``, ``msg.info.origin.position.x``). Nested messages default to ROS's
defaults (zero time, empty frame id, the identity pose); the geometry and scan values are always
given.
"""

from __future__ import annotations

from dataclasses import field

import numpy as np

from common.ros2.schema import (
    Float32,
    Float32Seq,
    Float64,
    Float64x36,
    Int8Seq,
    Int32,
    Message,
    String,
    UInt32,
    message,
)

__all__ = [
    "LASER_SCAN",
    "MESSAGE_TYPES",
    "OCCUPANCY_GRID",
    "ODOMETRY",
    "TF_MESSAGE",
    "Header",
    "LaserScan",
    "MapMetaData",
    "OccupancyGrid",
    "Odometry",
    "Point",
    "Pose",
    "PoseWithCovariance",
    "Quaternion",
    "TFMessage",
    "Time",
    "Transform",
    "TransformStamped",
    "Twist",
    "TwistWithCovariance",
    "Vector3",
]

_NS = 1_000_000_000


def _f32() -> Float32Seq:
    return np.zeros(0, np.float32)


@message("builtin_interfaces/msg/Time")
class Time(Message):
    """Seconds and nanoseconds (0 ≤ nanosec < 10⁹ when normalised; a decoded message keeps
    what it carried)."""

    sec: Int32 = 0
    nanosec: UInt32 = 0

    @classmethod
    def from_ns(cls, ns: int) -> Time:
        sec, nanosec = divmod(int(ns), _NS)
        return cls(sec, nanosec)

    @property
    def ns(self) -> int:
        return self.sec * _NS + self.nanosec


@message("std_msgs/msg/Header")
class Header(Message):
    stamp: Time = Time()
    frame_id: String = ""


@message("sensor_msgs/msg/LaserScan", eq=False, kw_only=True)
class LaserScan(Message):
    header: Header = Header()
    angle_min: Float32
    angle_max: Float32
    angle_increment: Float32
    time_increment: Float32
    scan_time: Float32
    range_min: Float32
    range_max: Float32
    ranges: Float32Seq
    intensities: Float32Seq = field(default_factory=_f32)  # empty: none (the URG-04LX)


@message("geometry_msgs/msg/Point")
class Point(Message):
    x: Float64
    y: Float64
    z: Float64


@message("geometry_msgs/msg/Vector3")
class Vector3(Message):
    x: Float64
    y: Float64
    z: Float64


@message("geometry_msgs/msg/Quaternion")
class Quaternion(Message):
    x: Float64
    y: Float64
    z: Float64
    w: Float64


IDENTITY = Quaternion(0.0, 0.0, 0.0, 1.0)


@message("geometry_msgs/msg/Transform")
class Transform(Message):
    translation: Vector3
    rotation: Quaternion = IDENTITY


@message("geometry_msgs/msg/Pose")
class Pose(Message):
    position: Point
    orientation: Quaternion = IDENTITY


def _covariance() -> Float64x36:
    return np.zeros(36, np.float64)


@message("geometry_msgs/msg/PoseWithCovariance", eq=False)
class PoseWithCovariance(Message):
    pose: Pose
    covariance: Float64x36 = field(default_factory=_covariance)  # row-major 6 x 6


@message("geometry_msgs/msg/Twist")
class Twist(Message):
    linear: Vector3
    angular: Vector3


@message("geometry_msgs/msg/TwistWithCovariance", eq=False)
class TwistWithCovariance(Message):
    twist: Twist
    covariance: Float64x36 = field(default_factory=_covariance)


@message("nav_msgs/msg/Odometry", eq=False, kw_only=True)
class Odometry(Message):
    """A robot base's pose in ``header.frame_id`` and its twist in ``child_frame_id``."""

    header: Header = Header()
    child_frame_id: String = ""
    pose: PoseWithCovariance
    twist: TwistWithCovariance


@message("nav_msgs/msg/MapMetaData")
class MapMetaData(Message):
    map_load_time: Time
    resolution: Float32
    width: UInt32
    height: UInt32
    origin: Pose


@message("nav_msgs/msg/OccupancyGrid", eq=False, kw_only=True)
class OccupancyGrid(Message):
    header: Header = Header()
    info: MapMetaData
    data: Int8Seq


@message("geometry_msgs/msg/TransformStamped")
class TransformStamped(Message):
    header: Header
    child_frame_id: String
    transform: Transform


@message("tf2_msgs/msg/TFMessage")
class TFMessage(Message):
    transforms: tuple[TransformStamped, ...] = ()


LASER_SCAN = LaserScan.TYPE
OCCUPANCY_GRID = OccupancyGrid.TYPE
TF_MESSAGE = TFMessage.TYPE
ODOMETRY = Odometry.TYPE
MESSAGE_TYPES: tuple[type[LaserScan | OccupancyGrid | TFMessage | Odometry], ...] = (
    LaserScan,
    OccupancyGrid,
    TFMessage,
    Odometry,
)
