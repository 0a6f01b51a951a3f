"""The robot's footprint: a box or a polygon in the grid's frame, whose cells are never marked
and inside which a beam's end point means the scanner saw the robot itself (dropped as no data,
as laser_filters' LaserScanBoxFilter and LaserScanPolygonFilter drop such points).

Pure NumPy. A polygon's cells are those whose square overlaps its interior: the cell's centre is
inside, or one of its edges crosses the cell's open square (if the boundary passes through the
open square, interior points are there too). For a box that is the same rule the box has always
had, so both forms mask alike.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from common.messages import Grid
    from mapper_service.grid.spec import GridSpec
    from mapper_service.layers import Mapped, Output

Box = tuple[float, float, float, float]
Polygon = tuple[tuple[float, float], ...]
Footprint = Box | Polygon
F64 = npt.NDArray[np.float64]
Mask = npt.NDArray[np.bool_]

FOOTPRINT_FORMS = "x_min,y_min,x_max,y_max or x1,y1;x2,y2;x3,y3;... (m)"
_MAX_VERTICES = 256
# Every corner within this of the scanner (m): a robot's body, with room for the largest; a
# footprint past it is a typo that would blank the map (1e308 made every cell unknown, and a
# triangle of 1e300 overflowed its area to NaN and was silently ignored).
MAX_FOOTPRINT_M = 50.0


def as_box(fp: Footprint) -> Box | None:
    """The box, if ``fp`` is one (four numbers rather than vertices)."""
    c = [float(v) for v in fp if isinstance(v, (int, float))]
    return (c[0], c[1], c[2], c[3]) if len(c) == 4 == len(fp) else None


def parse_footprint(text: str) -> Footprint | None:
    """``x_min,y_min,x_max,y_max`` (a box), ``x1,y1;x2,y2;...`` (a polygon, at least three
    vertices, in order around it), or empty/``none``; ValueError with a one-line reason."""
    t = text.strip().lower()
    if t in ("", "none"):
        return None
    if ";" not in t:
        parts = t.split(",")
        if len(parts) != 4:
            msg = f"footprint {text!r}: expected {FOOTPRINT_FORMS}"
            raise ValueError(msg)
        x0, y0, x1, y1 = (_number(p, text) for p in parts)
        check_footprint((x0, y0, x1, y1))
        return (x0, y0, x1, y1)
    vertices: list[tuple[float, float]] = []
    for chunk in t.strip(";").split(";"):
        xy = chunk.split(",")
        if len(xy) != 2:
            msg = f"footprint {text!r}: vertex {chunk.strip()!r} is not x,y"
            raise ValueError(msg)
        vertices.append((_number(xy[0], text), _number(xy[1], text)))
    poly = tuple(vertices)
    check_footprint(poly)
    return poly


def _number(s: str, text: str) -> float:
    try:
        v = float(s)
    except ValueError:
        v = math.nan
    if not math.isfinite(v):
        msg = f"footprint {text!r}: {s.strip()!r} is not a finite number of metres"
        raise ValueError(msg)
    return v


def check_footprint(fp: Footprint) -> None:
    """ValueError unless ``fp`` is a box with x_min < x_max, y_min < y_max, or a simple
    polygon (3..256 finite vertices, no edge crossing another, a non-zero area)."""
    if (box := as_box(fp)) is not None:
        x0, y0, x1, y1 = box
        if not all(math.isfinite(c) for c in (x0, y0, x1, y1)) or not (x0 < x1 and y0 < y1):
            msg = f"footprint {fp}: want finite x_min < x_max and y_min < y_max"
            raise ValueError(msg)
        _within(box)
        return
    pts = np.array(fp, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or not 3 <= len(pts) <= _MAX_VERTICES:
        msg = f"footprint polygon: want 3 to {_MAX_VERTICES} vertices x,y"
        raise ValueError(msg)
    if not np.isfinite(pts).all():
        raise ValueError("footprint polygon: every vertex must be finite")
    _within(tuple(float(v) for v in pts.ravel()))
    a, b = pts, np.roll(pts, -1, axis=0)
    n = len(pts)
    for i in range(n):
        for j in range(i + 1, n):
            if j == i + 1 or (i == 0 and j == n - 1):
                continue  # neighbours share a vertex
            if _segments_cross(a[i], b[i], a[j], b[j]):
                msg = (
                    f"footprint polygon: edge {i + 1} crosses edge {j + 1} (give the vertices "
                    "in order around it)"
                )
                raise ValueError(msg)
    area = 0.5 * float(np.sum(a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1]))
    if abs(area) < 1e-12:
        raise ValueError("footprint polygon: its area is zero")


def _within(coordinates: tuple[float, ...]) -> None:
    if (far := max(abs(c) for c in coordinates)) > MAX_FOOTPRINT_M:
        msg = (
            f"footprint: a corner {far:.3g} m from the scanner (at most {MAX_FOOTPRINT_M:g} m: "
            "the robot's own body)"
        )
        raise ValueError(msg)


def _orient(a: F64, b: F64, c: F64) -> float:
    return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))


def _on(a: F64, b: F64, c: F64) -> bool:
    """Whether c (collinear with ab) lies on the segment ab."""
    return bool(
        min(a[0], b[0]) <= c[0] <= max(a[0], b[0]) and min(a[1], b[1]) <= c[1] <= max(a[1], b[1])
    )


def _segments_cross(p: F64, q: F64, r: F64, s: F64) -> bool:
    """Whether segments pq and rs share a point (touching counts)."""
    d1, d2, d3, d4 = _orient(r, s, p), _orient(r, s, q), _orient(p, q, r), _orient(p, q, s)
    if d1 * d2 < 0 and d3 * d4 < 0:
        return True
    return (
        (d1 == 0 and _on(r, s, p))
        or (d2 == 0 and _on(r, s, q))
        or (d3 == 0 and _on(p, q, r))
        or (d4 == 0 and _on(p, q, s))
    )


def vertices(fp: Footprint) -> F64:
    """The footprint's corners, (k, 2) metres, in order around it."""
    if (box := as_box(fp)) is not None:
        x0, y0, x1, y1 = box
        return np.array([(x0, y0), (x1, y0), (x1, y1), (x0, y1)], dtype=np.float64)
    return np.array(fp, dtype=np.float64)


def contains(fp: Footprint, x: F64, y: F64) -> Mask:
    """Which points (x[i], y[i]) are inside: a box's open interior; a polygon's by the
    even-odd crossing rule (a point exactly on an edge may fall either way)."""
    if (box := as_box(fp)) is not None:
        x0, y0, x1, y1 = box
        inside: Mask = (x > x0) & (x < x1) & (y > y0) & (y < y1)
        return inside
    # Every point goes through the rule: no bounding-box shortcut, whose edges rounding can put
    # on the other side of the rule's own answer (as the exact reference, tests/reference_grid.py,
    # judges every point by the rule alone).
    return _crossings(vertices(fp), x, y)


def _crossings(pts: F64, x: F64, y: F64) -> Mask:
    odd = np.zeros(x.shape, dtype=bool)
    for (xi, yi), (xj, yj) in zip(pts, np.roll(pts, -1, axis=0), strict=True):
        if yi == yj:
            continue  # a horizontal edge is never crossed by the rightward ray's rule
        straddle = (yi > y) != (yj > y)
        # (an edge within a hair of horizontal overflows for the points far from it in y,
        # which do not straddle it and whose answer is masked off)
        with np.errstate(over="ignore"):
            x_cross = xi + (y - yi) * (xj - xi) / (yj - yi)
        odd ^= straddle & (x < x_cross)
    return odd


def footprint_mask(spec: GridSpec) -> Mask:
    """Flat mask (index ``col + row * width``) of the cells whose square overlaps the
    footprint's interior."""
    fp = spec.footprint
    w, h = spec.width, spec.height
    if fp is None:
        return np.zeros(w * h, dtype=bool)
    if (box := as_box(fp)) is not None:
        x0, y0, x1, y1 = box
        u_lo, v_lo = spec.to_cells(x0, y0)
        u_hi, v_hi = spec.to_cells(x1, y1)
        cols, rows = np.arange(w), np.arange(h)
        in_u = (cols + 1 > u_lo) & (cols < u_hi)
        in_v = (rows + 1 > v_lo) & (rows < v_hi)
        return (in_v[:, None] & in_u[None, :]).ravel()
    uv = np.array([spec.to_cells(px, py) for px, py in vertices(fp)], dtype=np.float64)
    mask = np.zeros((h, w), dtype=bool)
    lo = np.clip(np.floor(uv.min(axis=0)).astype(int) - 1, 0, [w, h])
    hi = np.clip(np.ceil(uv.max(axis=0)).astype(int) + 1, 0, [w, h])
    cu, cv = np.meshgrid(np.arange(lo[0], hi[0]) + 0.5, np.arange(lo[1], hi[1]) + 0.5)
    mask[lo[1] : hi[1], lo[0] : hi[0]] = _crossings(uv, cu, cv)
    for a, b in zip(uv, np.roll(uv, -1, axis=0), strict=True):
        _mark_edge(mask, a, b)
    return mask.ravel()


def _mark_edge(mask: Mask, a: F64, b: F64) -> None:
    """Mark every cell whose open square the segment ab (cell units) passes through
    (Liang-Barsky against each candidate square, strict at the square's sides)."""
    h, w = mask.shape
    c0, c1 = max(math.floor(min(a[0], b[0])), 0), min(math.floor(max(a[0], b[0])), w - 1)
    r0, r1 = max(math.floor(min(a[1], b[1])), 0), min(math.floor(max(a[1], b[1])), h - 1)
    if c0 > c1 or r0 > r1:
        return
    col, row = np.meshgrid(
        np.arange(c0, c1 + 1, dtype=np.float64), np.arange(r0, r1 + 1, dtype=np.float64)
    )
    lo = np.zeros(col.shape)
    hi = np.ones(col.shape)
    for k, cell in ((0, col), (1, row)):
        d = b[k] - a[k]
        if d == 0:
            inside = (cell < a[k]) & (a[k] < cell + 1)
            lo = np.where(inside, lo, 1.0)
            hi = np.where(inside, hi, 0.0)
            continue
        t1, t2 = (cell - a[k]) / d, (cell + 1 - a[k]) / d
        lo = np.maximum(lo, np.minimum(t1, t2))
        hi = np.minimum(hi, np.maximum(t1, t2))
    # Open slabs, closed segment: a shared point needs lo < hi, or one interior point at an
    # end (lo == hi is a touch at a corner or a side, not a crossing).
    hit = lo < hi
    mask[r0 : r1 + 1, c0 : c1 + 1] |= hit


def drop_inside(
    ranges: npt.NDArray[np.floating],
    angles: npt.NDArray[np.floating],
    spec: GridSpec,
    below: float = math.inf,
) -> npt.NDArray[np.floating]:
    """``ranges`` with NaN (no data) for every echo (a finite reading below ``below``, the
    no-echo limit) that ends inside the footprint: the scanner saw the robot. The same array
    when nothing is dropped."""
    fp = spec.footprint
    if fp is None:
        return ranges
    r = np.asarray(ranges)
    finite = np.isfinite(r) & (r < below)
    if not finite.any():
        return ranges
    phi = spec.beam_angles(np.asarray(angles))
    rf = np.where(finite, r, 0.0).astype(np.float64)
    x = spec.mount.x + rf * np.cos(phi)
    y = spec.mount.y + rf * np.sin(phi)
    inside = contains(fp, x, y) & finite
    if not inside.any():
        return ranges
    out = r.copy()
    out[inside] = np.nan
    return out


class FootprintLayer:
    """``--footprint``: the layer (mapper_service/layers.py) that keeps the robot's own cells
    unknown and drops the readings that end on the robot. The kernel does both, in its one pass
    over the scan (the spec's footprint: :func:`footprint_mask`'s cells are the traversal
    tables' sink, :func:`drop_inside` runs in ``prepare``), which keeps the pinned grids
    exactly as they are and costs no pass of its own: this layer declares it and changes
    nothing itself."""

    name = "footprint"
    feeds: tuple[Output, ...] = ("grid",)

    def __init__(self, footprint: Footprint) -> None:
        self.footprint = footprint

    def update(self, mapped: Mapped) -> None:
        """(Already done by the kernel: ``mapped.spec.footprint`` is this footprint.)"""

    def make(self, grid: Grid) -> None:
        return None

    def status(self) -> dict[str, object]:
        return {}
