"""The golden vectors in tests/data/: built here, checked by test_messages.py.

Run ``python -m tests.golden`` to rewrite them (only when a schema version changes).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from common.messages import CellValues, DeviceInfo, Grid, Scan, encode_grid, encode_scan

DATA = Path(__file__).parent / "data"


def golden_scan() -> Scan:
    raw = np.array([0, 20, 1234, 5600, 7, 3000, 19, 800], dtype=np.uint16)
    ranges = np.where(raw < 20, np.inf, raw / 1000.0).astype(np.float32)
    ranges[6] = np.nan  # as with --no-echo-codes excluding 19
    angles = ((np.arange(8) * 97 + 44 - 384) * 2 * math.pi / 1024).astype(np.float32)
    return Scan(
        seq=42,
        stamp_ns=1_765_000_000_123_456_789,
        device_stamp_ms=16_777_300,
        frame_id="laser",
        angle_min=float(angles[0]),
        angle_max=float(angles[-1]),
        angle_increment=97 * 2 * math.pi / 1024,
        time_increment=0.1 / 1024,
        scan_time=0.1,
        range_min=0.02,
        range_max=5.6,
        ranges=ranges,
        angles=angles,
        raw=raw,
        device=DeviceInfo(
            model="URG-04LX-UG01(Simple-URG)(Hokuyo Automatic Co.,Ltd.)",
            serial="H1234567",
            firmware="3.4.03(17/Dec./2012)",
            protocol="SCIP 2.0",
        ),
    )


def golden_grid() -> Grid:
    data = np.full(4 * 3, 50, dtype=np.int8)
    data[[0, 1, 2]] = 0
    data[3] = 100
    data[[5, 6]] = 25
    return Grid(
        seq=7,
        stamp_ns=1_765_000_000_123_456_789,
        frame_id="laser",
        resolution=0.5,
        width=4,
        height=3,
        position=(-1.0, -0.75, 0.0),
        orientation=(0.0, 0.0, 0.0, 1.0),
        data=data,
        values=CellValues(),
        scan_seq=42,
        stale=False,
    )


def _floats(a: Any) -> list[Any]:
    return [
        "inf"
        if math.isinf(x) and x > 0
        else "-inf"
        if math.isinf(x)
        else "nan"
        if math.isnan(x)
        else x
        for x in np.asarray(a, dtype=np.float64).tolist()
    ]


def expected_scan_json(s: Scan) -> dict[str, Any]:
    return {
        "schema": Scan.SCHEMA,
        "version": Scan.VERSION,
        "seq": s.seq,
        "stamp_ns": s.stamp_ns,
        "device_stamp_ms": s.device_stamp_ms,
        "frame_id": s.frame_id,
        "angle_min": s.angle_min,
        "angle_max": s.angle_max,
        "angle_increment": s.angle_increment,
        "time_increment": s.time_increment,
        "scan_time": s.scan_time,
        "range_min": s.range_min,
        "range_max": s.range_max,
        "ranges": _floats(s.ranges),
        "angles": _floats(s.angles),
        "raw": s.raw.tolist(),
        "device": {
            "model": s.device.model,
            "serial": s.device.serial,
            "firmware": s.device.firmware,
            "protocol": s.device.protocol,
        },
    }


def expected_grid_json(g: Grid) -> dict[str, Any]:
    return {
        "schema": Grid.SCHEMA,
        "version": Grid.VERSION,
        "seq": g.seq,
        "stamp_ns": g.stamp_ns,
        "frame_id": g.frame_id,
        "resolution": g.resolution,
        "width": g.width,
        "height": g.height,
        "origin": {"position": list(g.position), "orientation": list(g.orientation)},
        "data": g.data.tolist(),
        "values": {
            "free": g.values.free,
            "occupied": g.values.occupied,
            "unknown": g.values.unknown,
            "probably_free": g.values.probably_free,
        },
        "scan_seq": g.scan_seq,
        "stale": g.stale,
    }


def write() -> None:
    DATA.mkdir(exist_ok=True)
    s, g = golden_scan(), golden_grid()
    (DATA / "scan_v1.msgpack").write_bytes(encode_scan(s))
    (DATA / "scan_v1.json").write_text(json.dumps(expected_scan_json(s), indent=1) + "\n")
    (DATA / "grid_v1.msgpack").write_bytes(encode_grid(g))
    (DATA / "grid_v1.json").write_text(json.dumps(expected_grid_json(g), indent=1) + "\n")


if __name__ == "__main__":
    write()
