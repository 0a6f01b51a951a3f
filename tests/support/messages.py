"""Small messages the unit tests build on: a grid with every cell value, a scan with every
kind of reading, ROS 2's cell values, a device's reply as the scanner service makes it a Scan
v1, and a quaternion rotation to check transforms with."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from common.messages import CellValues, DeviceInfo, Grid, Scan
from scanner_service.geometry import Geometry
from scanner_service.scan import build_scan
from scanner_service.scip import ScanReply

ROS = CellValues(free=0, occupied=100, unknown=-1, probably_free=25)


def _grid(width: int = 5, height: int = 3, values: CellValues | None = None, **kw: object) -> Grid:
    v = values or CellValues()
    rng = np.random.default_rng(7)
    data = rng.choice([v.free, v.occupied, v.unknown, v.probably_free], width * height)
    args: dict[str, object] = {
        "seq": 41,
        "stamp_ns": 1_700_000_000_123_456_789,
        "frame_id": "laser",
        "resolution": 0.04,
        "width": width,
        "height": height,
        "position": (-0.1, -0.06, 0.0),
        "data": data.astype(np.int8),
        "values": v,
        "scan_seq": 40,
        "stale": False,
    }
    args.update(kw)
    return Grid(**args)  # type: ignore[arg-type]


def _scan() -> Scan:
    angles = np.array([-math.pi / 2, 0.0, math.pi / 2, math.pi / 4, 0.1], np.float32)
    ranges = np.array([1.0, 2.0, np.inf, np.nan, 0.01], np.float32)
    return Scan(
        seq=9,
        stamp_ns=123,
        angle_min=-math.pi / 2,
        angle_max=math.pi / 2,
        angle_increment=0.1,
        range_min=0.02,
        range_max=5.6,
        ranges=ranges,
        angles=angles,
    )


def rotate(q: Any, v: np.ndarray) -> np.ndarray:
    """v rotated by the unit quaternion q (x, y, z, w)."""
    u, w = np.array([q.x, q.y, q.z]), q.w
    return np.asarray(v + 2 * np.cross(u, np.cross(u, v) + w * v))


def scan_of(reply: ScanReply, geometry: Geometry, device: DeviceInfo, echo: str = "first") -> Scan:
    """``reply`` of a device of ``geometry`` as the scanner service makes it a Scan v1 (the
    first scan of its run: seq 1, frame ``laser``, every beam)."""
    return build_scan(
        reply,
        geometry=geometry,
        seq=1,
        stamp_ns=5,
        device_ms=9,
        frame_id="laser",
        skip=0,
        device=device,
        echo=echo,
    )
