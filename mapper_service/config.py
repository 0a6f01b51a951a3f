"""The mapper's settings: every option once (flag, LOCALMAP_* variable, TOML key), and the one
function that turns resolved values into :class:`MapperSettings`. The repeatable ``--scanner``
is an option too (:data:`SCANNERS`: ``LOCALMAP_SCANNERS``, ``[mapper.scanners.NAME]`` tables),
resolved with the others.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from common.cli import LOG_LEVEL, PREFIX
from common.messages import MAX_BEAMS, MAX_CELLS, MAX_SOURCES, PRESETS, CellValues
from common.pose import Pose
from common.ros2.options import RmwZenoh, ros2_options, ros2_output
from common.settings import (
    MAX_ANGLE,
    STATUS_EVERY,
    Option,
    SettingsError,
    angle,
    default_of,
    finite,
    in_range,
    int_in,
    non_negative,
    options_of,
    parse_bool,
    positive,
    setting,
    settings_of,
)
from mapper_service.costmap import MAX_INFLATION_CELLS, Inflation
from mapper_service.filters import ShadowFilter, SpeckleFilter
from mapper_service.footprint import FOOTPRINT_FORMS, parse_footprint
from mapper_service.fusion import ScannerMount, source_spec
from mapper_service.grid import GridSpec
from mapper_service.mailbox import MAX_SCAN_RATE
from mapper_service.memory import MAX_MEMORY_S, MAX_RASTER_BITS, raster_bits
from mapper_service.tf_options import TF_OPTIONS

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


MAPPER_NODE = "localmap_mapper"  # the rmw_zenoh node's default name


def _grid(name: str) -> Any:
    """The grid's own default for ``name`` (GridSpec holds the numbers; options show them)."""
    return default_of(GridSpec, name)


def _mount(name: str) -> Any:
    """The mount's default for ``name`` (the one Pose type holds it)."""
    return default_of(Pose, name)


GRID_OPTIONS = (
    Option("width", _cells, _grid("width"), "grid width in cells (along +x)"),
    Option("height", _cells, _grid("height"), "grid height in cells (along +y)"),
    Option("resolution", positive, _grid("resolution"), "cell size in metres", metavar="M"),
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
    Option("mount_x", finite, _mount("x"), "scanner position in the map frame, x (m)", metavar="M"),
    Option("mount_y", finite, _mount("y"), "scanner position in the map frame, y (m)", metavar="M"),
    Option(
        "mount_yaw",
        angle,
        _mount("yaw"),
        "scanner heading in the map frame (rad, within ±2π)",
        metavar="RAD",
    ),
    Option(
        "upside_down", str, _mount("upside_down"), "scanner mounted upside down (θ → −θ)", flag=True
    ),
    Option(
        "min_range",
        non_negative,
        _grid("min_range"),
        "ignore readings nearer than this (m)",
        metavar="M",
    ),
    Option(
        "max_range",
        _unbounded(positive),
        _grid("max_range"),
        "readings at or beyond this count as no echo (m)",
        metavar="M",
    ),
    Option(
        "angle_min",
        _unbounded(angle),
        _grid("angle_min"),
        "ignore beams below this scanner angle (rad, within ±2π)",
        metavar="RAD",
    ),
    Option(
        "angle_max",
        _unbounded(angle),
        _grid("angle_max"),
        "ignore beams above this scanner angle (rad, within ±2π)",
        metavar="RAD",
    ),
    Option(
        "footprint",
        parse_footprint,
        "none",
        f"robot footprint in the map frame, {FOOTPRINT_FORMS}: never marked, and readings "
        "ending inside it are dropped as no data",
        metavar="BOX|POLYGON",
    ),
)
MOUNT_Z, SCANNER_FRAME_ID = TF_OPTIONS


def _angle(text: str) -> float:
    v = positive(text)
    if not v < 90:
        msg = f"{text} is not an angle below 90 degrees"
        raise ValueError(msg)
    return v


_beams = int_in(1, 1000, "beams")
_beams0 = int_in(0, 1000, "beams")

# For a planner: the scan filters (laser_filters' parameters, docs/mapper.md) and the costmap.
# Each default is the filter's or the inflation's own (default_of): written there only.
_SH, _SP, _IN = ShadowFilter, SpeckleFilter, Inflation
_PLANNER = (  # option, parser, (owner, field), help, metavar
    ("shadow_angle", _angle, (_SH, "angle"), "a shadow: a line this near the beam", "DEG"),
    ("shadow_window", _beams, (_SH, "window"), "neighbours the shadow test sees", "N"),
    ("shadow_neighbors", _beams0, (_SH, "neighbors"), "dropped if farther, each side", "N"),
    ("speckle_range_difference", positive, (_SP, "max_range_difference"), "run's spread (m)", "M"),
    ("speckle_window", _beams, (_SP, "window"), "readings in a run that keeps them", "N"),
    ("speckle_max_range", positive, (_SP, "max_range"), "never drop beyond this (m)", "M"),
    ("inscribed_radius", non_negative, (_IN, "inscribed_radius"), "costmap: 99 within (m)", "M"),
    ("cost_scaling_factor", non_negative, (_IN, "cost_scaling_factor"), "costmap decay rate", "K"),
)
PLANNER_OPTIONS = (
    Option("shadow_filter", str, False, "drop mixed pixels at depth edges (veiling)", flag=True),
    Option("speckle_filter", str, False, "drop isolated returns (speckles)", flag=True),
    Option(
        "inflation_radius",
        non_negative,
        0.0,
        "also publish a costmap (nav2's inflation) out to this distance (m); 0: none",
        metavar="M",
    ),
    *(Option(n, p, default_of(*at), text, metavar=m) for n, p, at, text, m in _PLANNER),
)


@dataclass(frozen=True, slots=True)
class MapperSettings:
    """The mapper's settings; each field with an option is its one declaration (the grid's
    own options build :attr:`spec`, the ROS 2 ones the three ``ros2`` fields)."""

    spec: GridSpec = dataclasses.field(default_factory=GridSpec)
    prefix: str = PREFIX.field()
    frame_id: str = setting("", "frame id of the grids (default: the scan's frame id)")
    stale_timeout: float = setting(
        0.5,
        "publish one all-unknown stale grid after this long without a valid scan (s)",
        parse=positive,
        metavar="S",
    )
    status_every: float = STATUS_EVERY.field()
    max_beams: int = setting(
        DEFAULT_MAX_BEAMS,
        "scans with more beams are rejected (too_many_beams)",
        parse=int_in(1, MAX_BEAMS, "beams"),
        metavar="N",
    )
    max_scan_rate: float = setting(
        MAX_SCAN_RATE,
        "scans a second one scanner may send; beyond it (after a burst of 10) its scans are "
        "throttled: counted (too_fast), not mapped; 0 = no ceiling",
        parse=non_negative,
        metavar="HZ",
    )
    ros2: bool = True  # also publish nav_msgs/msg/OccupancyGrid (CDR) on the bridge key
    ros2_namespace: str = ""
    rmw_zenoh: RmwZenoh | None = None  # also (or only) on rmw_zenoh's key, as a ROS 2 node
    mount_z: float = MOUNT_Z.field()  # for the static transform (mapper_service.tf)
    scanner_frame_id: str = SCANNER_FRAME_ID.field()
    # Several named scanners fused into one grid (--scanner); empty: one unnamed scanner.
    scanners: tuple[ScannerMount, ...] = dataclasses.field(default=())
    # A moving robot (odometry on PREFIX/odom; docs/mapper.md, "On a moving robot").
    no_deskew: bool = setting(
        False, "with fresh odometry, still place every beam at the scan's stamp", flag=True
    )
    memory: float = setting(
        0.0,
        "keep what the scan cannot see (behind, beyond range, masked) for this long, carried "
        "with the odometry; 0 = off (the seed's map, reset every scan)",
        parse=in_range(0, MAX_MEMORY_S, "s"),
        metavar="S",
    )
    # For a planner (PLANNER_OPTIONS): scan filters (None: off), the costmap's inflation
    # (None: no costmap).
    shadow: ShadowFilter | None = None
    speckle: SpeckleFilter | None = None
    inflation: Inflation | None = None

    @property
    def deskew(self) -> bool:
        """With fresh odometry, each beam from its own pose (``--no-deskew``: off)."""
        return not self.no_deskew


# The settings class's own options (prefix first, then its other fields, in order): a new
# field of MapperSettings made with setting() is a new option with no other edit.
_OWN = [o for o in options_of(MapperSettings) if o not in TF_OPTIONS]
OPTIONS = (
    _OWN[0],
    *GRID_OPTIONS,
    *_OWN[1:],
    *ros2_options("local_map", node=MAPPER_NODE),
    *PLANNER_OPTIONS,
    *TF_OPTIONS,
    LOG_LEVEL,
)


def settings_from(
    v: Mapping[str, Any], scanners: Sequence[ScannerMount] | None = None
) -> MapperSettings:
    """Resolved option values (already typed, defaults included) → settings; the named
    scanners are ``v["scanners"]`` unless given. Raises SettingsError with a one-line reason."""
    if scanners is None:
        scanners = v.get("scanners", ())
    base: CellValues = v["values"]

    def pick(name: str) -> int:
        own = v[name]
        return int(getattr(base, name) if own is None else own)

    grid = {o.name: v[o.name] for o in GRID_OPTIONS}
    for n in ("values", "free", "occupied", "unknown", "probably_free"):
        del grid[n]
    mount = {n: grid.pop(f"mount_{n}") for n in ("x", "y", "yaw")}
    try:
        spec = GridSpec(
            values=CellValues(*(pick(n) for n in ("free", "occupied", "unknown", "probably_free"))),
            mount=Pose(**mount, upside_down=bool(grid.pop("upside_down"))),
            **grid,
        )
        for m in scanners:
            source_spec(spec, m)  # on the grid?
        planner = _planner(v, spec.resolution)
    except ValueError as e:
        raise SettingsError(str(e)) from None
    if scanners and spec.mount != Pose():
        msg = (
            "--mount-x/-y/-yaw and --upside-down place the one unnamed scanner: with --scanner, "
            "give each scanner its pose there"
        )
        raise SettingsError(msg)
    _no_twice(scanners)
    if v["memory"] and raster_bits(spec) > MAX_RASTER_BITS:
        msg = f"--memory: a {spec.width} x {spec.height} grid is too large to remember"
        raise SettingsError(msg)
    ros2 = ros2_output(v, node=MAPPER_NODE)
    return settings_of(
        MapperSettings,
        v,
        spec=spec,
        ros2=ros2.bridge,
        ros2_namespace=ros2.namespace,
        rmw_zenoh=ros2.rmw_zenoh,
        scanners=tuple(scanners),
        **planner,
    )


def _planner(v: Mapping[str, Any], resolution: float) -> dict[str, Any]:
    """The filters and the inflation the resolved values ask for (ValueError if unusable)."""
    shadow = speckle = inflation = None
    if v["shadow_filter"]:
        shadow = ShadowFilter(
            angle=float(v["shadow_angle"]),
            window=int(v["shadow_window"]),
            neighbors=int(v["shadow_neighbors"]),
        )
    if v["speckle_filter"]:
        speckle = SpeckleFilter(
            max_range_difference=float(v["speckle_range_difference"]),
            window=int(v["speckle_window"]),
            max_range=float(v["speckle_max_range"]),
        )
    if v["inflation_radius"] > 0:
        inflation = Inflation(
            inflation_radius=float(v["inflation_radius"]),
            inscribed_radius=float(v["inscribed_radius"]),
            cost_scaling_factor=float(v["cost_scaling_factor"]),
        )
        if (cells := math.ceil(inflation.inflation_radius / resolution)) > MAX_INFLATION_CELLS:
            msg = (
                f"inflation radius {inflation.inflation_radius:g} m is {cells} cells at "
                f"{resolution:g} m; at most {MAX_INFLATION_CELLS}"
            )
            raise ValueError(msg)
    return {"shadow": shadow, "speckle": speckle, "inflation": inflation}


# --- several scanners ------------------------------------------------------------------------

SCANNER_FORM = "NAME=X,Y,YAW[,upside-down]"
_TABLE_KEYS = {"x", "y", "yaw", "upside_down", "frame_id"}


def _no_twice(scanners: Sequence[ScannerMount]) -> None:
    """No name twice, and no more scanners than a grid can name (its ``sources``)."""
    if len(scanners) > MAX_SOURCES:
        msg = f"{len(scanners)} scanners: a grid names at most {MAX_SOURCES} (its sources)"
        raise SettingsError(msg)
    names = [m.name for m in scanners]
    if dup := sorted({n for n in names if names.count(n) > 1}):
        msg = f"scanner {dup[0]!r} is given twice"
        raise SettingsError(msg)


def parse_scanner(text: str) -> ScannerMount:
    """``NAME=X,Y,YAW[,upside-down]`` → a mount; ValueError with a one-line reason."""
    name, eq, pose = text.strip().partition("=")
    parts = [p.strip() for p in pose.split(",")]
    if not eq or len(parts) not in (3, 4):
        msg = f"scanner {text!r}: expected {SCANNER_FORM}"
        raise ValueError(msg)
    flip = len(parts) == 4
    if flip and parts[3].lower() not in ("upside-down", "upside_down"):
        msg = f"scanner {text!r}: the fourth part can only be 'upside-down', not {parts[3]!r}"
        raise ValueError(msg)
    try:
        x, y = (finite(p) for p in parts[:2])
        yaw = angle(parts[2])
    except ValueError as e:
        msg = f"scanner {text!r}: {e}"
        raise ValueError(msg) from None
    return ScannerMount(name.strip(), Pose(x, y, yaw, upside_down=flip))


def _from_table(name: str, t: Any, where: str) -> ScannerMount:
    if not isinstance(t, dict):
        msg = f"{where}: scanners.{name} must be a table ([mapper.scanners.{name}])"
        raise ValueError(msg)
    if unknown := sorted(set(t) - _TABLE_KEYS):
        msg = f"{where}: scanners.{name}: unknown key {unknown[0]!r} (use {sorted(_TABLE_KEYS)})"
        raise ValueError(msg)
    pose: dict[str, float] = {}
    for k in ("x", "y", "yaw"):
        v = t.get(k, 0.0)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            msg = f"{where}: scanners.{name}.{k} must be a number, not {v!r}"
            raise ValueError(msg)
        pose[k] = float(v)
    if not -MAX_ANGLE <= pose["yaw"] <= MAX_ANGLE:
        msg = f"{where}: scanners.{name}.yaw {pose['yaw']:g} is not within ±2π rad"
        raise ValueError(msg)
    flip = t.get("upside_down", False)
    flip = flip if isinstance(flip, bool) else parse_bool(str(flip))
    frame = t.get("frame_id", "")
    if not isinstance(frame, str):
        msg = f"{where}: scanners.{name}.frame_id must be a string"
        raise ValueError(msg)
    return ScannerMount(name, Pose(**pose, upside_down=flip), frame_id=frame)


def _scanner_tables(tables: Mapping[str, Any], where: str) -> tuple[ScannerMount, ...]:
    return tuple(_from_table(n, t, where) for n, t in tables.items())


# Declared after the functions it needs; a field of MapperSettings (filled by settings_from).
SCANNERS = Option(
    "scanners",
    parse_scanner,
    (),
    "fuse the scans of scanner NAME (on PREFIX/scan/NAME), mounted at X, Y (m) with "
    "heading YAW (rad) in the grid's frame; repeat for each scanner (';' between scanners in "
    "the environment; settings file: [mapper.scanners.NAME] tables with x, y, yaw, "
    "upside_down, frame_id)",
    flags=("--scanner",),
    metavar=SCANNER_FORM,
    repeat=True,
    sep=";",
    table=_scanner_tables,
)
