"""Our messages as ROS 2 messages and back.

- **Scan v1 → LaserScan**: exactly the Scan fields ROS has (stamp, frame id, angles, timing,
  limits, REP 117 ranges, and intensities when the scan has them). **Grid v1 →
  OccupancyGrid**: the stamp (also as ``map_load_time``), frame id, geometry and cells. What
  ROS has no field for (seq, device info, raw values, cell-value table, stale flag) stays in
  the msgpack messages only.
- **Mount → TFMessage**: :func:`static_transform`, the scanner's pose on the robot as the one
  transform parent → child that ``/tf_static`` carries.
- **Odometry**: ``nav_msgs/msg/Odometry`` ↔ Odometry v1 (:func:`odometry_from_ros`, what the
  mapper reads from ROS 2; :func:`ros_odometry` for tests and tools): the stamp, both frame
  ids, x, y, the yaw of the quaternion and the planar twist (linear x, y, angular z). Covariances
  and the third dimension stay in ROS.
- **Back again** (replay): :func:`scan_from_laser_scan` rebuilds the ``angles`` array as
  ``angle_min + i · angle_increment`` (see :func:`beam_angles`) and leaves ``raw`` empty;
  :func:`grid_from_occupancy_grid` takes the cell values from the caller.
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Any

import numpy as np
import numpy.typing as npt

from common.messages import MAX_BEAMS, MAX_CELLS, CellValues, Grid, Scan
from common.odometry import Odometry, check_frames, check_quaternion, yaw_of_quaternion
from common.ros2 import messages as ros
from common.ros2.messages import (
    Header,
    LaserScan,
    MapMetaData,
    OccupancyGrid,
    Point,
    Pose,
    Quaternion,
    TFMessage,
    Time,
    Transform,
    TransformStamped,
    Vector3,
)

__all__ = [
    "beam_angles",
    "grid_from_occupancy_grid",
    "laser_scan_from_scan",
    "occupancy_grid_from_grid",
    "odometry_from_ros",
    "ros_odometry",
    "scan_from_laser_scan",
    "static_transform",
]

# The LaserScan fields a Scan v1 has under the same name and meaning (float32 on the wire).
SCAN_FIELDS = (
    "angle_min",
    "angle_max",
    "angle_increment",
    "time_increment",
    "scan_time",
    "range_min",
    "range_max",
)


def laser_scan_from_scan(scan: Scan) -> LaserScan:
    """The LaserScan of a Scan v1: the same stamp, frame, angle fields, timing, limits,
    ranges and intensities (float32 on both sides; empty when the scan has none)."""
    return LaserScan(
        header=Header(Time.from_ns(scan.stamp_ns), scan.frame_id),
        ranges=scan.ranges,
        intensities=scan.intensities,
        **{name: getattr(scan, name) for name in SCAN_FIELDS},
    )


def occupancy_grid_from_grid(grid: Grid) -> OccupancyGrid:
    """The OccupancyGrid of a Grid v1: the same stamp (also as ``map_load_time``), frame,
    resolution, size, origin pose and cells."""
    stamp = Time.from_ns(grid.stamp_ns)
    return OccupancyGrid(
        header=Header(stamp, grid.frame_id),
        info=MapMetaData(
            map_load_time=stamp,
            resolution=grid.resolution,
            width=grid.width,
            height=grid.height,
            origin=Pose(Point(*grid.position), Quaternion(*grid.orientation)),
        ),
        data=grid.data,
    )


def _widen(x: float) -> float:
    """A float32 field as the float64 it most likely was: its shortest decimal (5.6, not
    5.599999904632568), so thresholds such as ``r < range_max`` behave as they did live."""
    return float(str(np.float32(x)))


_TURN = 2.0 * math.pi


def _lattice(a0: float, inc: float) -> tuple[int, int, float] | None:
    """``(k0, step, unit)`` with ``unit = 2π/N`` such that float32(k0·unit) is ``a0`` and
    float32(step·unit) is ``inc``, if the angles sit on such a lattice (small N multiple)."""
    if not (math.isfinite(a0) and math.isfinite(inc)) or inc == 0.0:
        return None
    sign = 1 if inc > 0 else -1
    ratio = Fraction(_TURN / abs(inc)).limit_denominator(100)  # |inc| = 2π · q / p
    p, q = ratio.numerator, ratio.denominator
    if not 0 < p <= 1 << 20 or np.float32(_TURN * q / p) != np.float32(abs(inc)):
        return None
    for m in range(1, 129):
        unit = _TURN / (p * m)
        k0 = round(a0 / unit)
        if np.float32(k0 * unit) == np.float32(a0):
            return k0, sign * q * m, unit
    return None


def beam_angles(angle_min: float, angle_increment: float, count: int) -> npt.NDArray[np.float32]:
    """The beam angles of a LaserScan: ``angle_min + i · angle_increment``, i = 0 … count−1.

    The message holds both as float32, which rounds the scanner's own float64 values, and the
    naive sum then drifts by an ulp here and there. So the sum is done in float64 on the lattice
    the angles came from when there is one: an increment that is a whole fraction of a turn
    (2π·q/N, as on every Hokuyo: 2π/1024 per step) and an ``angle_min`` a whole number of 2π/N
    steps. That gives back the scanner's float32 angles bit for bit. Otherwise (or for any
    other scanner) it is the plain float64 sum, rounded once.
    """
    a0, inc = float(np.float32(angle_min)), float(np.float32(angle_increment))
    i = np.arange(count, dtype=np.float64)
    lattice = _lattice(a0, inc)
    if lattice is not None:
        k0, step, unit = lattice
        return ((k0 + i * step) * unit).astype(np.float32)
    return (a0 + i * inc).astype(np.float32)


def scan_from_laser_scan(msg: LaserScan, *, seq: int) -> Scan:
    """A Scan v1 from a LaserScan, for replay. ``angles`` is rebuilt by :func:`beam_angles`,
    ``raw`` is empty and the device info unknown (a LaserScan has neither); the float32
    limits and timing are widened to their shortest decimal; intensities come back when there
    is one per range (REP 117 allows none; any other count is dropped). ValueError if it
    cannot be one.
    """
    n = int(msg.ranges.size)
    if n > MAX_BEAMS:
        text = f"{n} beams (limit {MAX_BEAMS})"
        raise ValueError(text)
    angles = beam_angles(msg.angle_min, msg.angle_increment, n)
    if not np.isfinite(angles).all():
        raise ValueError("the angle fields are not finite")
    widened: dict[str, Any] = {name: _widen(getattr(msg, name)) for name in SCAN_FIELDS}
    if n:  # the first and last beam exactly, as the scanner had them
        widened.update(angle_min=float(angles[0]), angle_max=float(angles[-1]))
    return Scan(
        seq=seq,
        stamp_ns=msg.header.stamp.ns,
        frame_id=msg.header.frame_id,
        ranges=np.ascontiguousarray(msg.ranges, np.float32),
        angles=angles,
        intensities=np.ascontiguousarray(
            msg.intensities if msg.intensities.size == n else msg.intensities[:0], np.float32
        ),
        **widened,
    )


def grid_from_occupancy_grid(
    msg: OccupancyGrid, *, seq: int, scan_seq: int = -1, values: CellValues | None = None
) -> Grid:
    """A Grid v1 from an OccupancyGrid, for replay. An OccupancyGrid does not say which value
    means what, so ``values`` does (default: the mapper's default preset); ValueError if the
    size and the cells disagree."""
    info = msg.info
    if info.width <= 0 or info.height <= 0 or info.width * info.height > MAX_CELLS:
        text = f"grid size {info.width} x {info.height}"
        raise ValueError(text)
    if msg.data.size != info.width * info.height:
        text = f"{msg.data.size} cells for {info.width} x {info.height}"
        raise ValueError(text)
    p, o = info.origin.position, info.origin.orientation
    return Grid(
        seq=seq,
        stamp_ns=msg.header.stamp.ns,
        frame_id=msg.header.frame_id,
        resolution=_widen(info.resolution),
        width=info.width,
        height=info.height,
        position=(p.x, p.y, p.z),
        orientation=(o.x, o.y, o.z, o.w),
        data=np.ascontiguousarray(msg.data, np.int8),
        values=values or CellValues(),
        scan_seq=scan_seq,
    )


def static_transform(
    parent: str,
    child: str,
    *,
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0),
    yaw: float = 0.0,
    roll: float = 0.0,
    stamp_ns: int = 0,
) -> TFMessage:
    """The TFMessage of one transform ``parent`` → ``child``: the child's origin at ``xyz`` in
    the parent, turned by ``yaw`` about z, then by ``roll`` about the turned x (π for a scanner
    mounted upside down), as ``static_transform_publisher --yaw Y --roll R`` gives it."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    rotation = Quaternion(sr * cy, sr * sy, cr * sy, cr * cy)  # q(yaw about z) · q(roll about x)
    return TFMessage(
        (
            TransformStamped(
                Header(Time.from_ns(stamp_ns), parent),
                child,
                Transform(Vector3(*xyz), rotation),
            ),
        )
    )


def odometry_from_ros(msg: ros.Odometry) -> Odometry:
    """The planar part of a ``nav_msgs/msg/Odometry`` (ValueError if a value is not finite:
    decode_odometry's kinds, ``non_finite_pose`` / ``non_finite_twist``, apply; MessageError
    ``bad_quaternion`` for an orientation that is no rotation, ``frame_id`` for a frame name
    past FRAME_ID_MAX)."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    t = msg.twist.twist
    check_quaternion(q.x, q.y, q.z, q.w)
    check_frames(msg.header.frame_id, msg.child_frame_id)
    pose = (p.x, p.y, yaw_of_quaternion(q.x, q.y, q.z, q.w))
    twist = (t.linear.x, t.linear.y, t.angular.z)
    if not all(math.isfinite(v) for v in pose):
        msg_ = f"pose {pose} is not finite"
        raise ValueError(msg_)
    if not all(math.isfinite(v) for v in twist):
        msg_ = f"twist {twist} is not finite"
        raise ValueError(msg_)
    return Odometry(
        stamp_ns=msg.header.stamp.ns,
        frame_id=msg.header.frame_id,
        child_frame_id=msg.child_frame_id,
        x=pose[0],
        y=pose[1],
        yaw=pose[2],
        vx=twist[0],
        vy=twist[1],
        wz=twist[2],
    )


def ros_odometry(odom: Odometry) -> ros.Odometry:
    """Odometry v1 as a ``nav_msgs/msg/Odometry`` (z 0, covariances 0; no twist: 0)."""
    half = odom.yaw / 2
    return ros.Odometry(
        header=Header(Time.from_ns(odom.stamp_ns), odom.frame_id),
        child_frame_id=odom.child_frame_id,
        pose=ros.PoseWithCovariance(
            Pose(Point(odom.x, odom.y, 0.0), Quaternion(0.0, 0.0, math.sin(half), math.cos(half)))
        ),
        twist=ros.TwistWithCovariance(
            ros.Twist(
                Vector3(odom.vx or 0.0, odom.vy or 0.0, 0.0), Vector3(0.0, 0.0, odom.wz or 0.0)
            )
        ),
    )
