"""``Memory.apply`` (each implementation: the whole-grid NumPy passes, the compiled kernel with
and without AVX2; a raster addressed modulo its side) against a plain per-cell reference
written here: the remembered free cells (free only:
a no-echo ray's probably-free cells are never kept) in a dict keyed by odometry cell, dropped
when the window leaves them; the obstacles as a list of points, erased only by a cell the scan
sees free or occupied (a probably-free cell shows the obstacle).
Same grids, ages and counts, bit for bit, over random grids, poses, jumps and stamps."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest

from common.grid_age import OBSERVED, UNKNOWN_AGE
from common.pose import Pose
from mapper_service.grid import GridSpec
from mapper_service.memory import AGE_UNIT_S, Memory, raster_bits
from tests.support.memory_kernels import KERNELS, kernel

F64 = npt.NDArray[np.float64]


class Reference:
    """What Memory's docstring says, one cell and one point at a time (small grids only)."""

    def __init__(self, spec: GridSpec, seconds: float) -> None:
        self.spec, self.keep = spec, round(seconds / AGE_UNIT_S)
        self.side = 1 << raster_bits(spec)
        self.free: dict[tuple[int, int], tuple[int, int]] = {}  # odometry cell: (seen, value)
        self.points: list[tuple[float, float, int]] = []  # x, y, seen
        self.corner: tuple[int, int] | None = None
        self.epoch, self.frame = 0, ""

    def forget(self) -> None:
        self.free, self.points, self.corner = {}, [], None

    def units(self, stamp_ns: int) -> int:
        unit = round(AGE_UNIT_S * 1e9)
        if not self.epoch or not 0 <= stamp_ns - self.epoch < (1 << 23) * unit:
            self.forget()
            self.epoch = stamp_ns
        return (stamp_ns - self.epoch) // unit

    def odometry_cell(self, pose: Pose, col: int, row: int) -> tuple[int, int]:
        """The odometry cell a grid cell's centre falls in, in the memory's fixed point."""
        spec, m, one = self.spec, self.side - 1, 65536.0
        assert self.corner is not None
        ox, oy = self.corner
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        gx, gy = col + 0.5 - spec.width / 2, row + 0.5 - spec.height / 2
        fx, fy = pose.x / spec.resolution - ox, pose.y / spec.resolution - oy
        x = math.floor((fx + (ox & m) + c * gx) * one) + math.floor(-s * gy * one)
        y = math.floor((fy + (oy & m) + s * gx) * one) + math.floor(c * gy * one)
        return ox + (x >> 16) - (ox & m), oy + (y >> 16) - (oy & m)

    def cell_of(self, gx: float, gy: float) -> int:
        spec = self.spec
        u = math.floor(spec.width / 2 + gx / spec.resolution)
        v = math.floor(spec.height / 2 + gy / spec.resolution)
        return u + v * spec.width if 0 <= u < spec.width and 0 <= v < spec.height else -1

    def apply(
        self,
        data: npt.NDArray[np.int8],
        pose: Pose,
        stamp_ns: int,
        hits: tuple[F64, F64],
        frame: str,
    ) -> tuple[npt.NDArray[np.int8], npt.NDArray[np.uint16], int]:
        if frame != self.frame:
            self.forget()
            self.frame = frame
        vals, w, now = self.spec.values, self.spec.width, self.units(stamp_ns)
        res = self.spec.resolution
        corner = (
            math.floor(pose.x / res) - self.side // 2,
            math.floor(pose.y / res) - self.side // 2,
        )
        self.corner = corner
        self.free = {
            k: t
            for k, t in self.free.items()
            if all(0 <= k[i] - corner[i] < self.side for i in (0, 1))
        }
        out, age, remembered = data.copy(), np.full(data.size, UNKNOWN_AGE, np.uint16), 0
        keys = [self.odometry_cell(pose, i % w, i // w) for i in range(data.size)]
        for i, key in enumerate(keys):
            if data[i] != vals.unknown:
                age[i] = OBSERVED
            elif key in self.free and self.free[key][0] >= now - self.keep:
                seen, value = self.free[key]
                out[i], age[i], remembered = value, (now - seen) & 0xFFFF, remembered + 1
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        kept, before = [], out.copy()
        for px, py, seen in self.points:
            dx, dy = px - pose.x, py - pose.y
            cell = self.cell_of(c * dx + s * dy, c * dy - s * dx)
            if seen < now - self.keep or (cell >= 0 and data[cell] in (vals.free, vals.occupied)):
                continue  # (too old, or erased: a hit's free ray crossed it, or a hit marked it)
            kept.append((px, py, seen))
            if cell >= 0:  # (counted as the cell was before any point marked it: twice...
                remembered += int(before[cell] != vals.occupied)  # ...for two points in one)
                out[cell], age[cell] = vals.occupied, (now - seen) & 0xFFFF
        for i, key in enumerate(keys):
            if data[i] == vals.free:  # (probably free, a no-echo ray's, is never kept)
                self.free[key] = (now, int(data[i]))
        for hx, hy in zip(*hits, strict=True):
            cell = self.cell_of(hx, hy)
            if cell < 0 or data[cell] == vals.occupied:
                kept.append((pose.x + c * hx - s * hy, pose.y + s * hx + c * hy, now))
        self.points = kept[-200_000:]
        return out, age, remembered


@pytest.mark.parametrize("name", KERNELS)
@pytest.mark.parametrize(("width", "height", "resolution"), [(24, 17, 0.1), (9, 40, 0.05)])
def test_apply_matches_the_reference_over_random_scans(
    width: int, height: int, resolution: float, name: str
) -> None:
    with kernel(name) as compiled:
        check_against_the_reference(width, height, resolution, compiled)


def check_against_the_reference(width: int, height: int, resolution: float, compiled: bool) -> None:
    spec = GridSpec(width=width, height=height, resolution=resolution)
    vals = spec.values
    memory, reference = Memory(spec, 1.0, compiled=compiled), Reference(spec, 1.0)
    assert memory.kernel == ("compiled" if compiled else "numpy")
    rng = np.random.default_rng(width)
    kinds = np.array([vals.free, vals.occupied, vals.unknown, vals.probably_free], np.int8)
    x = y = yaw = 0.0
    stamp = 1_765_000_000 * 10**9
    remembered = 0
    for k in range(160):
        r = rng.random()
        if r < 0.1:
            pass  # standing still: the cached cells
        elif r < 0.15:
            x, y = x + rng.normal() * 40, y + rng.normal() * 40  # a jump: the window moves far
        else:
            x, y = x + rng.normal() * 0.05, y + rng.normal() * 0.05
            yaw += rng.normal() * 0.4
        stamp += int(rng.integers(-3, 30)) * 10**7  # now and then back in time
        data = rng.choice(kinds, size=width * height, p=[0.2, 0.05, 0.6, 0.15])
        n = int(rng.integers(0, 30))
        hits = (
            rng.normal(size=n) * width * resolution / 3,
            rng.normal(size=n) * height * resolution / 3,
        )
        frame = "odom" if k % 70 else "other"
        pose = Pose(x, y, yaw)
        got = memory.apply(data, pose, stamp, hits, frame)
        want_data, want_age, want_count = reference.apply(data, pose, stamp, hits, frame)
        assert np.array_equal(got.data, want_data), k
        assert np.array_equal(got.age, want_age), k
        assert got.remembered == want_count, k
        assert memory.points == len(reference.points), k
        remembered += got.remembered
    assert remembered > 1000  # the memory was used, not just empty
