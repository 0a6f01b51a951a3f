"""The mapper's view of the robot's motion: odometry in (any thread), and per scan the beams'
poses (deskew: the place stage), and the end points of its hits (what the memory layer keeps,
mapper_service/layers.py). Sans-I/O: no Zenoh, no clock (each
odometry sample comes with the time it arrived), no logging (a refusal is returned as a
:class:`~mapper_service.notes.Note`). The core (:mod:`mapper_service.core`) holds one
:class:`RobotMotion`: :meth:`RobotMotion.place` places a scan, :meth:`RobotMotion.replace` says
which other scanners' held scans to place again at its pose.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from common.messages import MessageError, OdomPose, Scan
from common.odometry import Odometry, decode_odometry
from common.pose import Pose
from common.trajectory import relative, wrap
from mapper_service.config import MapperSettings
from mapper_service.deskew import BeamMotion, Directions
from mapper_service.grid import F64, GridSpec
from mapper_service.grid.scan import Beams, ScanLike, prepare
from mapper_service.notes import Note
from mapper_service.odometry import OdometryBuffer, Placement

__all__ = ["PLACEMENTS", "MotionCounters", "RobotMotion", "ScanMotion", "end_points"]

_DEFAULT_PERIOD_S = 0.1  # a scan period, when a scan does not say its own
PLACEMENTS: tuple[Placement, ...] = ("interpolated", "extrapolated", "held", "unplaced")


def end_points(
    scan: ScanLike | Beams,
    spec: GridSpec,
    motion: BeamMotion | None,
    directions: Directions | None = None,
) -> tuple[F64, F64]:
    """The grid-frame end points (metres) of the scan's hits, each from its scanner's pose at
    its own time (``motion``) or from the mount (None): what the memory keeps as obstacles.
    A scan already prepared for ``spec`` is not prepared nor classified again; ``directions``
    keeps the beams' nominal directions from scan to scan (no trigonometry per scan but the
    motion's, which the correction shares)."""
    ready = scan if isinstance(scan, Beams) else prepare(scan, spec)
    beams, cn, sn = (directions or Directions(1)).of(ready.angles, spec)
    r, hit, _ = ready.classify(beams)
    beams, r, cn, sn = beams[hit], r[hit], cn[hit], sn[hit]
    x: F64 | float = spec.mount.x
    y: F64 | float = spec.mount.y
    if motion is not None:  # each beam turned by its yaw: the angles' sum, from the parts
        mx, my = motion.x[beams], motion.y[beams]
        turn_c, turn_s = motion.trig()
        c, s = turn_c[beams], turn_s[beams]
        if spec.mount.x or spec.mount.y:  # (a scanner off the robot's origin)
            x = mx + c * spec.mount.x - s * spec.mount.y
            y = my + s * spec.mount.x + c * spec.mount.y
        else:
            x, y = mx, my
        cn, sn = cn * c - sn * s, sn * c + cn * s
    return x + r * cn, y + r * sn


def _near(a: Pose, b: Pose) -> bool:
    """Two poses no grid can tell apart (a millimetre, a tenth of a milliradian)."""
    return abs(a.x - b.x) + abs(a.y - b.y) < 1e-3 and abs(a.yaw - b.yaw) < 1e-4


@dataclass(frozen=True, slots=True)
class ScanMotion:
    """What the odometry says about one scan: how it was placed (``placement``,
    mapper_service/odometry.py), the pose it was placed at (``pose``: the robot's at its stamp;
    held, the last pose the odometry gave, which only the memory uses; None: unplaced) and each
    beam's pose relative to it (None: no correction)."""

    pose: Pose | None
    beams: BeamMotion | None
    frame_id: str = "odom"
    placement: Placement = "unplaced"

    @property
    def fresh(self) -> bool:
        """Whether the odometry placed the scan (interpolated or extrapolated within its
        horizon): only then is ``pose`` the robot's at the stamp."""
        return self.placement in ("interpolated", "extrapolated")

    def odom_pose(self) -> OdomPose | None:
        """The grid's ``odom``: the pose at the stamp, only where the odometry placed it."""
        if self.pose is None or not self.fresh:
            return None
        p = self.pose  # (its yaw is unwrapped, for the interpolation: wrapped on the wire)
        return OdomPose(self.frame_id, Pose(p.x, p.y, wrap(p.yaw)))


@dataclass(slots=True)
class MotionCounters:
    """What the mapper reports about odometry (common.status.MapperStatus has the same)."""

    odom_in: int = 0
    odom_rejected: dict[str, int] = field(default_factory=dict)
    odom_resets: int = 0
    deskewed: int = 0
    deskew_skipped: dict[str, int] = field(default_factory=dict)
    placement: dict[str, int] = field(default_factory=lambda: dict.fromkeys(PLACEMENTS, 0))
    horizon_s: float | None = None  # the horizon the last scan was judged by


class RobotMotion:
    """Odometry and deskew for one mapper (the service's settings choose whether to deskew):
    the place stage."""

    def __init__(self, settings: MapperSettings) -> None:
        self.deskew = settings.deskew
        self._lock = threading.Lock()  # guards the buffer and the counters
        self._buffer = OdometryBuffer()
        self.spec = settings.spec
        # several scanners: each one's newest scan, and the pose its beams were placed from
        self._held: dict[str, tuple[Scan, Pose | None]] = {}
        self._counts = MotionCounters()

    # --- odometry in (any thread) ------------------------------------------------------

    def odometry_payload(self, payload: bytes, now_ns: int) -> Note | None:
        """An Odometry v1 payload from ``<prefix>/odom``, arrived at ``now_ns`` (UNIX ns); what
        to log if it is refused."""
        try:
            odom = decode_odometry(payload)
        except MessageError as e:
            return self.refuse(e.kind, e.detail)
        return self.odometry(odom, now_ns)

    def odometry(self, odom: Odometry, now_ns: int) -> Note | None:
        """One odometry sample, arrived at ``now_ns`` (UNIX ns), judged against the ones before
        (mapper_service/odometry.py); what to log if it is refused."""
        with self._lock:
            changes = self._buffer.source_changes
            kind = self._buffer.add(odom, now_ns)
            self._counts.odom_resets = self._buffer.resets
            if kind is None:
                self._counts.odom_in += 1
            changed = self._buffer.source_changes != changes
        if kind is not None:
            return self.refuse(kind, f"odometry stamped {odom.stamp_ns} at {now_ns}")
        if changed:
            frames = (odom.frame_id[:64], odom.child_frame_id[:64])
            return Note("odom:source", logging.INFO, "odometry source now %s -> %s", frames)
        return None

    def refuse(self, kind: str, detail: str) -> Note:
        """An odometry message that could not be read (a ROS 2 copy, say): counted."""
        with self._lock:
            c = self._counts.odom_rejected
            c[kind] = c.get(kind, 0) + 1
        return Note(
            f"odom:{kind}", logging.WARNING, "rejected odometry (kind=%s): %s", (kind, detail)
        )

    # --- per scan (the mapping thread) ----------------------------------------------------

    def place(self, scan: Scan) -> ScanMotion:
        """(The place stage) the pose at the scan's stamp and, with deskew on, each beam's pose
        relative to it (beam i measured at ``stamp_ns + i · time_increment``); beyond the
        odometry's horizon, the last pose it gave, held (counted by cause in
        ``deskew_skipped``)."""
        n = int(scan.ranges.size)
        period = scan.scan_time if scan.scan_time > 0 else _DEFAULT_PERIOD_S
        offsets = np.arange(n + 1, dtype=np.float64) * scan.time_increment
        offsets[-1] = 0.0  # the stamp itself, last
        with self._lock:
            found = self._buffer.locate(scan.stamp_ns, offsets, period)
            if found is None:
                self._count("unplaced", "no_odometry")
                return ScanMotion(None, None)
            frame = self._buffer.frame_id
            self._counts.horizon_s = found.horizon_s
            self._count(found.placement, found.cause)
            if found.poses is None:
                return ScanMotion(found.held, None, frame, found.placement)
            if self.deskew:
                self._counts.deskewed += 1
        x, y, yaw = found.poses
        ref = Pose(float(x[-1]), float(y[-1]), float(yaw[-1]))
        if not self.deskew:
            return ScanMotion(ref, None, frame, found.placement)
        rx, ry, ryaw = relative(x[:-1], y[:-1], yaw[:-1], ref)
        return ScanMotion(ref, BeamMotion(rx, ry, ryaw), frame, found.placement)

    def _seen_from(self, scan: Scan, ref: Pose) -> BeamMotion | None:
        """An earlier scan's beams relative to the pose ``ref`` (None: the odometry no longer
        covers it)."""
        offsets = np.arange(scan.ranges.size, dtype=np.float64) * scan.time_increment
        period = scan.scan_time if scan.scan_time > 0 else _DEFAULT_PERIOD_S
        with self._lock:
            found = self._buffer.locate(scan.stamp_ns, offsets, period)
            poses = None if found is None else found.poses
        return None if poses is None else BeamMotion(*relative(*poses, ref))

    def replace(
        self, source: str, scan: Scan, motion: ScanMotion, held: Iterable[str]
    ) -> list[tuple[str, Scan, BeamMotion]]:
        """(The place stage, with several scanners) ``source``'s ``scan`` was placed as
        ``motion``: the other ``held`` scanners' newest scans to place again from the robot's
        pose at its stamp, each with its beams' poses (only those placed from a pose the robot
        has since moved from, and still covered by the odometry)."""
        ref = motion.pose if motion.fresh else None  # (a held scan's beams are as it saw them)
        self._held[source] = (scan, ref)
        out = list[tuple[str, Scan, BeamMotion]]()
        if ref is None or motion.beams is None:
            return out
        for other in held:
            before, placed = self._held.get(other, (None, None))
            if other == source or before is None or placed is None or _near(placed, ref):
                continue
            if (beams := self._seen_from(before, ref)) is not None:
                out.append((other, before, beams))
                self._held[other] = (before, ref)
        return out

    def _count(self, placement: Placement, cause: str) -> None:
        """(Under the lock) one scan placed so, and why it had no fresh pose (if it had none)."""
        self._counts.placement[placement] += 1
        if cause:
            c = self._counts.deskew_skipped
            c[cause] = c.get(cause, 0) + 1

    def status_fields(self) -> dict[str, Any]:
        """The counters as MapperStatus fields (common/status.py declares the same names)."""
        c = self.counters()
        return {
            "odom_in": c.odom_in,
            "odom_rejected": c.odom_rejected,
            "odom_rejected_total": sum(c.odom_rejected.values()),
            "odom_resets": c.odom_resets,
            "deskewed": c.deskewed,
            "deskew_skipped": c.deskew_skipped,
            "placement": c.placement,
            "odom_horizon_ms": None if c.horizon_s is None else round(c.horizon_s * 1e3, 1),
        }

    def counters(self) -> MotionCounters:
        with self._lock:
            c = self._counts
            return MotionCounters(
                odom_in=c.odom_in,
                odom_rejected=dict(c.odom_rejected),
                odom_resets=c.odom_resets,
                deskewed=c.deskewed,
                deskew_skipped=dict(c.deskew_skipped),
                placement=dict(c.placement),
                horizon_s=c.horizon_s,
            )
