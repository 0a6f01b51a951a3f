"""Where the mapper's odometry comes from: Odometry v1 on ``<prefix>/odom``, and, as the
``--ros2`` mode chooses, ``nav_msgs/msg/Odometry`` (CDR) on the bridge key ``odom``
(``NS/odom``) and on rmw_zenoh's key for ``/odom``. Every sample goes to one
:class:`OdometrySink` (the service, which hands it to the core, which judges it); a payload
that is not an odometry message is counted by kind there too.

Before any decoding, in Zenoh's receive thread, each payload passes :class:`OdometryDoor`: one
larger than :data:`MAX_ODOM_BYTES` is refused (``odom_too_large``), and past
:data:`MAX_ODOM_RATE` samples a second (after a burst) the rest are refused
(``odom_too_fast``), so a flood on the odometry keys costs the mapper a length check and a
counter per payload, as the scans' door does (docs/mapper.md, "Faults").
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol

import zenoh

from common.door import MAX_ODOM_BYTES, Door, Limit
from common.keys import Keys
from common.odometry import Odometry
from common.ros2.options import RmwZenoh

if TYPE_CHECKING:
    from common.ros2.rmw_zenoh import RmwNode

__all__ = [
    "MAX_ODOM_BYTES",
    "MAX_ODOM_RATE",
    "OdometryDoor",
    "OdometrySink",
    "odometry_keys",
    "subscribe_odometry",
]


# Wheel odometry comes at 10 to 100 Hz; the emulator sends up to 1 kHz.
MAX_ODOM_RATE = 1000.0
ODOM_BURST = 200.0  # a receiver held up 0.2 s at the ceiling, or 2 s at 100 Hz


class OdometryDoor(Door):
    """The odometry's size limit and rate ceiling (:class:`common.door.Door`), before
    decoding; refusals ``odom_too_large`` and ``odom_too_fast``."""

    def __init__(
        self,
        *,
        max_bytes: int = MAX_ODOM_BYTES,
        max_rate: float = MAX_ODOM_RATE,
        burst: float = ODOM_BURST,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(Limit(max_bytes, max_rate, burst), prefix="odom_", clock=clock)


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
    door = OdometryDoor()

    def admitted(sample: zenoh.Sample) -> bool:
        size = len(sample.payload)
        if (kind := door.refusal(size)) is None:
            return True
        sink.odometry_refused(kind, door.detail(size, sample.key_expr))
        return False

    def on_odometry(sample: zenoh.Sample) -> None:
        if admitted(sample):
            sink.odometry_payload(sample.payload.to_bytes())

    subs = [session.declare_subscriber(own, on_odometry)]
    if cdr:
        from mapper_service.odom_ros2 import cdr_receiver  # noqa: PLC0415

        decode_cdr = cdr_receiver(sink.odometry, sink.odometry_refused)

        def on_cdr(sample: zenoh.Sample) -> None:
            if admitted(sample):
                decode_cdr(sample)

        subs += [session.declare_subscriber(k, on_cdr) for k in cdr]
    log.info("odometry from %s", ", ".join([own, *cdr]))
    return subs
