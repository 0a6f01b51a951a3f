"""ROS 2 without ROS: ``sensor_msgs/msg/LaserScan`` and ``nav_msgs/msg/OccupancyGrid`` in CDR,
on the Zenoh keys zenoh-bridge-ros2dds maps to ROS 2 topics.

- **Keys.** The bridge drops the topic's leading ``/`` and prefixes its own ``--namespace``:
  ROS ``/scan`` is Zenoh ``scan``, and with ``--namespace /bot1`` it is ``bot1/scan``. There is
  no ``rt/`` prefix (that was the older zenoh-plugin-dds). :class:`Ros2Keys` builds them.
- **Payload.** Full CDR with its 4-byte header (:mod:`common.cdr`); the bridge passes the bytes
  to DDS unchanged. The Zenoh encoding is ``application/cdr`` with the ROS type as schema.
- **Contents.** A LaserScan carries exactly the Scan v1 fields ROS has (stamp, frame id, angles,
  timing, limits, REP 117 ranges; intensities empty); an OccupancyGrid carries the Grid v1
  stamp, frame id, geometry and cells (``map_load_time`` = the stamp). What ROS has no field
  for (seq, device info, raw values, cell-value table, stale flag) stays in the msgpack
  messages only.
- **Back again** (replay): :func:`scan_from_laser_scan` rebuilds the ``angles`` array as
  ``angle_min + i · angle_increment`` (see :func:`beam_angles`) and leaves ``raw`` empty.

The message definitions (``*_MSGDEF``) are the ``ros2msg`` texts MCAP files carry; a test checks
them against rosbags' generator, and the encoders against rosbags' serializer, byte for byte.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
import numpy.typing as npt

from common.cdr import CdrError, CdrReader, CdrWriter
from common.messages import MAX_BEAMS, MAX_CELLS, CellValues, Grid, Scan
from common.settings import Option

__all__ = [
    "CDR",
    "LASER_SCAN",
    "LASER_SCAN_MSGDEF",
    "OCCUPANCY_GRID",
    "OCCUPANCY_GRID_MSGDEF",
    "CdrError",
    "LaserScan",
    "OccupancyGrid",
    "Ros2Keys",
    "Time",
    "beam_angles",
    "decode_laser_scan",
    "decode_occupancy_grid",
    "encode_laser_scan",
    "encode_occupancy_grid",
    "grid_from_occupancy_grid",
    "laser_scan_from_scan",
    "occupancy_grid_from_grid",
    "ros2_namespace",
    "ros2_options",
    "scan_from_laser_scan",
]

CDR = "application/cdr"
LASER_SCAN = "sensor_msgs/msg/LaserScan"
OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"

_SEP = "=" * 80 + "\n"
_HEADER_DEFS = (
    f"{_SEP}MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
    f"{_SEP}MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
)
LASER_SCAN_MSGDEF = (
    "std_msgs/Header header\n"
    "float32 angle_min\nfloat32 angle_max\nfloat32 angle_increment\n"
    "float32 time_increment\nfloat32 scan_time\nfloat32 range_min\nfloat32 range_max\n"
    "float32[] ranges\nfloat32[] intensities\n" + _HEADER_DEFS
)
OCCUPANCY_GRID_MSGDEF = (
    "std_msgs/Header header\nnav_msgs/MapMetaData info\nint8[] data\n"
    + _HEADER_DEFS
    + f"{_SEP}MSG: nav_msgs/MapMetaData\nbuiltin_interfaces/Time map_load_time\n"
    "float32 resolution\nuint32 width\nuint32 height\ngeometry_msgs/Pose origin\n"
    f"{_SEP}MSG: geometry_msgs/Pose\ngeometry_msgs/Point position\n"
    "geometry_msgs/Quaternion orientation\n"
    f"{_SEP}MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n"
    f"{_SEP}MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"
)

_NS = 1_000_000_000


# ---------------------------------------------------------------------------------------------
# Keys and options


_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*")


def ros2_namespace(text: str) -> str:
    """A ROS 2 namespace as the bridge's ``--namespace`` takes it (``/bot1``, ``bot1``, ``a/b``),
    normalised to Zenoh form: no leading or trailing ``/``; empty for none."""
    ns = text.strip().strip("/")
    if ns and not _NAME.fullmatch(ns):
        msg = f"{text!r} is not a ROS 2 namespace (letters, digits, '_', separated by '/')"
        raise ValueError(msg)
    return ns


@dataclass(frozen=True, slots=True)
class Ros2Keys:
    """The Zenoh keys zenoh-bridge-ros2dds maps to our ROS 2 topics (``/scan``, ``/local_map``)."""

    namespace: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "namespace", ros2_namespace(self.namespace))

    def key(self, topic: str) -> str:
        """The key of a ROS topic name (``/scan`` → ``scan``, or ``NS/scan``)."""
        name = topic.strip("/")
        return f"{self.namespace}/{name}" if self.namespace else name

    @property
    def scan(self) -> str:
        return self.key("scan")

    @property
    def local_map(self) -> str:
        return self.key("local_map")


def ros2_options(topic: str) -> tuple[Option, Option]:
    """The two ROS 2 options every publishing service takes (``--ros2-namespace``,
    ``--no-ros2``), worded for its ``topic``."""
    return (
        Option(
            "ros2_namespace",
            ros2_namespace,
            "",
            f"ROS 2 namespace, as zenoh-bridge-ros2dds --namespace: the CDR copy goes on "
            f"NS/{topic} instead of {topic}",
            metavar="NS",
        ),
        Option(
            "no_ros2",
            str,
            False,
            f"do not publish the ROS 2 CDR copy on the bridge key {topic}",
            flag=True,
        ),
    )


# ---------------------------------------------------------------------------------------------
# Messages


@dataclass(frozen=True, slots=True)
class Time:
    """``builtin_interfaces/msg/Time``: seconds and nanoseconds (0 ≤ nanosec < 10⁹ when
    normalised; a decoded message keeps what it carried)."""

    sec: int = 0
    nanosec: int = 0

    @classmethod
    def from_ns(cls, ns: int) -> Time:
        sec, nanosec = divmod(int(ns), _NS)
        return cls(sec, nanosec)

    @property
    def ns(self) -> int:
        return self.sec * _NS + self.nanosec


def _f32() -> npt.NDArray[np.float32]:
    return np.zeros(0, np.float32)


@dataclass(frozen=True, slots=True, eq=False, kw_only=True)
class LaserScan:
    """``sensor_msgs/msg/LaserScan``."""

    stamp: Time = field(default_factory=Time)
    frame_id: str = ""
    angle_min: float = 0.0
    angle_max: float = 0.0
    angle_increment: float = 0.0
    time_increment: float = 0.0
    scan_time: float = 0.0
    range_min: float = 0.0
    range_max: float = 0.0
    ranges: npt.NDArray[np.float32] = field(default_factory=_f32)
    intensities: npt.NDArray[np.float32] = field(default_factory=_f32)


@dataclass(frozen=True, slots=True, eq=False, kw_only=True)
class OccupancyGrid:
    """``nav_msgs/msg/OccupancyGrid`` (its ``info`` flattened)."""

    stamp: Time = field(default_factory=Time)
    frame_id: str = ""
    map_load_time: Time = field(default_factory=Time)
    resolution: float = 0.0
    width: int = 0
    height: int = 0
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    data: npt.NDArray[np.int8] = field(default_factory=lambda: np.zeros(0, np.int8))


def _write_header(w: CdrWriter, stamp: Time, frame_id: str) -> None:
    w.int32(stamp.sec)
    w.uint32(stamp.nanosec)
    w.string(frame_id)


def _read_time(r: CdrReader, what: str) -> Time:
    return Time(r.int32(f"{what}.sec"), r.uint32(f"{what}.nanosec"))


_SCAN_FLOATS = (
    "angle_min",
    "angle_max",
    "angle_increment",
    "time_increment",
    "scan_time",
    "range_min",
    "range_max",
)


def encode_laser_scan(msg: LaserScan) -> bytes:
    """The full CDR payload (header included) of a LaserScan."""
    w = CdrWriter()
    _write_header(w, msg.stamp, msg.frame_id)
    for name in _SCAN_FLOATS:
        w.float32(getattr(msg, name))
    w.sequence(msg.ranges, "<f4")
    w.sequence(msg.intensities, "<f4")
    return w.getvalue()


def decode_laser_scan(payload: bytes | bytearray | memoryview) -> LaserScan:
    """A LaserScan from its CDR payload; :class:`CdrError` if the bytes are not one."""
    r = CdrReader(payload)
    stamp = _read_time(r, "header.stamp")
    frame_id = r.string("header.frame_id")
    f = [r.float32(name) for name in _SCAN_FLOATS]
    ranges = r.sequence("f4", "ranges")
    intensities = r.sequence("f4", "intensities")
    r.finish()
    return LaserScan(
        stamp=stamp,
        frame_id=frame_id,
        angle_min=f[0],
        angle_max=f[1],
        angle_increment=f[2],
        time_increment=f[3],
        scan_time=f[4],
        range_min=f[5],
        range_max=f[6],
        ranges=ranges,
        intensities=intensities,
    )


def encode_occupancy_grid(msg: OccupancyGrid) -> bytes:
    """The full CDR payload (header included) of an OccupancyGrid."""
    w = CdrWriter()
    _write_header(w, msg.stamp, msg.frame_id)
    w.int32(msg.map_load_time.sec)
    w.uint32(msg.map_load_time.nanosec)
    w.float32(msg.resolution)
    w.uint32(msg.width)
    w.uint32(msg.height)
    for value in (*msg.position, *msg.orientation):  # the first float64 is where padding goes
        w.float64(value)
    w.sequence(msg.data, "i1")
    return w.getvalue()


def decode_occupancy_grid(payload: bytes | bytearray | memoryview) -> OccupancyGrid:
    """An OccupancyGrid from its CDR payload; :class:`CdrError` if the bytes are not one."""
    r = CdrReader(payload)
    stamp = _read_time(r, "header.stamp")
    frame_id = r.string("header.frame_id")
    load = _read_time(r, "info.map_load_time")
    resolution = r.float32("info.resolution")
    width = r.uint32("info.width")
    height = r.uint32("info.height")
    p = [r.float64("info.origin.position") for _ in range(3)]
    o = [r.float64("info.origin.orientation") for _ in range(4)]
    data = r.sequence("i1", "data")
    r.finish()
    return OccupancyGrid(
        stamp=stamp,
        frame_id=frame_id,
        map_load_time=load,
        resolution=resolution,
        width=width,
        height=height,
        position=(p[0], p[1], p[2]),
        orientation=(o[0], o[1], o[2], o[3]),
        data=data,
    )


# ---------------------------------------------------------------------------------------------
# Scan v1 / Grid v1 ↔ ROS


def laser_scan_from_scan(scan: Scan) -> LaserScan:
    """The LaserScan of a Scan v1: the same stamp, frame, angle fields, timing, limits and
    ranges (float32 on both sides); no intensities."""
    return LaserScan(
        stamp=Time.from_ns(scan.stamp_ns),
        frame_id=scan.frame_id,
        angle_min=scan.angle_min,
        angle_max=scan.angle_max,
        angle_increment=scan.angle_increment,
        time_increment=scan.time_increment,
        scan_time=scan.scan_time,
        range_min=scan.range_min,
        range_max=scan.range_max,
        ranges=scan.ranges,
    )


def occupancy_grid_from_grid(grid: Grid) -> OccupancyGrid:
    """The OccupancyGrid of a Grid v1: the same stamp (also as ``map_load_time``), frame,
    resolution, size, origin pose and cells."""
    stamp = Time.from_ns(grid.stamp_ns)
    return OccupancyGrid(
        stamp=stamp,
        frame_id=grid.frame_id,
        map_load_time=stamp,
        resolution=grid.resolution,
        width=grid.width,
        height=grid.height,
        position=grid.position,
        orientation=grid.orientation,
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
    limits and timing are widened to their shortest decimal. ValueError if it cannot be one.
    """
    n = int(msg.ranges.size)
    if n > MAX_BEAMS:
        msg_ = f"{n} beams (limit {MAX_BEAMS})"
        raise ValueError(msg_)
    angles = beam_angles(msg.angle_min, msg.angle_increment, n)
    if not np.isfinite(angles).all():
        raise ValueError("the angle fields are not finite")
    return Scan(
        seq=seq,
        stamp_ns=msg.stamp.ns,
        frame_id=msg.frame_id,
        angle_min=float(angles[0]) if n else _widen(msg.angle_min),
        angle_max=float(angles[-1]) if n else _widen(msg.angle_max),
        angle_increment=_widen(msg.angle_increment),
        time_increment=_widen(msg.time_increment),
        scan_time=_widen(msg.scan_time),
        range_min=_widen(msg.range_min),
        range_max=_widen(msg.range_max),
        ranges=np.ascontiguousarray(msg.ranges, np.float32),
        angles=angles,
    )


def grid_from_occupancy_grid(
    msg: OccupancyGrid, *, seq: int, scan_seq: int = -1, values: CellValues | None = None
) -> Grid:
    """A Grid v1 from an OccupancyGrid, for replay. An OccupancyGrid does not say which value
    means what, so ``values`` does (default: the mapper's default preset); ValueError if the
    size and the cells disagree."""
    if msg.width <= 0 or msg.height <= 0 or msg.width * msg.height > MAX_CELLS:
        text = f"grid size {msg.width} x {msg.height}"
        raise ValueError(text)
    if msg.data.size != msg.width * msg.height:
        text = f"{msg.data.size} cells for {msg.width} x {msg.height}"
        raise ValueError(text)
    return Grid(
        seq=seq,
        stamp_ns=msg.stamp.ns,
        frame_id=msg.frame_id,
        resolution=_widen(msg.resolution),
        width=msg.width,
        height=msg.height,
        position=msg.position,
        orientation=msg.orientation,
        data=np.ascontiguousarray(msg.data, np.int8),
        values=values or CellValues(),
        scan_seq=scan_seq,
    )
