"""A byte-exact SCIP 2.0 emulator of the Hokuyo URG-04LX-UG01 on a pseudo-terminal.

* :class:`ScipDevice`: the device state machine, sans-I/O (bytes and times in, bytes out).
* :class:`World`: the room it scans (vectorised raycast plus the sensor's optics).
* :class:`Faults` / :class:`Stats`: fault injection and counters of what was sent.
* :class:`Emulator`: the device behind a pty, with an optional udev-style symlink,
  ``unplug()`` and ``replug()``.
* :class:`ReplayDevice`: serves a recorded transcript verbatim.

The CLI is ``python -m scanner_service.emulator`` (``localmap-emulator``); see docs/emulator.md.
"""

from common.pose import Pose
from scanner_service.emulator.config import INITIAL_STATES, DeviceConfig, InitialState
from scanner_service.emulator.device import ScipDevice
from scanner_service.emulator.echoes import RangeSource, merge_clusters
from scanner_service.emulator.faults import Counters, Faults, Stats
from scanner_service.emulator.replay import ReplayDevice, split_replies
from scanner_service.emulator.requests import LineSplitter
from scanner_service.emulator.server import Device, DeviceFactory, Emulator
from scanner_service.emulator.world import (
    Box,
    Circle,
    Mover,
    Optics,
    Wall,
    World,
    default_world,
    load_world,
    world_from_dict,
)

__all__ = [
    "INITIAL_STATES",
    "Box",
    "Circle",
    "Counters",
    "Device",
    "DeviceConfig",
    "DeviceFactory",
    "Emulator",
    "Faults",
    "InitialState",
    "LineSplitter",
    "Mover",
    "Optics",
    "Pose",
    "RangeSource",
    "ReplayDevice",
    "ScipDevice",
    "Stats",
    "Wall",
    "World",
    "default_world",
    "load_world",
    "merge_clusters",
    "split_replies",
    "world_from_dict",
]
