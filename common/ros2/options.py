"""The ROS 2 options every publishing service takes: ``--ros2-namespace`` and ``--no-ros2``."""

from __future__ import annotations

from common.ros2.keys import ros2_namespace
from common.settings import Option

__all__ = ["ros2_options"]


def ros2_options(topic: str) -> tuple[Option, Option]:
    """The two options, worded for the service's ``topic``."""
    return (
        Option(
            "ros2_namespace",
            ros2_namespace,
            "",
            f"ROS 2 namespace, as zenoh-bridge-ros2dds --namespace: the CDR copy goes on "
            f"NS/{topic} instead of {topic}",
            metavar="NS",
        ),
        Option(
            "no_ros2",
            str,
            False,
            f"do not publish the ROS 2 CDR copy on the bridge key {topic}",
            flag=True,
        ),
    )
