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
from mapper_service.deskew import BeamMotion
from mapper_service.grid import F64, GridSpec
from mapper_service.grid.scan import Beams, ScanLike, prepare
from mapper_service.grid.traversal import kept_beams
from mapper_service.notes import Note
from mapper_service.odometry import OdometryBuffer

__all__ = ["MotionCounters", "RobotMotion", "ScanMotion", "end_points"]

_DEFAULT_PERIOD_S = 0.1  # a scan period, when a scan does not say its own


def end_points(
    scan: ScanLike | Beams, spec: GridSpec, motion: BeamMotion | None
) -> tuple[F64, F64]:
    """The grid-frame end points (metres) of the scan's hits, each from its scanner's pose at
    its own time (``motion``) or from the mount (None): what the memory keeps as obstacles.
    A scan already prepared for ``spec`` is not prepared nor classified again."""
    ready = scan if isinstance(scan, Beams) else prepare(scan, spec)
    beams = kept_beams(ready.angles, spec)
    r, hit, _ = ready.classify(beams)
    beams, r = beams[hit], r[hit]
    phi = spec.beam_angles(ready.angles[beams])
    x = np.full(r.size, spec.mount.x)
    y = np.full(r.size, spec.mount.y)
    if motion is not None:
        mx, my, yaw = motion.x[beams], motion.y[beams], motion.yaw[beams]
        c, s = np.cos(yaw), np.sin(yaw)
        x, y = mx + c * x - s * y, my + s * x + c * y
        phi = phi + yaw
    return x + r * np.cos(phi), y + r * np.sin(phi)


def _near(a: Pose, b: Pose) -> bool:
    """Two poses no grid can tell apart (a millimetre, a tenth of a milliradian)."""
    return abs(a.x - b.x) + abs(a.y - b.y) < 1e-3 and abs(a.yaw - b.yaw) < 1e-4


@dataclass(frozen=True, slots=True)
class ScanMotion:
    """What the odometry says about one scan: the robot's pose at its stamp (None: no fresh
    odometry) and each beam's pose relative to it (None: no correction)."""

    pose: Pose | None
    beams: BeamMotion | None
    frame_id: str = "odom"

    def odom_pose(self) -> OdomPose | None:
        if self.pose is None:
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
        relative to it (beam i measured at ``stamp_ns + i · time_increment``)."""
        n = int(scan.ranges.size)
        extra = scan.scan_time if scan.scan_time > 0 else _DEFAULT_PERIOD_S
        offsets = np.arange(n + 1, dtype=np.float64) * scan.time_increment
        offsets[-1] = 0.0  # the stamp itself, last
        with self._lock:
            if not len(self._buffer):
                return self._skip("no_odometry")
            poses = self._buffer.poses(scan.stamp_ns, offsets, extra)
            frame = self._buffer.frame_id
            if poses is None:
                return self._skip("stale_odometry")
            if self.deskew:
                self._counts.deskewed += 1
        x, y, yaw = poses
        ref = Pose(float(x[-1]), float(y[-1]), float(yaw[-1]))
        if not self.deskew:
            return ScanMotion(ref, None, frame)
        rx, ry, ryaw = relative(x[:-1], y[:-1], yaw[:-1], ref)
        return ScanMotion(ref, BeamMotion(rx, ry, ryaw), frame)

    def _seen_from(self, scan: Scan, ref: Pose) -> BeamMotion | None:
        """An earlier scan's beams relative to the pose ``ref`` (None: the odometry no longer
        covers it)."""
        offsets = np.arange(scan.ranges.size, dtype=np.float64) * scan.time_increment
        extra = scan.scan_time if scan.scan_time > 0 else _DEFAULT_PERIOD_S
        with self._lock:
            poses = self._buffer.poses(scan.stamp_ns, offsets, extra)
        return None if poses is None else BeamMotion(*relative(*poses, ref))

    def replace(
        self, source: str, scan: Scan, motion: ScanMotion, held: Iterable[str]
    ) -> list[tuple[str, Scan, BeamMotion]]:
        """(The place stage, with several scanners) ``source``'s ``scan`` was placed as
        ``motion``: the other ``held`` scanners' newest scans to place again from the robot's
        pose at its stamp, each with its beams' poses (only those placed from a pose the robot
        has since moved from, and still covered by the odometry)."""
        self._held[source] = (scan, motion.pose)
        ref, out = motion.pose, list[tuple[str, Scan, BeamMotion]]()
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

    def _skip(self, why: str) -> ScanMotion:
        c = self._counts.deskew_skipped
        c[why] = c.get(why, 0) + 1
        return ScanMotion(None, None)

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
            )
