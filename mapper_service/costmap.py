"""The costmap a planner reads: nav2's inflation layer over our occupancy grid, scaled to
OccupancyGrid values the way nav2's costmap publisher scales it. Pure NumPy.

Costs (nav2_costmap_2d): a cell at Euclidean distance d (metres, cell centre to the nearest
occupied cell centre) costs 254 (LETHAL) at d = 0, 253 (INSCRIBED) for d ≤ the inscribed
radius, else ⌊252 · exp(−K · (d − inscribed))⌋, out to the inflation radius rounded up to whole
cells (nav2's ``cellDistance``), and 0 beyond. Published as nav2's Costmap2DPublisher does:
0 → 0, 253 → 99, 254 → 100, 255 → −1, v in 1..252 → 1 + 97 · (v − 1) // 251.

What each grid cell starts as: occupied is LETHAL; free and probably-free (a no-echo beam:
nav2's obstacle layer clears along those too) are FREE and take the inflation cost; unknown is
NO_INFORMATION (255 → −1) and keeps it unless inflation reaches it with INSCRIBED or more
(nav2's ``inflate_unknown: false``).

The distance transform is exact and bounded by the inflation radius R (in cells): per column,
the distance to the nearest occupied cell of that column (a forward and a backward running
index); per row, the minimum over the 2R + 1 columns around of (column offset)² + that
distance² (a cell farther than R in any axis can not be within R). Squared distances are
integers, so one table maps each to its published value.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from common.messages import COSTMAP_VALUES, CellValues, Grid

if TYPE_CHECKING:
    from mapper_service.grid import GridSpec
    from mapper_service.layers import Mapped, Output

LETHAL, INSCRIBED, NO_INFORMATION = 254, 253, 255
# The largest inflation radius, in cells (10 m at 4 cm): the distance pass costs a few vector
# operations per cell of radius, so a radius of thousands of cells would stall the mapper.
MAX_INFLATION_CELLS = 250

__all__ = [
    "COSTMAP_VALUES",
    "MAX_INFLATION_CELLS",
    "CostmapLayer",
    "Inflater",
    "Inflation",
    "costmap_grid",
    "nav2_cost",
    "published",
]


def published(cost: npt.NDArray[np.integer]) -> npt.NDArray[np.int8]:
    """nav2's Costmap2DPublisher translation table, applied to costs 0..255."""
    c = np.asarray(cost, dtype=np.int64)
    out = np.where(c == 0, 0, 1 + (97 * (c - 1)) // 251)
    out = np.where(c == INSCRIBED, 99, out)
    out = np.where(c == LETHAL, 100, out)
    out = np.where(c == NO_INFORMATION, -1, out)
    return out.astype(np.int8)


def nav2_cost(d: npt.NDArray[np.floating], inscribed: float, k: float) -> npt.NDArray[np.uint8]:
    """nav2's ``computeCost`` for distances ``d`` in metres (no radius cut-off)."""
    d = np.asarray(d, dtype=np.float64)
    with np.errstate(over="ignore"):
        decay = np.floor((INSCRIBED - 1) * np.exp(-k * (d - inscribed)))
    cost = np.where(d == 0, LETHAL, np.where(d <= inscribed, INSCRIBED, decay))
    return cost.astype(np.uint8)


@dataclass(frozen=True, slots=True, kw_only=True)
class Inflation:
    """nav2's inflation parameters: radii in metres, K per metre."""

    inflation_radius: float
    inscribed_radius: float = 0.0
    cost_scaling_factor: float = 10.0  # nav2 InflationLayer's default

    def __post_init__(self) -> None:
        if not (math.isfinite(self.inflation_radius) and self.inflation_radius > 0):
            msg = f"inflation radius {self.inflation_radius!r}: want a distance > 0 m"
            raise ValueError(msg)
        if not (math.isfinite(self.inscribed_radius) and self.inscribed_radius >= 0):
            msg = f"inscribed radius {self.inscribed_radius!r}: want a distance ≥ 0 m"
            raise ValueError(msg)
        if not (math.isfinite(self.cost_scaling_factor) and self.cost_scaling_factor >= 0):
            msg = f"cost scaling factor {self.cost_scaling_factor!r}: want a number ≥ 0"
            raise ValueError(msg)


class Inflater:
    """Costmaps of grids of one size and resolution: the tables are built once."""

    def __init__(self, params: Inflation, width: int, height: int, resolution: float) -> None:
        self.params = params
        self.width, self.height, self.resolution = width, height, resolution
        # nav2: cell_inflation_radius_ = cellDistance(inflation_radius) = ceil(r / resolution)
        self.radius = max(1, math.ceil(params.inflation_radius / resolution - 1e-9))
        r = self.radius
        self._far = (r + 1) ** 2  # "beyond": more than any distance kept
        d2 = np.arange(self._far + 1)
        cost = nav2_cost(
            np.sqrt(d2) * resolution, params.inscribed_radius, params.cost_scaling_factor
        )
        cost[d2 > r * r] = 0
        self.cost = cost  # by squared distance in cells
        value = published(cost)
        self._known = value  # a free cell's published value, by squared distance
        self._unknown = np.where(cost >= INSCRIBED, value, np.int8(-1)).astype(np.int8)
        self._lut = np.concatenate([self._known, self._unknown])
        # int16 while every value (squared distances, the unknown offset) fits
        self._dtype: type[np.signedinteger[Any]] = (
            np.int16 if 2 * self._far + 2 < 2**15 else np.int32
        )
        # "no obstacle in this column": more than any distance, and room to add R to it
        self._big = self._dtype(min(np.iinfo(self._dtype).max - r - 2, 2 * (height + r + 1)))
        self._a: npt.NDArray[np.signedinteger[Any]] | None = None  # buffers, kept
        self._b: npt.NDArray[np.signedinteger[Any]] | None = None
        self._m: npt.NDArray[np.signedinteger[Any]] | None = None

    def squared_distance(
        self, occupied: npt.NDArray[np.bool_]
    ) -> npt.NDArray[np.signedinteger[Any]]:
        """(height, width + R): squared distance in cells to the nearest occupied cell centre,
        exact up to the radius R, ``(R + 1)²`` beyond it. The last R columns of each row are
        padding: a shift along the flat array by up to R never wraps into another row. The
        result is a buffer the next call reuses."""
        h, w = occupied.shape
        r, far = self.radius, self._far
        wide = w + r
        # (one row of padding above and below: every real cell has R cells either side)
        size = (h + 2) * wide
        if self._a is None or self._a.size < size:
            self._a = np.empty(size, dtype=self._dtype)
            self._b = np.empty_like(self._a)
            self._m = np.empty_like(self._a)
        assert self._b is not None and self._m is not None
        a = self._a[:size].reshape(h + 2, wide)
        best, m = self._b[:size].reshape(h + 2, wide), self._m
        a.fill(self._big)
        np.copyto(a[1 : h + 1, :w], 0, where=occupied)
        flat = a.reshape(-1)
        # per column, the distance to the nearest occupied row: shifts of 1, 2, 4, ... rows
        # (each distance is a sum of distinct powers of two, so after the shift by 2^m every
        # cell within 2^(m+1) - 1 rows holds its exact distance)
        t = 1
        while t <= r:
            s = t * wide
            if s < flat.size:
                np.add(flat[:-s], t, out=m[: flat.size - s])
                np.minimum(flat[s:], m[: flat.size - s], out=flat[s:])
                np.add(flat[s:], t, out=m[: flat.size - s])
                np.minimum(flat[:-s], m[: flat.size - s], out=flat[:-s])
            t *= 2
        np.minimum(flat, r + 1, out=flat)
        # rows with an obstacle within R (the others stay far in the row pass)
        near = np.flatnonzero((a <= r).any(axis=1))
        np.multiply(flat, flat, out=flat)  # squared: at most (R + 1)², "far"
        g2 = flat
        np.copyto(best, a)
        # per row, the minimum over the columns within R of (offset)² + that distance², over
        # the band of near rows and one row either side (whose padding columns give the rows
        # at the band's ends their neighbours)
        if near.size:
            lo, hi = max(int(near[0]) - 1, 0) * wide, min(int(near[-1]) + 2, h + 2) * wide
            g, band = g2[lo:hi], best.reshape(-1)[lo:hi]
            n = g.size
            for s in range(1, min(r, n // 2 - 1) + 1):
                k = n - 2 * s
                np.minimum(g[:k], g[2 * s :], out=m[:k])
                m[:k] += s * s
                np.minimum(band[s : n - s], m[:k], out=band[s : n - s])
        np.minimum(best, far, out=best)
        return best[1 : h + 1]

    def costmap(self, data: npt.NDArray[np.int8], values: CellValues) -> npt.NDArray[np.int8]:
        """The published costmap (int8, nav2's 0..100 and −1) of a grid's cells. The distances
        are worked out over the obstacles' bounding box and R cells around: beyond it every
        cell is far."""
        grid = np.asarray(data).reshape(self.height, self.width)
        occupied = grid == values.occupied
        d2 = np.full(grid.shape, self._far, dtype=self._dtype)
        rows, cols = np.flatnonzero(occupied.any(axis=1)), np.flatnonzero(occupied.any(axis=0))
        if rows.size:
            r = self.radius
            box = (
                slice(max(int(rows[0]) - r, 0), int(rows[-1]) + r + 1),
                slice(max(int(cols[0]) - r, 0), int(cols[-1]) + r + 1),
            )
            near = occupied[box]
            d2[box] = self.squared_distance(near)[:, : near.shape[1]]
        if values.unknown not in (values.free, values.probably_free):
            np.add(d2, self._dtype(self._far + 1), out=d2, where=grid == values.unknown)
        out: npt.NDArray[np.int8] = self._lut.take(d2).reshape(-1)
        return out


def costmap_grid(grid: Grid, inflater: Inflater) -> Grid:
    """The costmap of ``grid`` as a Grid v1: its seq, stamp, scan_seq, frame, geometry, stale
    flag and sources; nav2's published values."""
    data = inflater.costmap(grid.data, grid.values)
    return dataclasses.replace(grid, data=data, values=COSTMAP_VALUES)


class CostmapLayer:
    """``--inflation-radius``: the layer (mapper_service/layers.py) that feeds the costmap, made
    by :meth:`make` from a published grid, once per grid, only when an output with a listener
    asks; ``stopwatch`` (the core's) times it for the status."""

    name = "costmap"
    feeds: tuple[Output, ...] = ("costmap",)

    def __init__(self, inflation: Inflation, spec: GridSpec, stopwatch: Callable[[], int]) -> None:
        self.inflater = Inflater(inflation, spec.width, spec.height, spec.resolution)
        self._stopwatch = stopwatch
        self._lock = threading.Lock()
        self.made = 0  # costmaps computed
        self._ns: collections.deque[int] = collections.deque(maxlen=1000)

    def update(self, mapped: Mapped) -> None:
        """(Nothing before the grid goes out: the costmap is made from it afterwards.)"""

    def make(self, grid: Grid) -> Grid:
        t0 = self._stopwatch()
        out = costmap_grid(grid, self.inflater)
        with self._lock:
            self.made += 1
            self._ns.append(self._stopwatch() - t0)
        return out

    def status(self) -> dict[str, Any]:
        """Its MapperStatus fields: the costmaps made and the median time to make one."""
        with self._lock:
            made, ns = self.made, sorted(self._ns)
        p50 = round(ns[len(ns) // 2] / 1e6, 3) if ns else None
        return {"costmaps_made": made, "costmap_ms_p50": p50}
