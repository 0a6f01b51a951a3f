"""The mapper's costmap output: for each grid, its costmap (:mod:`mapper_service.costmap`) as a
Grid v1 on ``<prefix>/costmap`` and as a CDR ``nav_msgs/msg/OccupancyGrid`` on ``local_costmap``
(the bridge key and/or rmw_zenoh's, as ``--ros2`` chooses, like ``local_map``).

Each copy goes out only while something subscribes to its key, and the costmap is computed at
most once per grid, only when one of them does: a robot whose planner does not listen pays
nothing. The costmap carries its grid's seq, stamp, ``scan_seq`` and metadata.
"""

from __future__ import annotations

import collections
import functools
import threading
import time
from typing import TYPE_CHECKING, Any

import zenoh

from common.keys import Keys
from common.messages import Grid, encode_grid
from common.pubsub import CopyPublisher, undeclare_all
from common.ratelimit import RateLimitedLog
from common.ros2.keys import Ros2Keys
from mapper_service.config import MapperSettings
from mapper_service.costmap import Inflater, Inflation, costmap_grid

if TYPE_CHECKING:
    from common.ros2.output import Ros2Output
    from common.ros2.rmw_zenoh import RmwNode

COSTMAP_TOPIC = "local_costmap"  # the ROS 2 topic, relative to the namespace


class CostmapOutput:
    """Declared by :meth:`open`, fed one grid at a time by :meth:`put`, closed by
    :meth:`close`; counters for the mapper's status."""

    def __init__(self, settings: MapperSettings, inflation: Inflation) -> None:
        spec = settings.spec
        self._settings = settings
        self.inflater = Inflater(inflation, spec.width, spec.height, spec.resolution)
        self.keys: list[str] = []
        self._pub: CopyPublisher | None = None
        self._ros: Ros2Output | None = None
        self._lock = threading.Lock()
        self.made = 0  # costmaps computed
        self._ns: collections.deque[int] = collections.deque(maxlen=1000)

    @classmethod
    def of(cls, settings: MapperSettings) -> CostmapOutput | None:
        """The output ``--inflation-radius`` asks for; None without one."""
        return None if settings.inflation is None else cls(settings, settings.inflation)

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

    def put(self, grid: Grid) -> bool:
        """Publish the costmap of ``grid`` on each key that has a listener; True if it went out
        on ours (``<prefix>/costmap``)."""
        if self._pub is None:
            return False
        made = functools.cache(functools.partial(self._make, grid))
        sent = self._pub.put(lambda: encode_grid(made()), grid.seq)
        if self._ros is not None:
            self._ros.put_made(made, grid.seq)
        return bool(sent)

    def _make(self, grid: Grid) -> Grid:
        t0 = time.perf_counter_ns()
        out = costmap_grid(grid, self.inflater)
        with self._lock:
            self.made += 1
            self._ns.append(time.perf_counter_ns() - t0)
        return out

    def status(self) -> dict[str, Any]:
        """Its MapperStatus fields."""
        with self._lock:
            made, ns = self.made, sorted(self._ns)
        sent = (self._pub.sent if self._pub else 0) + (self._ros.sent if self._ros else 0)
        p50 = round(ns[len(ns) // 2] / 1e6, 3) if ns else None
        return {"costmaps_made": made, "costmaps_sent": sent, "costmap_ms_p50": p50}

    def undeclare(self) -> None:
        handles: list[Any] = [self._ros, self._pub]
        undeclare_all(*handles)
        self._pub = self._ros = None
