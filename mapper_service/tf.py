"""The mapper's static transform: base frame → scanner frame, from the mount options.

With ``--frame-id base_link`` the grids are in ``base_link`` and the scans in the scanner's
frame (``laser``): RViz2 and Foxglove need the transform between them. The mapper knows it (the
mount pose it maps with), so it publishes it once, as ``tf2_msgs/msg/TFMessage`` on the bridge
key ``tf_static`` (``/tf_static``), through a latched publisher (a cache of one, like the map's):
a TRANSIENT_LOCAL reader (tf2's static listener, RViz, ``ros2 bag record``) gets it whenever it
joins. The transform: translation (mount x, y, z), rotation yaw about z then roll π about x when
upside down; the stamp is the publish time (static transforms hold for all time).

No transform is published when the grids keep the scan's frame (no ``--frame-id``) or name the
scanner frame itself, or with ``--no-ros2``.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

import zenoh

from common.pubsub import latched_publisher, undeclare_all
from common.ros2.cdr import encode_tf_message
from common.ros2.conversions import static_transform
from common.ros2.keys import CDR, Ros2Keys
from common.ros2.messages import TF_MESSAGE, TFMessage
from common.settings import Option, finite

__all__ = ["TF_OPTIONS", "StaticTransformPublisher", "mount_transform"]

log = logging.getLogger("mapper_service")

TF_OPTIONS = (
    Option(
        "mount_z",
        finite,
        0.0,
        "scanner height in the grid frame (m), for the static transform only",
        metavar="M",
    ),
    Option(
        "scanner_frame_id",
        str,
        "laser",
        "the scanner's frame id: the child of the static transform from --frame-id",
    ),
)


def mount_transform(settings: Any, stamp_ns: int = 0) -> TFMessage | None:
    """The static transform of the mapper's settings, or None when there is none to publish."""
    parent, child = settings.frame_id, settings.scanner_frame_id
    if not settings.ros2 or not parent or not child or parent == child:
        return None
    spec = settings.spec
    return static_transform(
        parent,
        child,
        xyz=(spec.mount_x, spec.mount_y, settings.mount_z),
        yaw=spec.mount_yaw,
        roll=math.pi if spec.upside_down else 0.0,
        stamp_ns=stamp_ns,
    )


class StaticTransformPublisher:
    """Publishes :func:`mount_transform` once on ``tf_static`` and keeps it cached."""

    def __init__(self, session: zenoh.Session, settings: Any) -> None:
        self._session = session
        self._settings = settings
        self.key = Ros2Keys(settings.ros2_namespace).tf_static
        self._pub: Any = None

    def open(self) -> TFMessage | None:
        msg = mount_transform(self._settings, time.time_ns())
        if msg is None:
            return None
        self._pub = latched_publisher(
            self._session, self.key, zenoh.Encoding(CDR).with_schema(TF_MESSAGE)
        )
        self._pub.put(encode_tf_message(msg))
        t = msg.transforms[0]
        log.info("static transform %s -> %s on %s", t.header.frame_id, t.child_frame_id, self.key)
        return msg

    def close(self) -> None:
        undeclare_all(self._pub)
        self._pub = None
