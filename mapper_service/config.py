"""The mapper's settings: every option once (flag, LOCALMAP_* variable, TOML key), and the one
function that turns resolved values into :class:`MapperSettings`. No argparse here."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from common.keys import DEFAULT_PREFIX, Keys
from common.messages import MAX_BEAMS, MAX_CELLS, PRESETS, CellValues
from common.ros2.options import ros2_options
from common.settings import Option, SettingsError, finite, int_in, non_negative, positive
from mapper_service.grid import GridSpec
from mapper_service.tf import TF_OPTIONS

# Beams a scan may have by default: every 2-D scanner we know of has fewer (URG-04LX 682,
# UTM-30LX 1081, a 0.1° 360° scanner 3600); up to MAX_BEAMS with --max-beams.
DEFAULT_MAX_BEAMS = 8192

_cells = int_in(1, MAX_CELLS, "cells")
_int8 = int_in(-128, 127, "(an int8)")


def _unbounded(parse: Callable[[str], float]) -> Callable[[str], float]:
    """``parse``, except that an infinity passes: it means "no limit" (an angle crop, a range
    clip, a no-echo range out to the grid's edge)."""

    def parse_or_inf(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = 0.0
        return v if math.isinf(v) else parse(text)

    return parse_or_inf


_reach = _unbounded(non_negative)


def _cell_value(text: str) -> int | None:
    """One cell value, or ``preset``: the value of the ``--values`` preset."""
    return None if text.strip().lower() == "preset" else _int8(text)


def _preset(text: str) -> CellValues:
    try:
        return PRESETS[text.strip().lower()]
    except KeyError:
        msg = f"{text!r}: use one of {', '.join(PRESETS)}"
        raise ValueError(msg) from None


def _no_echo(text: str) -> float | None:
    t = text.strip().lower()
    return None if t in ("", "max", "range_max") else _reach(t)


def parse_footprint(text: str) -> tuple[float, float, float, float] | None:
    """``"x_min,y_min,x_max,y_max"`` in metres, or empty/``none`` for no footprint."""
    t = text.strip().lower()
    if t in ("", "none"):
        return None
    parts = t.split(",")
    if len(parts) != 4:
        msg = f"{text!r}: expected x_min,y_min,x_max,y_max in metres"
        raise ValueError(msg)
    x0, y0, x1, y1 = (finite(p) for p in parts)
    return (x0, y0, x1, y1)


OPTIONS = (
    Option("prefix", str, DEFAULT_PREFIX, "key prefix"),
    Option("width", _cells, 300, "grid width in cells (along +x)"),
    Option("height", _cells, 300, "grid height in cells (along +y)"),
    Option("resolution", positive, 0.04, "cell size in metres", metavar="M"),
    Option(
        "values",
        _preset,
        "default",
        "cell value preset: default (free 0, occupied 100, unknown 50, probably free 25) "
        "or ros (unknown -1)",
        metavar="PRESET",
    ),
    Option(
        "free", _cell_value, "preset", "value of a free cell (overrides the preset)", metavar="V"
    ),
    Option("occupied", _cell_value, "preset", "value of an occupied cell", metavar="V"),
    Option("unknown", _cell_value, "preset", "value of an unknown cell", metavar="V"),
    Option("probably_free", _cell_value, "preset", "value along no-echo beams", metavar="V"),
    Option(
        "no_echo_range",
        _no_echo,
        "max",
        "how far no-echo beams mark probably free, in metres; 'max' = the scan's range_max, "
        "0 = not at all",
        metavar="M",
    ),
    Option("mount_x", finite, 0.0, "scanner position in the map frame, x (m)", metavar="M"),
    Option("mount_y", finite, 0.0, "scanner position in the map frame, y (m)", metavar="M"),
    Option("mount_yaw", finite, 0.0, "scanner heading in the map frame (rad)", metavar="RAD"),
    Option("upside_down", str, False, "scanner mounted upside down (θ → −θ)", flag=True),
    Option("min_range", non_negative, 0.0, "ignore readings nearer than this (m)", metavar="M"),
    Option(
        "max_range",
        _unbounded(positive),
        math.inf,
        "readings at or beyond this count as no echo (m)",
        metavar="M",
    ),
    Option(
        "angle_min",
        _unbounded(finite),
        -math.inf,
        "ignore beams below this scanner angle (rad)",
        metavar="RAD",
    ),
    Option(
        "angle_max",
        _unbounded(finite),
        math.inf,
        "ignore beams above this scanner angle (rad)",
        metavar="RAD",
    ),
    Option(
        "footprint",
        parse_footprint,
        "none",
        "robot footprint never marked: x_min,y_min,x_max,y_max in the map frame (m)",
        metavar="BOX",
    ),
    Option("frame_id", str, "", "frame id of the grids (default: the scan's frame id)"),
    Option(
        "stale_timeout",
        positive,
        0.5,
        "publish one all-unknown stale grid after this long without a valid scan (s)",
        metavar="S",
    ),
    Option("status_every", positive, 10.0, "seconds between one-line status logs", metavar="S"),
    Option(
        "max_beams",
        int_in(1, MAX_BEAMS, "beams"),
        DEFAULT_MAX_BEAMS,
        "scans with more beams are rejected (too_many_beams)",
        metavar="N",
    ),
    *ros2_options("local_map"),
    *TF_OPTIONS,
    Option("log_level", str, "info", "debug, info, warning or error"),
)


@dataclass(frozen=True, slots=True)
class MapperSettings:
    spec: GridSpec = dataclasses.field(default_factory=GridSpec)
    prefix: str = DEFAULT_PREFIX
    frame_id: str = ""
    stale_timeout: float = 0.5
    status_every: float = 10.0
    max_beams: int = DEFAULT_MAX_BEAMS
    ros2: bool = True  # also publish nav_msgs/msg/OccupancyGrid (CDR) on the bridge key
    ros2_namespace: str = ""
    mount_z: float = 0.0  # for the static transform (mapper_service.tf)
    scanner_frame_id: str = "laser"


def settings_from(v: Mapping[str, Any]) -> MapperSettings:
    """Resolved option values (already typed, defaults included) → settings; raises
    SettingsError with a one-line reason."""
    base: CellValues = v["values"]

    def pick(name: str) -> int:
        own = v[name]
        return int(getattr(base, name) if own is None else own)

    try:
        spec = GridSpec(
            width=int(v["width"]),
            height=int(v["height"]),
            resolution=float(v["resolution"]),
            values=CellValues(*(pick(n) for n in ("free", "occupied", "unknown", "probably_free"))),
            no_echo_range=v["no_echo_range"],
            mount_x=float(v["mount_x"]),
            mount_y=float(v["mount_y"]),
            mount_yaw=float(v["mount_yaw"]),
            upside_down=bool(v["upside_down"]),
            min_range=float(v["min_range"]),
            max_range=float(v["max_range"]),
            angle_min=float(v["angle_min"]),
            angle_max=float(v["angle_max"]),
            footprint=v["footprint"],
        )
        prefix = Keys(str(v["prefix"])).prefix
    except ValueError as e:
        raise SettingsError(str(e)) from None
    return MapperSettings(
        spec=spec,
        prefix=prefix,
        frame_id=str(v["frame_id"]),
        stale_timeout=float(v["stale_timeout"]),
        status_every=float(v["status_every"]),
        max_beams=int(v["max_beams"]),
        ros2=not v["no_ros2"],
        ros2_namespace=str(v["ros2_namespace"]),
        mount_z=float(v["mount_z"]),
        scanner_frame_id=str(v["scanner_frame_id"]),
    )
