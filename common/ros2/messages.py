"""The ROS 2 message types this project speaks, declared once (see :mod:`common.ros2.schema`).

The classes mirror the ROS definitions field for field, nesting included, so that a message
here, one decoded by rosbags and one decoded by rclpy have the same attribute paths
(``msg.header.stamp.sec``, ``msg.info.origin.position.x``). Defaults are ROS's (zeros, empty,
the identity quaternion).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from common.ros2.schema import Float32, Float32Seq, Float64, Int8Seq, Int32, String, UInt32

__all__ = [
    "LASER_SCAN",
    "MESSAGE_TYPES",
    "OCCUPANCY_GRID",
    "TF_MESSAGE",
    "Header",
    "LaserScan",
    "MapMetaData",
    "OccupancyGrid",
    "Point",
    "Pose",
    "Quaternion",
    "TFMessage",
    "Time",
    "Transform",
    "TransformStamped",
    "Vector3",
]

_NS = 1_000_000_000


def _f32() -> Float32Seq:
    return np.zeros(0, np.float32)


def _i8() -> Int8Seq:
    return np.zeros(0, np.int8)


@dataclass(frozen=True, slots=True)
class Time:
    """``builtin_interfaces/msg/Time``: seconds and nanoseconds (0 ≤ nanosec < 10⁹ when
    normalised; a decoded message keeps what it carried)."""

    TYPE: ClassVar[str] = "builtin_interfaces/msg/Time"
    sec: Int32 = 0
    nanosec: UInt32 = 0

    @classmethod
    def from_ns(cls, ns: int) -> Time:
        sec, nanosec = divmod(int(ns), _NS)
        return cls(sec, nanosec)

    @property
    def ns(self) -> int:
        return self.sec * _NS + self.nanosec


@dataclass(frozen=True, slots=True)
class Header:
    TYPE: ClassVar[str] = "std_msgs/msg/Header"
    stamp: Time = Time()
    frame_id: String = ""


@dataclass(frozen=True, slots=True, eq=False, kw_only=True)
class LaserScan:
    TYPE: ClassVar[str] = "sensor_msgs/msg/LaserScan"
    header: Header = Header()
    angle_min: Float32 = 0.0
    angle_max: Float32 = 0.0
    angle_increment: Float32 = 0.0
    time_increment: Float32 = 0.0
    scan_time: Float32 = 0.0
    range_min: Float32 = 0.0
    range_max: Float32 = 0.0
    ranges: Float32Seq = field(default_factory=_f32)
    intensities: Float32Seq = field(default_factory=_f32)


# The x, y, z that Point, Vector3 and Quaternion share (not a message itself).
@dataclass(frozen=True, slots=True)
class _Xyz:
    x: Float64 = 0.0
    y: Float64 = 0.0
    z: Float64 = 0.0


@dataclass(frozen=True, slots=True)
class Point(_Xyz):
    TYPE: ClassVar[str] = "geometry_msgs/msg/Point"


@dataclass(frozen=True, slots=True)
class Vector3(_Xyz):
    TYPE: ClassVar[str] = "geometry_msgs/msg/Vector3"


@dataclass(frozen=True, slots=True)
class Quaternion(_Xyz):
    TYPE: ClassVar[str] = "geometry_msgs/msg/Quaternion"
    w: Float64 = 1.0


@dataclass(frozen=True, slots=True)
class Transform:
    TYPE: ClassVar[str] = "geometry_msgs/msg/Transform"
    translation: Vector3 = Vector3()
    rotation: Quaternion = Quaternion()


@dataclass(frozen=True, slots=True)
class Pose:
    TYPE: ClassVar[str] = "geometry_msgs/msg/Pose"
    position: Point = Point()
    orientation: Quaternion = Quaternion()


@dataclass(frozen=True, slots=True)
class MapMetaData:
    TYPE: ClassVar[str] = "nav_msgs/msg/MapMetaData"
    map_load_time: Time = Time()
    resolution: Float32 = 0.0
    width: UInt32 = 0
    height: UInt32 = 0
    origin: Pose = Pose()


@dataclass(frozen=True, slots=True, eq=False, kw_only=True)
class OccupancyGrid:
    TYPE: ClassVar[str] = "nav_msgs/msg/OccupancyGrid"
    header: Header = Header()
    info: MapMetaData = MapMetaData()
    data: Int8Seq = field(default_factory=_i8)


@dataclass(frozen=True, slots=True)
class TransformStamped:
    TYPE: ClassVar[str] = "geometry_msgs/msg/TransformStamped"
    header: Header = Header()
    child_frame_id: String = ""
    transform: Transform = Transform()


@dataclass(frozen=True, slots=True)
class TFMessage:
    TYPE: ClassVar[str] = "tf2_msgs/msg/TFMessage"
    transforms: tuple[TransformStamped, ...] = ()


LASER_SCAN = LaserScan.TYPE
OCCUPANCY_GRID = OccupancyGrid.TYPE
TF_MESSAGE = TFMessage.TYPE
MESSAGE_TYPES: tuple[type[LaserScan | OccupancyGrid | TFMessage], ...] = (
    LaserScan,
    OccupancyGrid,
    TFMessage,
)
