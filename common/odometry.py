"""Odometry v1: the robot's pose in its odometry frame, as a robot base publishes it on
``<prefix>/odom`` (docs/wire-format.md, Odometry v1).

The mapper uses it to place each beam where it was measured and to carry a memory of cells
with the robot's motion. Decoding refuses what no odometry source could mean (non-finite
values, stamps beyond int64): a :class:`~common.messages.MessageError` per kind. Whether a
sample is plausible *in sequence* (a jump, a stamp far from now) is the receiver's judgement
(mapper_service/odometry.py), since only it knows the samples before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from common.messages import _INT64, FRAME_ID_MAX, MessageError, _Message, _pack, _unpack

__all__ = [
    "Odometry",
    "check_frames",
    "check_quaternion",
    "decode_odometry",
    "encode_odometry",
    "yaw_of_quaternion",
]

_POSE = ("x", "y", "yaw")
_TWIST = ("vx", "vy", "wz")


@dataclass(frozen=True, slots=True, kw_only=True)
class Odometry(_Message, schema="localmap.Odometry", version=1):
    """The base frame's pose in ``frame_id`` at ``stamp_ns`` (host UNIX ns), and optionally
    its body-frame twist (None: not measured)."""

    stamp_ns: int
    frame_id: str = "odom"
    child_frame_id: str = "base_link"
    x: float
    y: float
    yaw: float
    vx: float | None = None
    vy: float | None = None
    wz: float | None = None

    @property
    def has_twist(self) -> bool:
        return self.vx is not None and self.vy is not None and self.wz is not None


def encode_odometry(odom: Odometry) -> bytes:
    twist = {k: float(v) for k in _TWIST if (v := getattr(odom, k)) is not None}
    return _pack(
        odom,
        {
            "stamp_ns": odom.stamp_ns,
            "frame_id": odom.frame_id,
            "child_frame_id": odom.child_frame_id,
            **{k: float(getattr(odom, k)) for k in _POSE},
            **twist,
        },
    )


def decode_odometry(payload: bytes | bytearray | memoryview) -> Odometry:
    """An Odometry v1, refused (``MessageError``) if malformed: ``non_finite_pose`` and
    ``non_finite_twist`` for NaN or infinite values, ``int_range`` for a stamp beyond int64."""
    f = _unpack(payload, Odometry.SCHEMA, Odometry.VERSION)
    stamp = f.get_int("stamp_ns")
    if not _INT64[0] <= stamp <= _INT64[1]:
        raise MessageError("int_range", f"stamp_ns {stamp} beyond int64")
    pose = [float(f.get(k, (int, float))) for k in _POSE]
    if not all(math.isfinite(v) for v in pose):
        raise MessageError("non_finite_pose", f"x, y, yaw = {pose}")
    twist = [f.get(k, (int, float), None) for k in _TWIST]
    if not all(v is None or math.isfinite(v) for v in twist):
        raise MessageError("non_finite_twist", f"vx, vy, wz = {twist}")
    vx, vy, wz = (None if v is None else float(v) for v in twist)
    frames = (f.get_str("frame_id", "odom"), f.get_str("child_frame_id", "base_link"))
    check_frames(*frames)
    return Odometry(
        stamp_ns=stamp,
        frame_id=frames[0],
        child_frame_id=frames[1],
        x=pose[0],
        y=pose[1],
        yaw=pose[2],
        vx=vx,
        vy=vy,
        wz=wz,
    )


def check_frames(frame_id: str, child_frame_id: str) -> None:
    """Refuse (``MessageError`` ``frame_id``) frame names longer than FRAME_ID_MAX."""
    for name, value in (("frame_id", frame_id), ("child_frame_id", child_frame_id)):
        if len(value) > FRAME_ID_MAX:
            msg = f"{name} of {len(value)} characters (at most {FRAME_ID_MAX})"
            raise MessageError("frame_id", msg)


def check_quaternion(x: float, y: float, z: float, w: float) -> None:
    """Refuse (``MessageError`` ``bad_quaternion``) an orientation that is no rotation: not
    finite, or not of unit length (within 1 %; (0, 0, 0, 0) would read as yaw 0)."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not (math.isfinite(n) and abs(n - 1.0) <= 0.01):
        raise MessageError("bad_quaternion", f"orientation ({x}, {y}, {z}, {w}) of norm {n:.3g}")


def yaw_of_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Heading about +z of a quaternion (x, y, z, w): all a 2-D robot needs of it."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
