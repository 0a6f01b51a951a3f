"""Where the mapper's odometry comes from: Odometry v1 on ``<prefix>/odom``, and, as the
``--ros2`` mode chooses, ``nav_msgs/msg/Odometry`` (CDR) on the bridge key ``odom``
(``NS/odom``) and on rmw_zenoh's key for ``/odom``. Every sample goes to one
:class:`OdometrySink` (the service, which hands it to the core, which judges it); a payload
that is not an odometry message is counted by kind there too.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Any, Protocol

import zenoh

from common.keys import Keys
from common.odometry import Odometry
from common.ros2.options import RmwZenoh

if TYPE_CHECKING:
    from common.ros2.rmw_zenoh import RmwNode

__all__ = ["OdometrySink", "odometry_keys", "subscribe_odometry"]


class OdometrySink(Protocol):
    """Where the odometry subscribers hand what they receive (on Zenoh's threads)."""

    def odometry_payload(self, payload: bytes) -> None: ...
    def odometry(self, odom: Odometry) -> None: ...
    def odometry_refused(self, kind: str, detail: str) -> None: ...


log = logging.getLogger("mapper_service")


def odometry_keys(
    keys: Keys, *, bridge_namespace: str | None, rmw: RmwZenoh | None, node: RmwNode | None = None
) -> tuple[str, list[str]]:
    """The msgpack key, and the ROS 2 keys (bridge, rmw_zenoh) the mapper reads odometry on;
    with the rmw_zenoh ``node``, its subscription to ``/odom`` is declared in the ROS graph."""
    if bridge_namespace is None and rmw is None:
        return keys.odom, []  # (and ROS 2's modules stay unloaded)
    from mapper_service.odom_ros2 import cdr_keys  # noqa: PLC0415

    return keys.odom, cdr_keys(bridge_namespace=bridge_namespace, rmw=rmw, node=node)


def subscribe_odometry(
    session: zenoh.Session,
    sink: OdometrySink,
    keys: Keys,
    *,
    bridge_namespace: str | None,
    rmw: RmwZenoh | None,
    node: RmwNode | None = None,
) -> list[Any]:
    """Declare the odometry subscribers (undeclare them with the rest)."""
    own, cdr = odometry_keys(keys, bridge_namespace=bridge_namespace, rmw=rmw, node=node)

    def on_odometry(sample: zenoh.Sample) -> None:
        sink.odometry_payload(sample.payload.to_bytes())

    subs = [session.declare_subscriber(own, on_odometry)]
    if cdr:
        from mapper_service.odom_ros2 import cdr_receiver  # noqa: PLC0415

        on_cdr = cdr_receiver(sink.odometry, sink.odometry_refused)
        subs += [session.declare_subscriber(k, on_cdr) for k in cdr]
    log.info("odometry from %s", ", ".join([own, *cdr]))
    return subs
