"""The mapper's costmap output: for each grid, its costmap (made by the costmap layer,
:class:`mapper_service.costmap.CostmapLayer`) as a Grid v1 on ``<prefix>/costmap`` and as a
CDR ``nav_msgs/msg/OccupancyGrid`` on ``local_costmap`` (the bridge key and/or rmw_zenoh's, as
``--ros2`` chooses, like ``local_map``).

It is put after its grid went out. Each copy goes out only while something subscribes to its
key, and the costmap is made (the core's lazy :attr:`~mapper_service.core.Publish.costmap`)
at most once per grid, only when one of them does: a robot whose planner does not listen pays
nothing. The costmap carries its grid's seq, stamp, ``scan_seq`` and metadata.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import zenoh

from common.keys import Keys
from common.messages import Grid, encode_grid
from common.pubsub import CopyPublisher, undeclare_all
from common.ratelimit import RateLimitedLog
from common.ros2.keys import Ros2Keys
from mapper_service.config import MapperSettings

if TYPE_CHECKING:
    from common.ros2.output import Ros2Output
    from common.ros2.rmw_zenoh import RmwNode

COSTMAP_TOPIC = "local_costmap"  # the ROS 2 topic, relative to the namespace


class CostmapOutput:
    """Declared by :meth:`open`, fed one grid at a time by :meth:`put`, closed by
    :meth:`close`; counters for the mapper's status."""

    def __init__(self, settings: MapperSettings) -> None:
        self._settings = settings
        self.keys: list[str] = []
        self._pub: CopyPublisher | None = None
        self._ros: Ros2Output | None = None

    @classmethod
    def of(cls, settings: MapperSettings) -> CostmapOutput | None:
        """The output ``--inflation-radius`` asks for; None without one."""
        return None if settings.inflation is None else cls(settings)

    def open(self, session: zenoh.Session, node: RmwNode | None, rl: RateLimitedLog) -> None:
        s = self._settings
        key = Keys(s.prefix).costmap
        self._pub = CopyPublisher(session, key, zenoh.Encoding(Grid.ENCODING), "costmap", rl)
        bridge = Ros2Keys(s.ros2_namespace).local_costmap if s.ros2 else None
        if bridge is not None or node is not None:
            # ROS 2's modules only when a ROS 2 output is on (see common.ros2.output)
            from common.ros2.output import grid_copies  # noqa: PLC0415

            self._ros = grid_copies(session, COSTMAP_TOPIC, bridge, node, rl)
        self.keys = [key, *(self._ros.keys if self._ros else [])]

    def put(self, seq: int, made: Callable[[], Grid]) -> bool:
        """Publish the costmap of grid ``seq`` (``made()``: made when first called, once) on
        each key that has a listener; True if it went out on ours (``<prefix>/costmap``)."""
        if self._pub is None:
            return False
        sent = self._pub.put(lambda: encode_grid(made()), seq)
        if self._ros is not None:
            self._ros.put_made(made, seq)
        return bool(sent)

    def status(self) -> dict[str, Any]:
        """Its MapperStatus field (the costmaps made are the layer's: mapper_service.costmap)."""
        sent = (self._pub.sent if self._pub else 0) + (self._ros.sent if self._ros else 0)
        return {"costmaps_sent": sent}

    def undeclare(self) -> None:
        handles: list[Any] = [self._ros, self._pub]
        undeclare_all(*handles)
        self._pub = self._ros = None
