"""What the viewer sends to the browser: the binary WebSocket frames (sans-I/O).

Frames are little-endian binary, never JSON number arrays:

- grid frame: ``b"LMG1"``, :data:`GRID_HEAD`, the 256-byte palette
  (:func:`localmap.render.palette`, so the page colours a cell as a snapshot does), then
  ``width · height`` int8 cells, row-major exactly as in :class:`~common.messages.Grid`
  (index = col + row·width, col along +x, row along +y).
- costmap frame: ``b"LMC1"``, the same head, the 1024-byte RGBA palette of RViz's costmap
  scheme (:func:`localmap.render.costmap_palette`), then the cells: the mapper's costmap
  (``<prefix>/costmap``), which the page can draw over the grid.
- scan frame: ``b"LMS1"``, :data:`SCAN_HEAD` (with the scanner pose used and the length of
  its name), then ``n`` float32 x followed by ``n`` float32 y: the echoes in the map frame, in
  metres; then the scanner's name in ASCII (none for the unnamed scanner, whose frames are
  unchanged), last so that the floats stay 4-byte aligned.
- scan frame with intensities: ``b"LMSI"``, the same head, x and y, then ``n`` float32
  intensities (each point's, as the device reported it), then the name: only for a scan that
  has intensities (``--intensity``), so the page can colour the echoes by them.

- age frame (the mapper's ``--memory``): ``b"LMA1"``, :data:`AGE_HEAD` (the grid's seq, width,
  height), then ``width · height`` bytes, 1 where the grid of that seq shows a remembered cell
  (not seen by its own scan), else 0: the page draws those cells tinted.

The figures and banners travel as small JSON text frames (``{"type": "info", ...}``), made by
:func:`info_text` so that no status a service sends can make one that is not JSON.
"""

from __future__ import annotations

import dataclasses
import json
import math
import struct
from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from common.grid_age import GridAge
from common.keys import scanner_name
from common.messages import Grid, Scan
from common.pose import Pose
from localmap.render import costmap_palette, palette

GRID_MAGIC = b"LMG1"
COSTMAP_MAGIC = b"LMC1"
SCAN_MAGIC = b"LMS1"
INTENSITY_SCAN_MAGIC = b"LMSI"
AGE_MAGIC = b"LMA1"
AGE_HEAD = struct.Struct("<4sqII")  # magic, the grid's seq, width, height
# magic, then GRID_SCALARS (width, height, seq, stamp_ns, scan_seq, resolution), origin x, y and
# yaw, the cell values (free, occupied, unknown, probably free), stale, 3 bytes padding.
GRID_HEAD = struct.Struct("<4sIIqqqdddd4bB3x")
# The fields a grid frame carries as they are, in header order: the same names on Grid and on
# GridFrame, so encoding and decoding read them by this one list.
GRID_SCALARS = ("width", "height", "seq", "stamp_ns", "scan_seq", "resolution")
# magic, seq, stamp_ns, point count, name length (0: the unnamed scanner), scanner x, y, yaw
# (map frame).
SCAN_HEAD = struct.Struct("<4sqqIIddd")


def encode_grid_frame(grid: Grid, *, costmap: bool = False) -> bytes:
    """A grid frame; ``costmap``: a costmap frame (RViz's costmap colours, RGBA)."""
    v = grid.values
    x, y, _ = grid.position
    head = GRID_HEAD.pack(
        COSTMAP_MAGIC if costmap else GRID_MAGIC,
        *(getattr(grid, name) for name in GRID_SCALARS),
        x,
        y,
        grid.yaw,
        *dataclasses.astuple(v),
        1 if grid.stale else 0,
    )
    cells = np.ascontiguousarray(grid.data, np.int8)
    lut = costmap_palette() if costmap else palette(v)
    return b"".join((head, lut.tobytes(), cells.tobytes()))


def _echoes(scan: Scan) -> npt.NDArray[np.bool_]:
    """Which beams are echoes: finite ranges within the device's limits."""
    r = np.asarray(scan.ranges, np.float64)
    return np.isfinite(r) & (r >= scan.range_min) & (r <= scan.range_max)


def scan_points(scan: Scan, mount: Pose) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """Echo positions in the map frame (metres): finite ranges within the device's limits."""
    ok = _echoes(scan)
    r = np.asarray(scan.ranges, np.float64)[ok]
    a = mount.angles(np.asarray(scan.angles, np.float64)[ok])
    x = (mount.x + r * np.cos(a)).astype(np.float32)
    y = (mount.y + r * np.sin(a)).astype(np.float32)
    return x, y


def encode_scan_frame(scan: Scan, mount: Pose, name: str = "") -> bytes:
    """``name``: the scanner's (common.keys.scanner_name: ASCII), ``""`` for the unnamed one.
    A scan with intensities makes an ``LMSI`` frame, with each echo's intensity."""
    x, y = scan_points(scan, mount)
    label = scanner_name(name).encode("ascii") if name else b""
    has = scan.intensities.size == scan.ranges.size > 0
    magic = INTENSITY_SCAN_MAGIC if has else SCAN_MAGIC
    head = SCAN_HEAD.pack(
        magic, scan.seq, scan.stamp_ns, x.size, len(label), mount.x, mount.y, mount.yaw
    )
    strength = scan.intensities[_echoes(scan)].astype("<f4").tobytes() if has else b""
    return b"".join((head, x.astype("<f4").tobytes(), y.astype("<f4").tobytes(), strength, label))


def encode_age_frame(age: GridAge) -> bytes:
    """Which cells of grid ``age.seq`` are remembered, one byte each (1 or 0)."""
    mask = age.remembered().astype(np.uint8)
    return AGE_HEAD.pack(AGE_MAGIC, age.seq, age.width, age.height) + mask.tobytes()


def _plain(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def info_text(info: Mapping[str, Any]) -> str:
    """An info frame: JSON with NaN and infinities as null and every key a string (strict JSON,
    which the page's ``JSON.parse`` needs), anything else not JSON as its text."""
    return json.dumps(_plain(info), allow_nan=False, default=str)
