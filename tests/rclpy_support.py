"""ROS 2's own type support for the tests: rclpy from the Kilted wheels (the ``ros2-test`` extra).

The wheels install a ``.pth`` hook (ros_wheels_bootstrapper) that re-executes the interpreter
once with ``LD_LIBRARY_PATH`` pointing at their bundled libraries, so ``import rclpy`` works in
the venv with no set-up; ``rclpy.serialization`` needs no ``rclpy.init()``. Where the wheels
cannot install (they exist for CPython 3.11 on x86-64 Linux only) the tests that need them
skip with that reason.
"""

from __future__ import annotations

import json
import platform
import sys
from pathlib import Path
from typing import Any

import pytest

WHEELS = "ROS 2 Kilted wheels (ros-rclpy, ros-sensor-msgs, ros-nav-msgs; the ros2-test extra)"
_SUPPORTED = (
    sys.version_info[:2] == (3, 11) and sys.platform == "linux" and platform.machine() == "x86_64"
)


UNSUPPORTED = (
    f"the {WHEELS} are built for CPython 3.11 on x86-64 Linux only; this is Python "
    f"{platform.python_version()} on {sys.platform}/{platform.machine()}"
)


def rclpy_or_none() -> Any:
    """``rclpy.serialization`` where the wheels can be had, else None (a test that checks more
    than rclpy runs its other checks, then skips with :data:`UNSUPPORTED`)."""
    return rclpy_serialization() if _SUPPORTED else None


def rclpy_serialization() -> Any:
    """``rclpy.serialization``, or a skip that says why it cannot be had here."""
    if not _SUPPORTED:
        pytest.skip(UNSUPPORTED)
    try:
        import rclpy.serialization
    except ImportError as e:  # a supported platform must have them: ./dev test installs them
        pytest.fail(f"the {WHEELS} are not installed or do not load: {e}")
    return rclpy.serialization


def share_json(type_name: str) -> dict[str, Any]:
    """The ``share/<pkg>/msg/<Type>.json`` the ROS 2 package ships (type description + hash)."""
    rclpy_serialization()
    pkg, _, name = type_name.partition("/msg/")
    path = Path(sys.prefix) / "share" / pkg / "msg" / f"{name}.json"
    return dict(json.loads(path.read_text()))
