"""The mapper's settings: every option once (flag, LOCALMAP_* variable, TOML key), and the one
function that turns resolved values into :class:`MapperSettings`. No argparse here."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from common.keys import DEFAULT_PREFIX, Keys
from common.messages import CellValues
from common.ros2.options import ros2_options
from common.settings import Option, SettingsError
from mapper_service.grid import ROS_VALUES, GridSpec

PRESETS = {"default": CellValues(), "ros": ROS_VALUES}


def _metres(text: str) -> float:
    v = float(text)
    if math.isnan(v):
        raise ValueError("not a number")
    return v


def _non_negative(text: str) -> float:
    v = _metres(text)
    if v < 0:
        msg = f"{text} is negative"
        raise ValueError(msg)
    return v


def _positive(text: str) -> float:
    v = _metres(text)
    if not v > 0:
        msg = f"{text} is not a positive number"
        raise ValueError(msg)
    return v


def _cells(text: str) -> int:
    v = int(text)
    if v < 1:
        msg = f"{text} is not a positive number of cells"
        raise ValueError(msg)
    return v


def _int8(text: str) -> int | None:
    if text.strip().lower() == "preset":
        return None
    v = int(text)
    if not -128 <= v <= 127:
        msg = f"{text} is not an int8 (-128..127)"
        raise ValueError(msg)
    return v


def _preset(text: str) -> str:
    t = text.strip().lower()
    if t not in PRESETS:
        msg = f"{text!r}: use one of {', '.join(PRESETS)}"
        raise ValueError(msg)
    return t


def _no_echo(text: str) -> float | None:
    t = text.strip().lower()
    if t in ("", "max", "range_max"):
        return None
    return _non_negative(t)


def parse_footprint(text: str) -> tuple[float, float, float, float] | None:
    """``"x_min,y_min,x_max,y_max"`` in metres, or empty/``none`` for no footprint."""
    t = text.strip().lower()
    if t in ("", "none"):
        return None
    parts = t.split(",")
    if len(parts) != 4:
        msg = f"{text!r}: expected x_min,y_min,x_max,y_max in metres"
        raise ValueError(msg)
    x0, y0, x1, y1 = (_metres(p) for p in parts)
    return (x0, y0, x1, y1)


OPTIONS = (
    Option("prefix", str, DEFAULT_PREFIX, "key prefix"),
    Option("width", _cells, 300, "grid width in cells (along +x)"),
    Option("height", _cells, 300, "grid height in cells (along +y)"),
    Option("resolution", _positive, 0.04, "cell size in metres", metavar="M"),
    Option(
        "values",
        _preset,
        "default",
        "cell value preset: default (free 0, occupied 100, unknown 50, probably free 25) "
        "or ros (unknown -1)",
        metavar="PRESET",
    ),
    Option("free", _int8, "preset", "value of a free cell (overrides the preset)", metavar="V"),
    Option("occupied", _int8, "preset", "value of an occupied cell", metavar="V"),
    Option("unknown", _int8, "preset", "value of an unknown cell", metavar="V"),
    Option("probably_free", _int8, "preset", "value along no-echo beams", metavar="V"),
    Option(
        "no_echo_range",
        _no_echo,
        "max",
        "how far no-echo beams mark probably free, in metres; 'max' = the scan's range_max, "
        "0 = not at all",
        metavar="M",
    ),
    Option("mount_x", _metres, 0.0, "scanner position in the map frame, x (m)", metavar="M"),
    Option("mount_y", _metres, 0.0, "scanner position in the map frame, y (m)", metavar="M"),
    Option("mount_yaw", _metres, 0.0, "scanner heading in the map frame (rad)", metavar="RAD"),
    Option("upside_down", str, False, "scanner mounted upside down (θ → −θ)", flag=True),
    Option("min_range", _non_negative, 0.0, "ignore readings nearer than this (m)", metavar="M"),
    Option(
        "max_range",
        _positive,
        math.inf,
        "readings at or beyond this count as no echo (m)",
        metavar="M",
    ),
    Option(
        "angle_min",
        _metres,
        -math.inf,
        "ignore beams below this scanner angle (rad)",
        metavar="RAD",
    ),
    Option(
        "angle_max", _metres, math.inf, "ignore beams above this scanner angle (rad)", metavar="RAD"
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
        _positive,
        0.5,
        "publish one all-unknown stale grid after this long without a valid scan (s)",
        metavar="S",
    ),
    Option("status_every", _positive, 10.0, "seconds between one-line status logs", metavar="S"),
    *ros2_options("local_map"),
    Option("log_level", str, "info", "debug, info, warning or error"),
)


@dataclass(frozen=True, slots=True)
class MapperSettings:
    spec: GridSpec = dataclasses.field(default_factory=GridSpec)
    prefix: str = DEFAULT_PREFIX
    frame_id: str = ""
    stale_timeout: float = 0.5
    status_every: float = 10.0
    ros2: bool = True  # also publish nav_msgs/msg/OccupancyGrid (CDR) on the bridge key
    ros2_namespace: str = ""


def settings_from(values: Mapping[str, Any]) -> MapperSettings:
    """Resolved option values → settings; raises SettingsError with a one-line reason."""
    # Options left at their default arrive unparsed ("preset", "max", "none"): parse them here.
    v = {
        o.name: o.type(o.default)
        if values[o.name] is o.default and isinstance(o.default, str)
        else values[o.name]
        for o in OPTIONS
    }
    base = PRESETS[str(v["values"])]

    def pick(name: str) -> int:
        own = v[name]
        return int(getattr(base, name) if own is None else own)

    cell_values = CellValues(
        free=pick("free"),
        occupied=pick("occupied"),
        unknown=pick("unknown"),
        probably_free=pick("probably_free"),
    )
    try:
        spec = GridSpec(
            width=int(v["width"]),
            height=int(v["height"]),
            resolution=float(v["resolution"]),
            values=cell_values,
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
        ros2=not v["no_ros2"],
        ros2_namespace=str(v["ros2_namespace"]),
    )
