"""What each role reports about itself, typed: one definition per role, written by the service
and read back by ``localmap status``, the viewer and the demo.

On the wire it is still Status v1 (``role``, ``stamp_ns``, ``state``, ``fields``): a role's
dataclass fields *are* the ``fields`` keys, so no field name is spelled anywhere else. Reading
is strict about what is there and lenient about what is not: a missing field (another version's
status) falls back to its default, while a field of the wrong type, or a state the role does
not define, makes :meth:`RoleStatus.parse` refuse the whole status with :class:`StatusError`.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any, ClassVar, Self

from common.keys import member, role_of
from common.ledger import StreamLedger
from common.messages import DeviceInfo, Status, decode_status
from common.pose import Pose

# A status older than this (the services publish once a second) is shown as stale.
STATUS_STALE_S = 3.0


class StatusError(ValueError):
    """A status payload that does not fit its role's definition."""


class ScannerState(enum.StrEnum):
    STARTING = "starting"
    STREAMING = "streaming"
    WAITING = "waiting"  # no device at the port (unplugged, not yet plugged in)
    RECONNECTING = "reconnecting"  # the device answered, then failed: trying again


class MapperState(enum.StrEnum):
    WAITING = "waiting"  # no scan mapped yet
    MAPPING = "mapping"
    STALE = "stale"


class ViewerState(enum.StrEnum):
    IDLE = "idle"  # no browser connected
    SERVING = "serving"


def figure(default: Any, label: str, fmt: str = "{}", *, rank: int = 50) -> Any:
    """A status field that ``localmap status``, the viewer and the log line show as
    ``label`` (formatted with ``fmt``): by ``rank``, then in the order declared."""
    return field(default=default, metadata={"figure": (rank, label, fmt)})


@dataclass(frozen=True, slots=True, kw_only=True)
class GridShape:
    width: int = 0
    height: int = 0
    resolution: float = 0.0


# A scanner's pose in the grid's frame, by its status name: fields x, y, yaw, upside_down and z
# (the --mount-z height, only for the transform: Foxglove, as ROS 2's /tf_static).
Mount = Pose


@dataclass(kw_only=True)
class RoleStatus:
    """Base of the per-role definitions: encoding to and parsing from Status v1 ``fields``."""

    ROLE: ClassVar[str] = ""
    state: enum.StrEnum
    # The loss ledger (common.ledger): per stream this service sends or receives, by the
    # stream's key less the prefix, what went out, came in, never came, and was lost by cause.
    streams: dict[str, StreamLedger] = field(default_factory=dict)

    def fields(self) -> dict[str, Any]:
        """The Status v1 ``fields`` map (plain msgpack types)."""
        return {
            f.name: _plain(getattr(self, f.name)) for f in _fields(type(self)) if f.name != "state"
        }

    @property
    def member(self) -> str:
        """The key chunk this service reports under (common.keys): its role, or
        ``role.name`` for a named one."""
        return self.ROLE

    def to_status(self, stamp_ns: int) -> Status:
        return Status(
            role=self.member, stamp_ns=stamp_ns, state=str(self.state), fields=self.fields()
        )

    @classmethod
    def parse(cls, status: Status) -> Self:
        """Read a received status; raise :class:`StatusError` if it is not this role's."""
        if role_of(status.role) != cls.ROLE:
            msg = f"role {status.role!r} is not {cls.ROLE!r}"
            raise StatusError(msg)
        hints = _hints(cls)
        try:
            state = hints["state"](status.state)
        except ValueError:
            msg = f"{cls.ROLE} has no state {status.state!r}"
            raise StatusError(msg) from None
        values = _read(cls, status.fields, hints)
        return cls(state=state, **values)

    def figures(self) -> list[tuple[str, str]]:
        """What the terminal and the page show: the fields declared with :func:`figure`."""
        shown = [
            (f.metadata["figure"], f.name) for f in _fields(type(self)) if "figure" in f.metadata
        ]
        shown.sort(key=lambda x: x[0][0])  # stable: declaration order within a rank
        return [(label, fmt.format(getattr(self, name))) for (_, label, fmt), name in shown]

    def problem(self) -> str:
        """Why this service needs attention, or ``""``."""
        return ""

    def summary(self) -> str:
        """The service's periodic one-line log."""
        return " | ".join([str(self.state), *(f"{k} {v}" for k, v in self.figures())])


@dataclass(kw_only=True)
class StreamCounters:
    """What a scanner driver counts about its stream. The driver keeps them (its stats derive
    from this) and the scanner's status reports them: one declaration for both."""

    checksum_errors: int = figure(0, "checksum", rank=60)
    """Replies dropped because a line failed its check character."""
    framing_errors: int = figure(0, "framing", rank=60)
    """Replies dropped for their shape: lost LF LF, a value count unlike the request's."""
    data_errors: int = 0
    """Replies dropped for a non-SCIP character on a line whose sum matched."""
    timeouts: int = figure(0, "timeouts", rank=60)
    """Replies that did not complete in time (a stall)."""
    stream_errors: int = 0
    """Error statuses inside the stream (e.g. 50, hardware trouble)."""
    stale_replies: int = 0
    """Replies to some other command or an older stream, skipped."""
    stream_restarts: int = 0
    """QT + MD after a stall or a stream error; the port stayed open."""
    discarded: int = 0
    """Whole scans thrown away unread by a restart's drain (sent by the device meanwhile)."""

    def counters(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in _fields(StreamCounters)}


@dataclass(kw_only=True)
class ScannerStatus(RoleStatus, StreamCounters):
    ROLE: ClassVar[str] = "scanner"
    state: ScannerState = ScannerState.STARTING
    name: str = ""  # --name: one of several scanners (member scanner.<name>)
    port: str = ""
    rate_hz: float = figure(0.0, "rate", "{:.1f} Hz")
    scans: int = figure(0, "scans")
    # scans lost to a defect in the reply (checksum, framing, data)
    dropped: int = figure(0, "dropped")
    device_faults: int = 0
    reconnects: int = figure(0, "reconnects", rank=70)
    disconnects: int = 0
    ros2_sent: int = 0  # LaserScan copies sent (bridge and rmw_zenoh keys, while one listens)
    ros2_skipped: int = 0  # scans with no LaserScan copy: no ROS 2 subscriber listened
    last_error: str = ""
    device: DeviceInfo = field(default_factory=DeviceInfo)
    latency_s: float = 0.0

    @property
    def member(self) -> str:
        return member(self.ROLE, self.name)

    def problem(self) -> str:
        if self.state is ScannerState.STREAMING:
            return ""
        return f"{self.state}: {self.last_error}" if self.last_error else ""


@dataclass(kw_only=True)
class MapperStatus(RoleStatus):
    ROLE: ClassVar[str] = "mapper"
    state: MapperState = MapperState.WAITING
    rate_hz: float = figure(0.0, "rate", "{:.1f} Hz")
    received: int = 0
    scans_in: int = figure(0, "scans")
    grids_out: int = figure(0, "grids")
    # scans replaced in the mailbox by a newer one before they were mapped
    dropped: int = figure(0, "dropped")
    rejected: dict[str, int] = field(default_factory=dict)
    rejected_total: int = figure(0, "rejected")
    errors: int = 0
    ros2_sent: int = 0  # OccupancyGrid copies sent (bridge and rmw_zenoh keys, while one listens)
    ros2_skipped: int = 0  # grids with no OccupancyGrid copy: no ROS 2 subscriber listened
    build_ms_p50: float | None = None
    build_ms_p99: float | None = None
    map_ms_p50: float | None = None
    map_ms_p99: float | None = None
    # scans answered by tracing while their traversal table was built (on a thread of its own)
    traced: int = 0
    uncorrected: int = 0  # scans taken moving, mapped uncorrected while their fan was built
    tables_built: int = 0  # traversal tables built and kept
    # table builds whose child process could not start or died (then built in the mapper's)
    table_child_failures: int = 0
    stale: bool = False
    stale_reason: str = ""
    scanner_alive: bool | None = None
    last_scan_seq: int = -1
    grid_seq: int = -1
    grid: GridShape = field(default_factory=GridShape)
    mount: Mount = field(default_factory=Mount)
    # Several scanners (--scanner): each one's pose, and whether the last grid holds its scan
    # ("fresh") or not ("missing"); empty with one unnamed scanner.
    mounts: dict[str, Mount] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)
    # A moving robot (docs/mapper.md): odometry samples used, and refused by kind (never used);
    # odometry resets seen; scans whose beams were placed by their own time (deskewed), and
    # scans that had no fresh pose, by reason (no_odometry, stale_odometry, ...); with --memory,
    # the cells of the last grid filled from memory, the obstacle points remembered, and which
    # implementation runs ("compiled" or "numpy": mapper_service/memory.py).
    odom_in: int = figure(0, "odom", rank=55)
    odom_rejected: dict[str, int] = field(default_factory=dict)
    odom_rejected_total: int = figure(0, "odom rejected", rank=55)
    odom_resets: int = 0
    deskewed: int = figure(0, "deskewed", rank=55)
    deskew_skipped: dict[str, int] = field(default_factory=dict)
    # How each scan was placed (interpolated, extrapolated, held at the last pose, unplaced),
    # and the extrapolation horizon the last one was judged by (null before any odometry).
    placement: dict[str, int] = field(default_factory=dict)
    odom_horizon_ms: float | None = None
    memory_cells: int = 0
    memory_points: int = 0
    memory_kernel: str = ""
    # Scan filters (--shadow-filter, --speckle-filter): readings dropped as no data so far.
    shadow_dropped: int = figure(0, "shadows", rank=60)
    speckle_dropped: int = figure(0, "speckles", rank=60)
    # The costmap (--inflation-radius): made (only while something listens), sent on any key.
    costmaps_made: int = figure(0, "costmaps", rank=60)
    costmaps_sent: int = 0
    costmap_ms_p50: float | None = None

    def figures(self) -> list[tuple[str, str]]:
        p50, p99 = self.build_ms_p50, self.build_ms_p99
        build = "-" if p50 is None else f"{p50:.2f}/{'-' if p99 is None else f'{p99:.2f}'} ms"
        return [*super().figures(), ("build p50/p99", build)]

    def problem(self) -> str:
        why = f": {self.stale_reason}" if self.stale_reason else ""
        return f"map stale{why}" if self.stale else ""


@dataclass(kw_only=True)
class ViewerStatus(RoleStatus):
    ROLE: ClassVar[str] = "viewer"
    state: ViewerState = ViewerState.IDLE
    url: str = ""
    clients: int = figure(0, "clients")
    grids_in: int = figure(0, "grids")
    scans_in: int = 0
    frames_sent: int = figure(0, "sent")
    frames_skipped: int = figure(0, "skipped")
    rejected: dict[str, int] = field(default_factory=dict)  # bad messages by kind
    rejected_total: int = figure(0, "rejected")
    errors: int = 0  # failures inside the viewer's own tasks (counted, logged once per kind)

    def summary(self) -> str:
        return f"{self.state} | {self.url} | " + " | ".join(f"{k} {v}" for k, v in self.figures())


ROLES: dict[str, type[RoleStatus]] = {
    c.ROLE: c for c in (ScannerStatus, MapperStatus, ViewerStatus)
}


def parse_status(status: Status) -> RoleStatus | None:
    """The typed status of a known role; ``None`` for a role this version does not know."""
    cls = ROLES.get(role_of(status.role))
    return None if cls is None else cls.parse(status)


def receive_status(key: str, payload: bytes) -> tuple[Status, RoleStatus | None]:
    """A status sample as a consumer must read it: the role is the key's last chunk (a member
    such as ``scanner.front`` for a named scanner), and a payload that claims another is
    refused (a scanner's credentials must not be able to speak for the mapper, nor the front
    scanner for the rear one). Raises MessageError or StatusError."""
    status = decode_status(payload)
    role = key.rsplit("/", 1)[-1]
    if status.role != role:
        msg = f"status on {key} claims role {status.role!r}"
        raise StatusError(msg)
    return status, parse_status(status)


# --- reading and writing fields ----------------------------------------------------------------


_FIELDS: dict[type, tuple[dataclasses.Field[Any], ...]] = {}
_HINTS: dict[type, dict[str, Any]] = {}


def _fields(cls: type) -> tuple[dataclasses.Field[Any], ...]:
    if cls not in _FIELDS:
        _FIELDS[cls] = dataclasses.fields(cls)
    return _FIELDS[cls]


def _hints(cls: type) -> dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


def _plain(v: Any) -> Any:
    if isinstance(v, enum.Enum):
        return v.value
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: _plain(getattr(v, f.name)) for f in _fields(type(v))}
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    return v


def _read(cls: type, data: Any, hints: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if not isinstance(data, dict):
        return out
    for f in _fields(cls):
        if f.name == "state" or f.name not in data:
            continue
        ok, value = _coerce(hints[f.name], data[f.name])
        if not ok:  # missing is fine (another version); present and wrong is not
            msg = f"{cls.__name__} field {f.name!r}: {data[f.name]!r} is not {hints[f.name]}"
            raise StatusError(msg)
        out[f.name] = value
    return out


def _coerce(tp: Any, v: Any) -> tuple[bool, Any]:
    """(True, value) if ``v`` is a valid ``tp``; (False, None) otherwise."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(tp):
            ok, value = _coerce(arg, v)
            if ok:
                return ok, value
        return False, None
    if tp is type(None):
        return v is None, None
    if tp is bool:
        return isinstance(v, bool), v
    if tp is int:
        return isinstance(v, int) and not isinstance(v, bool), v
    if tp is float:
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        return ok, float(v) if ok else None
    if tp is str:
        return isinstance(v, str), v
    if origin is dict:
        _, vt = typing.get_args(tp)
        if not isinstance(v, dict):
            return False, None
        if not all(isinstance(k, str) for k in v):
            return False, None
        items = {k: _coerce(vt, x) for k, x in v.items()}
        if not all(ok for ok, _ in items.values()):
            return False, None
        return True, {k: x for k, (_, x) in items.items()}
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if not isinstance(v, dict):
            return False, None
        return True, tp(**_read(tp, v, _hints(tp)))
    return False, None
