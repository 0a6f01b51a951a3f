"""A slow, obviously correct grid builder: the test oracle for :mod:`mapper_service.grid`
(kept with the tests: nothing ships or maps with it).

No traversal at all: for every beam and every cell it can reach it asks, in exact rational
arithmetic, over which stretch [lo, hi) of the beam the cell is the one the beam is in (a point
on a boundary belongs to the cell the beam is heading into), and applies the rules to that
stretch. "Can reach": the cells of the beam's bounding box, one cell wider each way; any other
cell's stretch starts beyond the beam's end, where no rule marks anything. The ray
is the one the kernel uses: scanner position and direction in cell units as floats, taken
exactly (``Fraction``), so the only difference left is the kernel's rounding of crossing
distances. Pure Python; use it on small grids with few beams.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from fractions import Fraction

import numpy as np
import numpy.typing as npt

from mapper_service.grid import GridSpec, effective_limits
from tests.support.uncovered import uncovered_call

_INF = math.inf


def _axis(u0: Fraction, d: Fraction, i: int) -> tuple[Fraction | float, Fraction | float]:
    """The stretch of t over which the ray's coordinate is in [i, i+1), heading side."""
    if d > 0:
        return (i - u0) / d, (i + 1 - u0) / d
    if d < 0:
        return (i + 1 - u0) / d, (i - u0) / d
    return (-_INF, _INF) if i <= u0 < i + 1 else (_INF, -_INF)


def cell_stretch(
    origin: tuple[Fraction, Fraction], direction: tuple[Fraction, Fraction], col: int, row: int
) -> tuple[Fraction | float, Fraction | float] | None:
    """[lo, hi) of t ≥ 0 over which the ray is in cell (col, row), or None if it never is."""
    ulo, uhi = _axis(origin[0], direction[0], col)
    vlo, vhi = _axis(origin[1], direction[1], row)
    lo = max(ulo, vlo, Fraction(0))
    hi = min(uhi, vhi)
    return (lo, hi) if lo < hi else None


def _reachable(
    start: tuple[float, float], step: tuple[float, float], length: float, size: tuple[int, int]
) -> tuple[range, range]:
    """The columns and rows of the bounding box of the ray's t ∈ [0, length], one cell wider
    each way (float rounding is far below a cell): the rules mark only cells whose stretch
    starts at or before the beam's end, and that start lies on the segment."""
    (u0, v0), (du, dv), (w, h) = start, step, size
    if not math.isfinite(length):
        return range(w), range(h)
    u1, v1 = u0 + du * length, v0 + dv * length
    c0, c1 = math.floor(min(u0, u1)) - 1, math.floor(max(u0, u1)) + 1
    r0, r1 = math.floor(min(v0, v1)) - 1, math.floor(max(v0, v1)) + 1
    return range(max(c0, 0), min(c1, w - 1) + 1), range(max(r0, 0), min(r1, h - 1) + 1)


def _inside(spec: GridSpec, phi: float, r: float) -> bool:
    """Whether the reading's end point is inside the footprint: a box's open interior, a
    polygon's by counting edge crossings of a ray towards +x."""
    fp = spec.footprint
    assert fp is not None
    x, y = spec.mount.x + r * math.cos(phi), spec.mount.y + r * math.sin(phi)
    if len(fp) == 4 and not isinstance(fp[0], tuple):
        x0, y0, x1, y1 = (float(c) for c in fp if not isinstance(c, tuple))
        return x0 < x < x1 and y0 < y < y1
    pts = [(float(p[0]), float(p[1])) for p in fp if isinstance(p, tuple)]
    odd = False
    for (xi, yi), (xj, yj) in zip(pts, pts[1:] + pts[:1], strict=True):
        if (yi > y) != (yj > y) and x < xi + (y - yi) * (xj - xi) / (yj - yi):
            odd = not odd
    return odd


@uncovered_call  # the oracle is not measured, and it is 3x slower under the tracer
def reference_grid(
    ranges: Sequence[float] | npt.NDArray[np.floating],
    angles: Sequence[float] | npt.NDArray[np.floating],
    range_min: float,
    range_max: float,
    spec: GridSpec,
) -> npt.NDArray[np.int8]:
    rmin, rmax, reach = effective_limits(range_min, range_max, spec)
    u0f, v0f = spec.scanner_cell
    u0, v0 = Fraction(u0f), Fraction(v0f)
    blocked = spec.footprint_mask()
    w, h = spec.width, spec.height
    # 0 unknown < 1 probably free < 2 free < 3 occupied
    rank = [0] * (w * h)
    sign = spec.mount.sign
    for theta_raw, r_raw in zip(angles, ranges, strict=True):
        theta, r = float(theta_raw), float(r_raw)
        if not spec.angle_min <= theta <= spec.angle_max:
            continue
        if math.isnan(r) or r < rmin:
            continue  # invalid or below range_min: no information
        no_echo = r >= rmax
        if no_echo and not reach > 0:
            continue
        phi = spec.mount.yaw + sign * theta
        if not no_echo and spec.footprint is not None and _inside(spec, phi, r):
            continue  # the robot seen: no data
        du = Fraction(math.cos(phi) / spec.resolution)
        dv = Fraction(math.sin(phi) / spec.resolution)
        rr = Fraction(r) if not no_echo else None
        length = reach if no_echo else r
        cols, rows = _reachable((u0f, v0f), (float(du), float(dv)), length, (w, h))
        for row in rows:
            for col in cols:
                s = cell_stretch((u0, v0), (du, dv), col, row)
                if s is None:
                    continue
                lo, hi = s
                i = col + row * w
                if rr is None:
                    if lo < reach:
                        rank[i] = max(rank[i], 1)
                elif hi <= rr:
                    rank[i] = max(rank[i], 2)
                elif lo <= rr:
                    rank[i] = 3
    v = spec.values
    lut = [v.unknown, v.probably_free, v.free, v.occupied]
    out = [v.unknown if blocked[i] else lut[k] for i, k in enumerate(rank)]
    return np.array(out, dtype=np.int8)
