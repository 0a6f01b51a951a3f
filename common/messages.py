"""Wire messages (msgpack maps), declared once: each type has one encode/decode pair.

A decoder never trusts its input: anything malformed raises :class:`MessageError` whose ``kind``
names what was wrong, so a service can count rejections by kind. docs/wire-format.md describes the
same schemas in language-neutral terms.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import msgpack
import numpy as np
import numpy.typing as npt

from common.pose import Pose

MSGPACK = "application/msgpack"
MAX_BEAMS = 65_536
ECHOES = 3  # a multi-echo scan's echoes a beam (Scan v1's optional echo_ranges)
# The most cells a Grid v1 may hold (4000 x 4000: 160 m at 4 cm, or 16 MB a grid): what no
# local map needs, and what every consumer can afford to decode.
MAX_CELLS = 16_000_000
# A fused grid names at most this many scanners (Grid v1's optional ``sources``).
MAX_SOURCES = 64
_INT64 = (-(2**63), 2**63 - 1)  # seq, stamp_ns and scan_seq: what every consumer's int holds


# The longest frame name a consumer takes (``frame_id``, ``child_frame_id``): ROS 2's are a few
# dozen characters; a longer one is refused (kind ``frame_id``), as a megabyte name would be
# kept, logged and sent on.
FRAME_ID_MAX = 256


class MessageError(ValueError):
    """A payload that is not a valid message of the expected schema."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind
        self.detail = detail


def encoding(schema: str, version: int) -> str:
    """The Zenoh encoding of a message type, e.g. ``application/msgpack;localmap.Scan.v1``."""
    return f"{MSGPACK};{schema}.v{version}"


class _Message:
    """A wire message type: its schema name and version, and the Zenoh encoding they make,
    given once in the class line (``class Scan(_Message, schema="localmap.Scan", version=1)``)."""

    __slots__ = ()
    SCHEMA: ClassVar[str]
    VERSION: ClassVar[int]
    ENCODING: ClassVar[str]

    def __init_subclass__(cls, *, schema: str = "", version: int = 0, **kw: Any) -> None:
        super().__init_subclass__(**kw)
        if schema:  # (``slots=True`` rebuilds the class without them: it keeps these)
            cls.SCHEMA, cls.VERSION, cls.ENCODING = schema, version, encoding(schema, version)


@dataclass(frozen=True, slots=True)
class DeviceInfo:
    """What the scanner reported about itself (VV)."""

    model: str = ""
    serial: str = ""
    firmware: str = ""
    protocol: str = ""


@dataclass(frozen=True, slots=True, eq=False, kw_only=True)
class Scan(_Message, schema="localmap.Scan", version=1):
    """One laser scan. ``ranges`` follow REP 117: +inf no echo, NaN invalid."""

    seq: int
    stamp_ns: int
    device_stamp_ms: int = 0
    frame_id: str = "laser"
    angle_min: float
    angle_max: float
    angle_increment: float
    time_increment: float = 0.0
    scan_time: float = 0.0
    range_min: float
    range_max: float
    ranges: npt.NDArray[np.float32]
    angles: npt.NDArray[np.float32]
    raw: npt.NDArray[np.uint16] = field(default_factory=lambda: np.zeros(0, np.uint16))
    device: DeviceInfo = field(default_factory=DeviceInfo)
    # Optional: each beam's intensity as the device reported it (unitless; empty: none, and
    # then not sent). float32 as in sensor_msgs/LaserScan, exact for SCIP's 18-bit values.
    intensities: npt.NDArray[np.float32] = field(default_factory=lambda: np.zeros(0, np.float32))
    # Optional, multi-echo: every echo of each beam (ECHOES a beam, beam after beam, in the
    # order the device sent them; NaN past a beam's last), in metres as ``ranges``, their
    # intensities alike (NaN past the last), and which of them ``ranges`` holds (``echo``).
    echo_ranges: npt.NDArray[np.float32] = field(default_factory=lambda: np.zeros(0, np.float32))
    echo_intensities: npt.NDArray[np.float32] = field(
        default_factory=lambda: np.zeros(0, np.float32)
    )
    echo: str = ""


@dataclass(frozen=True, slots=True)
class CellValues:
    """The four cell values of a grid (the original design's defaults)."""

    free: int = 0
    occupied: int = 100
    unknown: int = 50
    probably_free: int = 25


# The values a stock ROS consumer reads correctly: -1 is unknown (RViz draws 50 as mid-grey,
# nav2's static layer reads it as free). Probably free keeps 25, which every thresholding
# consumer (nav2 StaticLayer, map_saver) reads as free.
ROS_VALUES = CellValues(free=0, occupied=100, unknown=-1, probably_free=25)
# The named sets a producer offers (the mapper's ``--values``, replay's re-mapping).
PRESETS = {"default": CellValues(), "ros": ROS_VALUES}
# What a costmap's Grid v1 (``<prefix>/costmap``) says its values are: nav2's published scale,
# 0 free .. 98 costs, 99 inscribed, 100 lethal, -1 unknown; nothing is "probably free" in a
# costmap (those cells cost like free ones), so that value is free's.
COSTMAP_VALUES = CellValues(free=0, occupied=100, unknown=-1, probably_free=0)


@dataclass(frozen=True, slots=True)
class OdomPose:
    """The robot's pose in its odometry frame at a grid's stamp (Grid v1's optional ``odom``):
    where the grid was placed, so a consumer can put it in that frame."""

    frame_id: str
    pose: Pose


@dataclass(frozen=True, slots=True, eq=False, kw_only=True)
class Grid(_Message, schema="localmap.Grid", version=1):
    """A local occupancy grid, laid out exactly like ``nav_msgs/OccupancyGrid``."""

    seq: int
    stamp_ns: int
    frame_id: str
    resolution: float
    width: int
    height: int
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    data: npt.NDArray[np.int8]
    values: CellValues = field(default_factory=CellValues)
    scan_seq: int
    stale: bool = False
    # Several scanners fused: each one's name -> "fresh" (its newest scan is in this grid) or
    # "missing" (not: stale or gone). Empty for a one-scanner grid, and then not sent.
    sources: dict[str, str] = field(default_factory=dict)
    # The odometry pose the grid was placed at (the mapper had fresh odometry); None: not sent.
    odom: OdomPose | None = None

    @property
    def yaw(self) -> float:
        """Heading of the grid's origin about +z (rad): all a 2-D consumer needs of the
        orientation quaternion (x, y, z, w)."""
        x, y, z, w = self.orientation
        return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@dataclass(frozen=True, slots=True, kw_only=True)
class Status(_Message, schema="localmap.Status", version=1):
    """A service's health, published once a second on ``<prefix>/status/<role>``."""

    role: str
    stamp_ns: int
    state: str
    fields: dict[str, Any] = field(default_factory=dict)


# ---------------------------------------------------------------------------------------------
# Encoding


def encode_scan(scan: Scan) -> bytes:
    return _pack(
        scan,
        {
            "seq": scan.seq,
            "stamp_ns": scan.stamp_ns,
            "device_stamp_ms": scan.device_stamp_ms,
            "frame_id": scan.frame_id,
            "angle_min": float(scan.angle_min),
            "angle_max": float(scan.angle_max),
            "angle_increment": float(scan.angle_increment),
            "time_increment": float(scan.time_increment),
            "scan_time": float(scan.scan_time),
            "range_min": float(scan.range_min),
            "range_max": float(scan.range_max),
            "ranges": np.ascontiguousarray(scan.ranges, "<f4").tobytes(),
            "angles": np.ascontiguousarray(scan.angles, "<f4").tobytes(),
            "raw": np.ascontiguousarray(scan.raw, "<u2").tobytes(),
            "device": {
                "model": scan.device.model,
                "serial": scan.device.serial,
                "firmware": scan.device.firmware,
                "protocol": scan.device.protocol,
            },
            **_optional_f4("intensities", scan.intensities),
            **_optional_f4("echo_ranges", scan.echo_ranges),
            **_optional_f4("echo_intensities", scan.echo_intensities),
            **({"echo": scan.echo} if scan.echo_ranges.size else {}),
        },
    )


def _optional_f4(key: str, values: npt.NDArray[np.float32]) -> dict[str, bytes]:
    """An optional float32 array's field: absent when the array is empty."""
    return {key: np.ascontiguousarray(values, "<f4").tobytes()} if values.size else {}


def encode_grid(grid: Grid) -> bytes:
    v = grid.values
    return _pack(
        grid,
        {
            "seq": grid.seq,
            "stamp_ns": grid.stamp_ns,
            "frame_id": grid.frame_id,
            "resolution": float(grid.resolution),
            "width": grid.width,
            "height": grid.height,
            "origin": {
                "position": [float(x) for x in grid.position],
                "orientation": [float(x) for x in grid.orientation],
            },
            "data": np.ascontiguousarray(grid.data, np.int8).tobytes(),
            "values": {
                "free": v.free,
                "occupied": v.occupied,
                "unknown": v.unknown,
                "probably_free": v.probably_free,
            },
            "scan_seq": grid.scan_seq,
            "stale": grid.stale,
            **({"sources": dict(grid.sources)} if grid.sources else {}),
            **({"odom": _odom_fields(grid.odom)} if grid.odom is not None else {}),
        },
    )


def _odom_fields(p: OdomPose) -> dict[str, Any]:
    x, y, yaw = (float(v) for v in (p.pose.x, p.pose.y, p.pose.yaw))
    return {"frame_id": p.frame_id, "x": x, "y": y, "yaw": yaw}


def encode_status(status: Status) -> bytes:
    """Its map is the dataclass itself: ``role``, ``stamp_ns``, ``state``, ``fields``."""
    return _pack(status, {f.name: getattr(status, f.name) for f in dataclasses.fields(status)})


def _pack(message: _Message, fields: dict[str, Any]) -> bytes:
    """The message's map: its schema and version first, then ``fields``."""
    head = {"schema": message.SCHEMA, "version": message.VERSION}
    out = msgpack.packb({**head, **fields}, use_bin_type=True)
    assert isinstance(out, bytes)
    return out


def peek_seq(payload: bytes) -> int | None:
    """A message's ``seq`` read without decoding the rest (a large field is skipped, not
    copied), for counting a message that will not be decoded; None if there is none to read."""
    unpacker = msgpack.Unpacker(max_buffer_size=len(payload) or 1)
    unpacker.feed(payload)
    try:
        for _ in range(min(unpacker.read_map_header(), 64)):
            if unpacker.unpack() == "seq":
                seq = unpacker.unpack()
                ok = isinstance(seq, int) and not isinstance(seq, bool)
                return seq if ok and _INT64[0] <= seq <= _INT64[1] else None
            unpacker.skip()
    except (ValueError, msgpack.UnpackException, msgpack.ExtraData, TypeError):
        return None
    return None


# ---------------------------------------------------------------------------------------------
# Decoding


class _Fields:
    """Typed access to a decoded map; every failure is a MessageError with a kind."""

    def __init__(self, m: dict[Any, Any]) -> None:
        self.m = m

    def get(self, key: str, types: tuple[type, ...], default: Any = ...) -> Any:
        if key not in self.m:
            if default is ...:
                raise MessageError("missing_field", f"no field {key!r}")
            return default
        value = self.m[key]
        if isinstance(value, bool) and bool not in types:
            raise MessageError("field_type", f"{key!r} is a bool")
        if not isinstance(value, types):
            names = "/".join(t.__name__ for t in types)
            raise MessageError("field_type", f"{key!r} is {type(value).__name__}, not {names}")
        return value

    def get_int(self, key: str, default: Any = ...) -> int:
        return int(self.get(key, (int,), default))

    def get_float(self, key: str, default: Any = ...) -> float:
        value = float(self.get(key, (int, float), default))
        if math.isnan(value):
            raise MessageError("field_value", f"{key!r} is NaN")
        return value

    def get_str(self, key: str, default: Any = ...) -> str:
        return str(self.get(key, (str,), default))

    def get_bin(self, key: str, default: Any = ...) -> bytes:
        return bytes(self.get(key, (bytes,), default))

    def get_map(self, key: str, default: Any = ...) -> _Fields:
        return _Fields(self.get(key, (dict,), default))

    def get_list(self, key: str, n: int) -> list[float]:
        value = self.get(key, (list, tuple))
        if len(value) != n or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in value
        ):
            raise MessageError("field_type", f"{key!r} must be {n} numbers")
        return [float(x) for x in value]


def _unpack(payload: bytes | bytearray | memoryview, schema: str, version: int) -> _Fields:
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception as e:  # msgpack raises several unrelated types for garbage
        raise MessageError("not_msgpack", f"{type(e).__name__}: {e}") from None
    if not isinstance(obj, dict):
        raise MessageError("not_msgpack", f"top level is {type(obj).__name__}, not a map")
    f = _Fields(obj)
    got = obj.get("schema")
    if got != schema:
        raise MessageError("schema", f"schema {got!r}, expected {schema!r}")
    ver = obj.get("version")
    if ver != version or isinstance(ver, bool):
        raise MessageError("version", f"version {ver!r} is not supported (want {version})")
    return f


def _array(buf: bytes, dtype: str, key: str) -> npt.NDArray[Any]:
    size = np.dtype(dtype).itemsize
    if len(buf) % size:
        raise MessageError("array_size", f"{key!r} is {len(buf)} bytes, not a multiple of {size}")
    return np.frombuffer(buf, dtype=dtype)


_NONE_F4 = np.frombuffer(b"", dtype="<f4")  # an optional float array that is not there


def _read_optional_f4(f: _Fields, key: str) -> npt.NDArray[Any]:
    """An optional float32 array (one empty array, shared and read-only, when it is absent:
    most scans carry none, and each is read on the mapper's path)."""
    return _array(f.get_bin(key), "<f4", key) if key in f.m else _NONE_F4


def decode_scan(payload: bytes | bytearray | memoryview) -> Scan:
    f = _unpack(payload, Scan.SCHEMA, Scan.VERSION)
    ranges = _array(f.get_bin("ranges"), "<f4", "ranges")
    angles = _array(f.get_bin("angles"), "<f4", "angles")
    if ranges.size != angles.size:
        raise MessageError("array_size", f"{ranges.size} ranges but {angles.size} angles")
    if ranges.size > MAX_BEAMS:
        raise MessageError("too_many_beams", f"{ranges.size} beams (limit {MAX_BEAMS})")
    if not np.isfinite(angles).all():
        raise MessageError("non_finite_angles", "angles hold NaN or infinity")
    raw = _array(f.get_bin("raw", b""), "<u2", "raw")
    if raw.size not in (0, ranges.size):
        raise MessageError("array_size", f"{raw.size} raw values but {ranges.size} ranges")
    optional = {
        key: _read_optional_f4(f, key) for key in ("intensities", "echo_ranges", "echo_intensities")
    }
    for key, n in (("intensities", 1), ("echo_ranges", ECHOES), ("echo_intensities", ECHOES)):
        if optional[key].size not in (0, n * ranges.size):
            msg = f"{optional[key].size} {key} for {ranges.size} ranges (want {n} a range)"
            raise MessageError("array_size", msg)
    dev = f.get_map("device", {})
    range_min, range_max = f.get_float("range_min"), f.get_float("range_max")
    return Scan(
        seq=f.get_int("seq"),
        stamp_ns=f.get_int("stamp_ns"),
        device_stamp_ms=f.get_int("device_stamp_ms", 0),
        frame_id=f.get_str("frame_id"),
        angle_min=f.get_float("angle_min"),
        angle_max=f.get_float("angle_max"),
        angle_increment=f.get_float("angle_increment"),
        time_increment=f.get_float("time_increment", 0.0),
        scan_time=f.get_float("scan_time", 0.0),
        range_min=range_min,
        range_max=range_max,
        ranges=ranges,
        angles=angles,
        raw=raw,
        device=DeviceInfo(
            model=dev.get_str("model", ""),
            serial=dev.get_str("serial", ""),
            firmware=dev.get_str("firmware", ""),
            protocol=dev.get_str("protocol", ""),
        ),
        intensities=optional["intensities"],
        echo_ranges=optional["echo_ranges"],
        echo_intensities=optional["echo_intensities"],
        echo=f.get_str("echo", ""),
    )


def decode_grid(payload: bytes | bytearray | memoryview) -> Grid:
    """A Grid v1, refused (a :class:`MessageError` per kind) if it says what no producer could
    mean: see docs/wire-format.md, Grid v1, for the rules."""
    f = _unpack(payload, Grid.SCHEMA, Grid.VERSION)
    width, height = f.get_int("width"), f.get_int("height")
    if width <= 0 or height <= 0:
        raise MessageError("field_value", f"grid size {width} x {height}")
    if width * height > MAX_CELLS:
        raise MessageError("too_many_cells", f"{width} x {height} cells (limit {MAX_CELLS})")
    resolution = f.get_float("resolution")
    if not 0 < resolution < math.inf:
        raise MessageError("bad_resolution", f"resolution {resolution!r} is not a positive size")
    data = _array(f.get_bin("data"), "i1", "data")
    if data.size != width * height:
        raise MessageError("array_size", f"{data.size} cells for {width} x {height}")
    origin = f.get_map("origin")
    pos = origin.get_list("position", 3)
    if not all(math.isfinite(x) for x in pos):
        raise MessageError("non_finite_origin", f"origin position {pos}")
    ori = origin.get_list("orientation", 4)
    if not all(math.isfinite(x) for x in ori):
        raise MessageError("non_finite_orientation", f"origin orientation {ori}")
    vals = f.get_map("values")
    values = [vals.get_int(k) for k in ("free", "occupied", "unknown", "probably_free")]
    if not all(-128 <= v <= 127 for v in values):
        raise MessageError("bad_values", f"cell values {values} are not all int8")
    ints = [f.get_int(k) for k in ("seq", "stamp_ns", "scan_seq")]
    if not all(_INT64[0] <= v <= _INT64[1] for v in ints):
        raise MessageError("int_range", f"seq, stamp_ns, scan_seq {ints} beyond int64")
    return Grid(
        seq=ints[0],
        stamp_ns=ints[1],
        frame_id=f.get_str("frame_id"),
        resolution=resolution,
        width=width,
        height=height,
        position=(pos[0], pos[1], pos[2]),
        orientation=(ori[0], ori[1], ori[2], ori[3]),
        data=data,
        values=CellValues(*values),
        scan_seq=ints[2],
        stale=bool(f.get("stale", (bool,))),
        sources=_sources(f.get_map("sources", {})),
        odom=_odom(f.get_map("odom")) if "odom" in f.m else None,
    )


def _odom(f: _Fields) -> OdomPose:
    """Grid v1's optional ``odom``: a frame name and a finite pose."""
    x, y, yaw = (f.get_float(k) for k in ("x", "y", "yaw"))
    if not all(math.isfinite(v) for v in (x, y, yaw)):
        raise MessageError("non_finite_odom", f"odom pose {(x, y, yaw)}")
    return OdomPose(frame_id=f.get_str("frame_id"), pose=Pose(x, y, yaw))


def _sources(f: _Fields) -> dict[str, str]:
    """Grid v1's optional ``sources``: at most MAX_SOURCES names, each mapped to a string."""
    if len(f.m) > MAX_SOURCES:
        raise MessageError("field_value", f"{len(f.m)} sources (limit {MAX_SOURCES})")
    if not all(isinstance(k, str) for k in f.m):
        raise MessageError("field_type", "'sources' names must be strings")
    return {k: f.get_str(k) for k in f.m}


# A status is a few kB (a mapper fusing 64 scanners: under 20 kB); every consumer decodes each
# one in Zenoh's thread, so a larger payload is refused before it is read.
MAX_STATUS_BYTES = 64 * 1024


def decode_status(payload: bytes | bytearray | memoryview) -> Status:
    """A Status v1; ``too_large`` past MAX_STATUS_BYTES, unread."""
    if len(payload) > MAX_STATUS_BYTES:
        raise MessageError("too_large", f"{len(payload)} bytes (at most {MAX_STATUS_BYTES})")
    f = _unpack(payload, Status.SCHEMA, Status.VERSION)
    return Status(
        role=f.get_str("role"),
        stamp_ns=f.get_int("stamp_ns"),
        state=f.get_str("state"),
        fields=dict(f.get_map("fields", {}).m),
    )
