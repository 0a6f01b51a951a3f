"""The mapper's odometry from ROS 2: ``nav_msgs/msg/Odometry`` (CDR) on the bridge key ``odom``
(``NS/odom``) and on rmw_zenoh's key for ``/odom``, as the ``--ros2`` mode chooses. Imported
only when that mode reads ROS 2 at all (:mod:`~mapper_service.odom_input`), so a mapper with
ROS 2 off loads no CDR codec, message types or rmw_zenoh."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import zenoh

from common.messages import MessageError
from common.ros2 import messages as ros
from common.ros2.cdr import CdrError, decode_odometry
from common.ros2.conversions import odometry_from_ros
from common.ros2.keys import Ros2Keys
from common.ros2.options import RmwZenoh
from common.ros2.qos import ODOM_QOS
from common.ros2.rmw_zenoh import RmwNode, data_key, topic_name

__all__ = ["cdr_keys", "cdr_receiver"]


def cdr_keys(
    *, bridge_namespace: str | None, rmw: RmwZenoh | None, node: RmwNode | None = None
) -> list[str]:
    """The ROS 2 keys (bridge, rmw_zenoh) the mapper reads odometry on; with the rmw_zenoh
    ``node``, its subscription to ``/odom`` is declared in the ROS graph."""
    cdr = []
    if bridge_namespace is not None:
        cdr.append(Ros2Keys(bridge_namespace).odom)
    if node is not None:
        cdr.append(node.subscription("odom", ros.Odometry, ODOM_QOS))
    elif rmw is not None:
        cdr.append(data_key(rmw.domain_id, topic_name(rmw.namespace, "odom"), ros.Odometry))
    return cdr


def cdr_receiver(
    take: Callable[[Any], None], refuse: Callable[[str, str], None]
) -> Callable[[zenoh.Sample], None]:
    """A subscriber callback: each CDR Odometry sample decoded and handed to ``take``, or
    refused by kind."""

    def on_cdr(sample: zenoh.Sample) -> None:
        try:
            odom = odometry_from_ros(decode_odometry(sample.payload.to_bytes()))
        except CdrError as e:
            refuse("not_cdr", str(e))
            return
        except MessageError as e:  # no rotation, a frame name past the bound
            refuse(e.kind, e.detail)
            return
        except ValueError as e:
            refuse("non_finite_pose", str(e))
            return
        take(odom)

    return on_cdr
