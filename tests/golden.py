"""The golden vectors in tests/data/: built here, checked by test_messages.py.

Run ``python -m tests.golden`` to rewrite them (only when a schema version changes).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from common.messages import CellValues, DeviceInfo, Grid, Scan, encode_grid, encode_scan
from common.odometry import Odometry, encode_odometry

DATA = Path(__file__).parent / "data"


def urg_scan(
    ranges: npt.NDArray[np.float32], *, first_step: int = 44, cluster: int = 1, **extra: Any
) -> Scan:
    """A Scan as the URG-04LX gives it: ``ranges`` from step ``first_step`` every ``cluster``
    steps (front step 384, 1024 steps a turn, 10 scans a second, 0.02..5.6 m)."""
    steps = np.arange(ranges.size) * cluster + first_step - 384
    angles = (steps * 2 * math.pi / 1024).astype(np.float32)
    fields: dict[str, Any] = {
        "seq": 0,
        "stamp_ns": 1_765_000_000_123_456_789,
        "frame_id": "laser",
        "angle_increment": cluster * 2 * math.pi / 1024,
        "time_increment": 0.1 / 1024,
        "scan_time": 0.1,
        "range_min": 0.02,
        "range_max": 5.6,
        **extra,
    }
    return Scan(
        angle_min=float(angles[0]),
        angle_max=float(angles[-1]),
        ranges=ranges,
        angles=angles,
        **fields,
    )


def golden_scan() -> Scan:
    raw = np.array([0, 20, 1234, 5600, 7, 3000, 19, 800], dtype=np.uint16)
    ranges = np.where(raw < 20, np.inf, raw / 1000.0).astype(np.float32)
    ranges[6] = np.nan  # as with --no-echo-codes excluding 19
    return urg_scan(
        ranges,
        cluster=97,
        seq=42,
        device_stamp_ms=16_777_300,
        raw=raw,
        device=DeviceInfo(
            model="URG-04LX-UG01(Simple-URG)(Hokuyo Automatic Co.,Ltd.)",
            serial="H1234567",
            firmware="3.4.03(17/Dec./2012)",
            protocol="SCIP 2.0",
        ),
    )


def golden_scan_intensity() -> Scan:
    """The golden scan as a device with intensities (ME) gives it: Scan v1's optional
    ``intensities``, 18-bit device values (the real UTM-30LX scan's least and most, 137 and
    16219, among them) that float32 holds exactly."""
    strengths = [0, 137, 2400, 16219, 0, 1800, 0, 262143]
    utm = DeviceInfo("UTM-30LX(Hokuyo Automatic Co.,Ltd.)", "H0901234", "P.1.05(17/Apr./2009)")
    device = dataclasses.replace(utm, protocol="SCIP 2.0")
    return dataclasses.replace(
        golden_scan(), device=device, intensities=np.array(strengths, np.float32)
    )


def golden_scan_echoes() -> Scan:
    """The intensity vector from a multi-echo device (NE, ``--echo last``): Scan v1's optional
    ``echo_ranges``, ``echo_intensities`` (three a beam, NaN past a beam's last echo) and
    ``echo``; ``ranges`` and ``intensities`` hold each beam's last echo. The first column is
    always an echo, even one whose range is NaN (an invalid code, beam 6)."""
    nan = math.nan
    base = golden_scan_intensity()
    table = np.full((base.ranges.size, 3), nan, np.float32)
    power = np.full((base.ranges.size, 3), nan, np.float32)
    table[:, 0], power[:, 0] = base.ranges, base.intensities
    table[2, 1:], power[2, 1:] = (2.5, 4.0), (900.0, 120.0)  # three echoes: glass, wall, wall
    table[5, 1], power[5, 1] = 3.75, 50.0
    last, strength = base.ranges.copy(), base.intensities.copy()
    last[[2, 5]], strength[[2, 5]] = (4.0, 3.75), (120.0, 50.0)
    ew = DeviceInfo("UTM-30LX-EW", "H1311111", "1.1.04(18/Sep./2013)", "SCIP 2.0")
    return dataclasses.replace(
        base,
        ranges=last,
        intensities=strength,
        device=ew,
        echo_ranges=table.ravel(),
        echo_intensities=power.ravel(),
        echo="last",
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


def golden_odometry() -> Odometry:
    """A base 1.5 m ahead and 0.25 m left of the odometry origin, heading 3 rad (close to -π:
    the wrap a consumer must get right), driving 0.8 m/s while turning left at 0.5 rad/s."""
    return Odometry(
        stamp_ns=1_765_000_000_123_456_789,
        frame_id="odom",
        child_frame_id="base_link",
        x=1.5,
        y=0.25,
        yaw=3.0,
        vx=0.8,
        vy=0.0,
        wz=0.5,
    )


def expected_odometry_json(o: Odometry) -> dict[str, Any]:
    names = ("stamp_ns", "frame_id", "child_frame_id", "x", "y", "yaw", "vx", "vy", "wz")
    return {"schema": Odometry.SCHEMA, "version": Odometry.VERSION, **_same(o, names)}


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


def _same(msg: Any, names: tuple[str, ...]) -> dict[str, Any]:
    return {name: getattr(msg, name) for name in names}


def expected_scan_json(s: Scan) -> dict[str, Any]:
    return {
        "schema": Scan.SCHEMA,
        "version": Scan.VERSION,
        **_same(s, ("seq", "stamp_ns", "device_stamp_ms", "frame_id", "angle_min", "angle_max")),
        **_same(s, ("angle_increment", "time_increment", "scan_time", "range_min", "range_max")),
        "ranges": _floats(s.ranges),
        "angles": _floats(s.angles),
        "raw": s.raw.tolist(),
        "device": _same(s.device, ("model", "serial", "firmware", "protocol")),
        **({"intensities": _floats(s.intensities)} if s.intensities.size else {}),
        **(
            {
                "echo_ranges": _floats(s.echo_ranges),
                "echo_intensities": _floats(s.echo_intensities),
                "echo": s.echo,
            }
            if s.echo_ranges.size
            else {}
        ),
    }


def expected_grid_json(g: Grid) -> dict[str, Any]:
    return {
        "schema": Grid.SCHEMA,
        "version": Grid.VERSION,
        **_same(g, ("seq", "stamp_ns", "frame_id", "resolution", "width", "height")),
        "origin": {"position": list(g.position), "orientation": list(g.orientation)},
        "data": g.data.tolist(),
        "values": _same(g.values, ("free", "occupied", "unknown", "probably_free")),
        "scan_seq": g.scan_seq,
        "stale": g.stale,
    }


def write() -> None:
    DATA.mkdir(exist_ok=True)
    s, g = golden_scan(), golden_grid()
    (DATA / "scan_v1.msgpack").write_bytes(encode_scan(s))
    (DATA / "scan_v1.json").write_text(json.dumps(expected_scan_json(s), indent=1) + "\n")
    si = golden_scan_intensity()
    (DATA / "scan_v1_intensity.msgpack").write_bytes(encode_scan(si))
    text = json.dumps(expected_scan_json(si), indent=1) + "\n"
    (DATA / "scan_v1_intensity.json").write_text(text)
    se = golden_scan_echoes()
    (DATA / "scan_v1_echoes.msgpack").write_bytes(encode_scan(se))
    (DATA / "scan_v1_echoes.json").write_text(json.dumps(expected_scan_json(se), indent=1) + "\n")
    (DATA / "grid_v1.msgpack").write_bytes(encode_grid(g))
    (DATA / "grid_v1.json").write_text(json.dumps(expected_grid_json(g), indent=1) + "\n")
    o = golden_odometry()
    (DATA / "odometry_v1.msgpack").write_bytes(encode_odometry(o))
    (DATA / "odometry_v1.json").write_text(json.dumps(expected_odometry_json(o), indent=1) + "\n")


if __name__ == "__main__":
    write()
