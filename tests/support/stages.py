"""The mapper's place → fuse → layers stages for one scan at a time, as the core runs them
(:func:`mapper_service.core.map_scan`), with the odometry fed by hand: the moving-robot tests'
mapper, without the door or the outputs."""

from __future__ import annotations

from common.messages import OdomPose, Scan
from common.odometry import Odometry
from mapper_service.config import MapperSettings
from mapper_service.core import map_scan
from mapper_service.fusion import Fusion
from mapper_service.grid import Cells
from mapper_service.layers import layers_of
from mapper_service.memory import Ages
from mapper_service.motion import MotionCounters, RobotMotion
from mapper_service.notes import Note


class Stages:
    def __init__(self, settings: MapperSettings) -> None:
        self.motion = RobotMotion(settings)
        self.layers = layers_of(settings, stopwatch=lambda: 0)
        self.spec = settings.spec

    def odometry(self, odom: Odometry, now_ns: int) -> Note | None:
        return self.motion.odometry(odom, now_ns)

    def odometry_payload(self, payload: bytes, now_ns: int) -> Note | None:
        return self.motion.odometry_payload(payload, now_ns)

    def counters(self) -> MotionCounters:
        return self.motion.counters()

    def grid(
        self, scan: Scan, fusion: Fusion, source: str = ""
    ) -> tuple[Cells, OdomPose | None, Ages | None]:
        """The grid of ``scan`` (scanner ``source`` of ``fusion``), the odometry pose it was
        placed at and its age layer (None: none)."""
        m = map_scan(self.motion, fusion, self.layers, source, scan)
        return m.data, m.placed.odom_pose(), m.age
