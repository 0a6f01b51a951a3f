"""The mapper's settings: every option once (flag, LOCALMAP_* variable, TOML key), declared one
way, as the scanner's are: a ``setting()`` field of a settings dataclass (:class:`MapperSettings`
itself; :class:`GridOptions`, which build its ``spec``; :class:`PlannerOptions`, which build its
filters and inflation), and the one function that turns resolved values into
:class:`MapperSettings`. The repeatable ``--scanner`` is its field ``scanners`` (:data:`SCANNERS`:
``LOCALMAP_SCANNERS``, ``[mapper.scanners.NAME]`` tables), resolved with the others.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from common.cli import LOG_LEVEL, PREFIX
from common.messages import MAX_BEAMS, MAX_CELLS, PRESETS, CellValues
from common.pose import Pose
from common.ros2.options import RmwZenoh, ros2_options, ros2_output
from common.settings import (
    STATUS_EVERY,
    SettingsError,
    angle,
    choice,
    default_of,
    finite,
    in_range,
    int_in,
    non_negative,
    options_of,
    positive,
    setting,
    setting_from,
    settings_of,
)
from mapper_service.costmap import MAX_INFLATION_CELLS, Inflation
from mapper_service.filters import SHADOW_MODES, ShadowFilter, SpeckleFilter
from mapper_service.footprint import FOOTPRINT_FORMS, parse_footprint
from mapper_service.fusion import ScannerMount, source_spec
from mapper_service.grid import GridSpec
from mapper_service.mailbox import MAX_SCAN_RATE
from mapper_service.memory import MAX_MEMORY_S, MAX_RASTER_BITS, raster_bits
from mapper_service.scanner_options import SCANNER_FORM, no_twice, parse_scanner, scanner_tables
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


def _beam_crop(name: str, side: str) -> Any:
    """``--angle-min`` / ``--angle-max``: the one setting twice, for each end of the crop."""
    return setting(
        _grid(name),
        f"ignore beams {side} this scanner angle (rad, within ±2π)",
        parse=_unbounded(angle),
        metavar="RAD",
    )


@dataclass(frozen=True, slots=True)
class GridOptions:
    """The grid's options, declared once as the settings' fields are (they build
    :attr:`MapperSettings.spec`; GridSpec and Pose hold the defaults, shown here)."""

    width: int = setting(_grid("width"), "grid width in cells (along +x)", parse=_cells)
    height: int = setting(_grid("height"), "grid height in cells (along +y)", parse=_cells)
    resolution: float = setting(
        _grid("resolution"), "cell size in metres", parse=positive, metavar="M"
    )
    values: str = setting(  # (a preset name, parsed to CellValues)
        "default",
        "cell value preset: default (free 0, occupied 100, unknown 50, probably free 25) "
        "or ros (unknown -1)",
        parse=_preset,
        metavar="PRESET",
    )
    free: int | None = setting(
        "preset", "value of a free cell (overrides the preset)", parse=_cell_value, metavar="V"
    )
    occupied: int | None = setting(
        "preset", "value of an occupied cell", parse=_cell_value, metavar="V"
    )
    unknown: int | None = setting(
        "preset", "value of an unknown cell", parse=_cell_value, metavar="V"
    )
    probably_free: int | None = setting(
        "preset", "value along no-echo beams", parse=_cell_value, metavar="V"
    )
    no_echo_range: float | None = setting(
        "max",
        "how far no-echo beams mark probably free, in metres; 'max' = the scan's range_max, "
        "0 = not at all",
        parse=_no_echo,
        metavar="M",
    )
    mount_x: float = setting(
        _mount("x"), "scanner position in the map frame, x (m)", parse=finite, metavar="M"
    )
    mount_y: float = setting(
        _mount("y"), "scanner position in the map frame, y (m)", parse=finite, metavar="M"
    )
    mount_yaw: float = setting_from(
        Pose, "yaw", "scanner heading in the map frame (rad, within ±2π)", angle, "RAD"
    )
    upside_down: bool = setting(
        _mount("upside_down"), "scanner mounted upside down (θ → −θ)", flag=True
    )
    min_range: float = setting_from(
        GridSpec, "min_range", "ignore readings nearer than this (m)", non_negative, "M"
    )
    max_range: float = setting_from(
        GridSpec,
        "max_range",
        "readings at or beyond this count as no echo (m)",
        _unbounded(positive),
        "M",
    )
    angle_min: float = _beam_crop("angle_min", "below")
    angle_max: float = _beam_crop("angle_max", "above")
    footprint: str = setting(  # (parsed to a Footprint)
        "none",
        f"robot footprint in the map frame, {FOOTPRINT_FORMS}: never marked, and readings "
        "ending inside it are dropped as no data",
        parse=parse_footprint,
        metavar="BOX|POLYGON",
    )


GRID_OPTIONS = options_of(GridOptions)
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


def _own(owner: Any, name: str, help: str, parse: Callable[[str], Any], metavar: str) -> Any:
    """A setting whose default is ``owner``'s own ``name`` (written there only)."""
    return setting(default_of(owner, name), help, parse=parse, metavar=metavar)


@dataclass(frozen=True, slots=True)
class PlannerOptions:
    """The scan filters' and the costmap's options, declared once as the settings' fields are
    (they build :attr:`MapperSettings.shadow`, ``speckle`` and ``inflation``)."""

    shadow_filter: bool = setting(False, "drop mixed pixels at depth edges (veiling)", flag=True)
    speckle_filter: bool = setting(False, "drop isolated returns (speckles)", flag=True)
    inflation_radius: float = setting(
        0.0,
        "also publish a costmap (nav2's inflation) out to this distance (m); 0: none",
        parse=non_negative,
        metavar="M",
    )
    shadow_mode: str = setting(
        default_of(_SH, "mode"),
        "edges: drop readings between a near and a far surface, keep grazing walls; "
        "laser_filters: its ScanShadowsFilter, reading for reading",
        parse=choice(*SHADOW_MODES),
        metavar="MODE",
    )
    shadow_angle: float = _own(_SH, "angle", "depth jump: a line this near a beam", _angle, "DEG")
    shadow_window: int = _own(_SH, "window", "laser_filters: neighbours it sees", _beams, "N")
    shadow_neighbors: int = _own(_SH, "neighbors", "laser_filters: drop if farther", _beams0, "N")
    speckle_range_difference: float = _own(
        _SP, "max_range_difference", "run's spread (m)", positive, "M"
    )
    speckle_window: int = _own(_SP, "window", "readings in a run that keeps them", _beams, "N")
    speckle_max_range: float = _own(_SP, "max_range", "never drop beyond this (m)", positive, "M")
    inscribed_radius: float = _own(
        _IN, "inscribed_radius", "costmap: 99 within (m)", non_negative, "M"
    )
    cost_scaling_factor: float = _own(
        _IN, "cost_scaling_factor", "costmap decay rate", non_negative, "K"
    )


PLANNER_OPTIONS = options_of(PlannerOptions)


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
    # Several named scanners fused into one grid; empty: one unnamed scanner.
    scanners: tuple[ScannerMount, ...] = setting(
        (),
        "fuse the scans of scanner NAME (on PREFIX/scan/NAME), mounted at X, Y (m) with "
        "heading YAW (rad) in the grid's frame; repeat for each scanner (';' between scanners "
        "in the environment; settings file: [mapper.scanners.NAME] tables with x, y, yaw, "
        "upside_down, frame_id)",
        parse=parse_scanner,
        flags=("--scanner",),
        metavar=SCANNER_FORM,
        repeat=True,
        sep=";",
        table=scanner_tables,
    )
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
    # For a planner (PlannerOptions): scan filters (None: off), the costmap's inflation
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
_OWN = [o for o in options_of(MapperSettings) if o not in TF_OPTIONS and o.name != "scanners"]
# --scanner: the command adds it after the others (mapper_service/__main__.py)
(SCANNERS,) = (o for o in options_of(MapperSettings) if o.name == "scanners")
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
    no_twice(scanners)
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
            mode=str(v["shadow_mode"]),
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
