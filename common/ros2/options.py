"""The ROS 2 options every publishing service takes, and the output they choose.

- ``--ros2 MODE``: ``bridge`` (the default: the CDR copy on the zenoh-bridge-ros2dds keys, as
  before), ``rmw-zenoh`` (on rmw_zenoh's keys, with its tokens and attachment: ROS 2 nodes on
  rmw_zenoh see the topics with no bridge), ``both`` or ``off``. ``--no-ros2`` is ``off``.
- ``--ros2-namespace NS``: the bridge's ``--namespace`` (keys ``NS/scan``), and the ROS
  namespace of the rmw_zenoh node (topic ``/NS/scan``).
- ``--ros2-node NAME``: the rmw_zenoh node's name (each service documents its default).
- ``--ros-domain-id N``: the rmw_zenoh domain; without it ``ROS_DOMAIN_ID``, else 0.

Each also as ``LOCALMAP_<NAME>`` and as a settings-file key (``ros2 = "both"``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from common.ros2.keys import ros2_namespace
from common.settings import InvalidValue, Option, SettingsError, matching

__all__ = [
    "DOMAIN_ID_MAX",
    "RmwZenoh",
    "Ros2Choice",
    "Ros2Mode",
    "namespace_option",
    "ros2_options",
    "ros2_output",
]

DOMAIN_ID_MAX = 232  # ROS 2's documented domain ids are 0..232 (rcl takes any size_t)
ROS_DOMAIN_ID = "ROS_DOMAIN_ID"


class Ros2Mode(StrEnum):
    BRIDGE = "bridge"
    RMW_ZENOH = "rmw-zenoh"
    BOTH = "both"
    OFF = "off"


def ros2_mode(text: str) -> Ros2Mode:
    try:
        return Ros2Mode(text.strip().lower())
    except ValueError:
        msg = f"{text!r}: use {', '.join(m.value for m in Ros2Mode)}"
        raise InvalidValue(msg) from None


def domain_id(text: str) -> int | None:
    """A ROS domain id, 0..232; empty for none given."""
    if not text.strip():
        return None
    try:
        v = int(text)
    except ValueError:
        v = -1
    if not 0 <= v <= DOMAIN_ID_MAX:
        msg = f"{text!r} is not a ROS domain id (a whole number in 0..{DOMAIN_ID_MAX})"
        raise InvalidValue(msg)
    return v


# A ROS 2 node name (letters, digits, '_', not starting with a digit); empty for the default.
node_name = matching(r"[A-Za-z_][A-Za-z0-9_]{0,254}", "a ROS 2 node name (letters, digits, '_')")


@dataclass(frozen=True, slots=True)
class RmwZenoh:
    """Where the rmw_zenoh copies go: the node, its namespace (Zenoh form) and the domain."""

    node: str
    namespace: str = ""
    domain_id: int = 0


@dataclass(frozen=True, slots=True)
class Ros2Choice:
    """What ``--ros2`` and friends chose."""

    mode: Ros2Mode = Ros2Mode.BRIDGE
    namespace: str = ""
    node: str = ""
    domain_id: int = 0

    @property
    def bridge(self) -> bool:
        return self.mode in (Ros2Mode.BRIDGE, Ros2Mode.BOTH)

    @property
    def rmw_zenoh(self) -> RmwZenoh | None:
        if self.mode not in (Ros2Mode.RMW_ZENOH, Ros2Mode.BOTH):
            return None
        return RmwZenoh(self.node, self.namespace, self.domain_id)


def namespace_option(topic: str) -> Option:
    """``--ros2-namespace``, worded for ``topic`` (also taken by ``localmap replay``)."""
    return Option(
        "ros2_namespace",
        ros2_namespace,
        "",
        f"ROS 2 namespace: the bridge key becomes NS/{topic} (as zenoh-bridge-ros2dds "
        f"--namespace), the rmw_zenoh topic /NS/{topic}",
        metavar="NS",
    )


def ros2_options(topic: str, *, node: str) -> tuple[Option, ...]:
    """The options, worded for the service's ``topic`` and its default rmw_zenoh ``node``."""
    return (
        Option(
            "ros2",
            ros2_mode,
            Ros2Mode.BRIDGE.value,
            f"ROS 2 output: bridge (CDR on the zenoh-bridge-ros2dds key {topic}), rmw-zenoh "
            f"(on rmw_zenoh's key D/{topic}/TYPE/HASH with its tokens: no bridge), both, off",
            metavar="MODE",
        ),
        namespace_option(topic),
        Option(
            "ros2_node",
            node_name,
            "",
            f"the rmw_zenoh node's name (default {node})",
            metavar="NAME",
        ),
        Option(
            "ros_domain_id",
            domain_id,
            "",
            f"the rmw_zenoh domain id (default: ${ROS_DOMAIN_ID}, else 0)",
            metavar="N",
        ),
        Option("no_ros2", str, False, "no ROS 2 output at all: the same as --ros2 off", flag=True),
    )


def ros2_output(
    values: Mapping[str, Any], *, node: str, env: Mapping[str, str] = os.environ
) -> Ros2Choice:
    """The output the resolved option ``values`` choose; ``node`` is the service's default node
    name. Raises SettingsError for a bad ``ROS_DOMAIN_ID``."""
    mode = Ros2Mode.OFF if values["no_ros2"] else Ros2Mode(values["ros2"])
    domain = values["ros_domain_id"]
    if domain is None and env.get(ROS_DOMAIN_ID, "").strip():
        try:
            domain = domain_id(env[ROS_DOMAIN_ID])
        except InvalidValue as e:
            raise SettingsError(f"{ROS_DOMAIN_ID}: {e}") from None
    return Ros2Choice(
        mode=mode,
        namespace=values["ros2_namespace"],
        node=values["ros2_node"] or node,
        domain_id=domain or 0,
    )
