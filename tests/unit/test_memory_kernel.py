"""The memory's compiled kernel (mapper_service/_memory_kernel.c) against its NumPy path: the same
grids, ages, counts, raster and points, bit for bit, scan after scan; with AVX2 and without.
Its skipping (a tile of the grid whose raster blocks hold nothing fresh is not read) is sound
only if each block bounds the times written in it: checked too. Bad buffers are refused with an
error, never read or written out of bounds."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.pose import Pose
from mapper_service import memory as memory_module
from mapper_service.deskew import BeamMotion
from mapper_service.grid import GridSpec, build_grid
from mapper_service.grid.scan import prepare
from mapper_service.layers import MemoryLayer
from mapper_service.memory import Memory, Remembered
from mapper_service.motion import end_points
from tests.support.memory_kernels import KERNELS, kernel
from tests.support.moving_world import drive, room, scan_at, spin

F64 = npt.NDArray[np.float64]
STAMP = 1_765_000_000 * 10**9
COMPILED = KERNELS[1:]


def same(a: Remembered, b: Remembered, ma: Memory, mb: Memory, step: int) -> None:
    assert np.array_equal(a.data, b.data), step
    assert np.array_equal(a.age, b.age), step
    assert a.remembered == b.remembered, step
    assert np.array_equal(ma._cells, mb._cells), step  # what each remembers: free...
    for p, q in zip((ma._px, ma._py, ma._pt), (mb._px, mb._py, mb._pt), strict=True):
        assert np.array_equal(p, q), step  # ...and the obstacles' points, in the same order


def blocks_bound_the_raster(mem: Memory) -> None:
    """Every block of the kernel's holds a time at or after every time written in it."""
    side, b = mem.side, 1 << 4
    newest = mem._cells.reshape(side // b, b, side // b, b).max(axis=(1, 3)).ravel()
    assert np.all(mem._blocks >= newest)


def test_the_compiled_kernel_is_built_here_and_runs_by_default() -> None:
    assert memory_module.COMPILED, "no C compiler when the package was built (docs/mapper.md)"
    assert Memory(GridSpec(), 1.0).kernel == "compiled"
    assert Memory(GridSpec(), 1.0, compiled=False).kernel == "numpy"
    layer = MemoryLayer(GridSpec(), 1.0)
    assert layer.status()["memory_kernel"] == "compiled"


@pytest.mark.parametrize("name", COMPILED)
def test_a_robot_in_a_room_is_remembered_alike(name: str) -> None:
    """The default grid on a robot that drives, then spins, through the moving stand-in's room:
    the window moves, the raster wraps, the points pile up and are erased, a scan now and then
    held at the last pose (learning nothing)."""
    world, spec = room(), GridSpec()
    vals = spec.values
    numpy_path = Memory(spec, 1.0, compiled=False)
    with kernel(name) as compiled:
        other = Memory(spec, 1.0, compiled=compiled)
        filled = 0
        for k in range(90):
            t = 0.1 * k
            path = drive() if k < 60 else spin(2.0)
            scan = scan_at(world, path, t)
            ready = prepare(scan, spec)
            data = build_grid(scan.ranges, scan.angles, scan.range_min, scan.range_max, spec)
            x, y, yaw = path(t)
            still = BeamMotion(
                np.zeros(scan.ranges.size), np.zeros(scan.ranges.size), np.zeros(scan.ranges.size)
            )
            hits = end_points(ready, spec, still)
            learn = k % 11 != 5
            args = (data, Pose(x, y, yaw), scan.stamp_ns, hits)
            a = numpy_path.apply(*args, learn=learn)
            b = other.apply(*args, learn=learn)
            same(a, b, numpy_path, other, k)
            blocks_bound_the_raster(other)
            filled += b.remembered
        assert filled > 100_000  # (the memory filled cells: this compared something)
        assert int(np.count_nonzero(b.data == vals.occupied)) > int(
            np.count_nonzero(data == vals.occupied)
        )


VALUES = GridSpec().values
KINDS = np.array(
    [VALUES.free, VALUES.occupied, VALUES.unknown, VALUES.probably_free], dtype=np.int8
)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    width=st.integers(1, 70),
    height=st.integers(1, 70),
    resolution=st.sampled_from([0.04, 0.05, 0.1]),
    seconds=st.sampled_from([0.05, 0.3, 2.0]),
    name=st.sampled_from(COMPILED),
)
def test_random_scans_are_remembered_alike(
    *, seed: int, width: int, height: int, resolution: float, seconds: float, name: str
) -> None:
    """Any grid size (rows not a multiple of the kernel's 8 or 16 cells), blobs of every value,
    poses that creep, turn, stand still or jump beyond the raster, stamps that go back, a frame
    that changes, hits inside and outside the grid."""
    spec = GridSpec(width=width, height=height, resolution=resolution)
    rng = np.random.default_rng(seed)
    with kernel(name) as compiled:
        numpy_path = Memory(spec, seconds, compiled=False)
        other = Memory(spec, seconds, compiled=compiled)
        x = y = yaw = 0.0
        stamp = STAMP
        for k in range(25):
            r = rng.random()
            if r < 0.15:
                pass  # standing still
            elif r < 0.2:
                x, y = x + rng.normal() * 50, y + rng.normal() * 50  # beyond the raster
            else:
                x, y = x + rng.normal() * 0.1, y + rng.normal() * 0.1
                yaw = float(rng.uniform(-math.pi, math.pi)) if r < 0.3 else yaw + rng.normal()
            stamp += int(rng.integers(-3, 15)) * 10**7
            # blobs: a coarse random grid of values, scaled up, so that runs of one value span
            # the kernel's words and tiles as a scan's do
            coarse = rng.choice(
                KINDS, size=(height // 4 + 1, width // 4 + 1), p=[0.3, 0.05, 0.5, 0.15]
            )
            data = np.repeat(np.repeat(coarse, 4, axis=0), 4, axis=1)[:height, :width].ravel()
            data = np.ascontiguousarray(data)
            n = int(rng.integers(0, 40))
            hits: tuple[F64, F64] = (
                rng.normal(size=n) * width * resolution / 2,
                rng.normal(size=n) * height * resolution / 2,
            )
            frame = "odom" if k != 17 else "map"
            learn = bool(rng.random() < 0.85)
            args = (data, Pose(x, y, yaw), stamp, hits, frame)
            same(
                numpy_path.apply(*args, learn=learn),
                other.apply(*args, learn=learn),
                numpy_path,
                other,
                k,
            )
            blocks_bound_the_raster(other)


def test_bad_buffers_are_refused_not_read() -> None:
    """The kernel checks every buffer's size and type against the grid and raster it is told
    of, so a wrong call is an error, never a read or write out of bounds."""
    if not memory_module.COMPILED:
        pytest.fail("the memory's compiled kernel is not built here")
    from mapper_service import _memory_kernel as k

    w, h, bits = 8, 6, 4
    cells = np.zeros(1 << (2 * bits), np.int32)
    blocks = np.zeros(1, np.int32)
    data = np.full(w * h, VALUES.unknown, np.int8)
    out, age = np.empty_like(data), np.empty(w * h, np.uint16)
    xc, yc, xr, yr = (np.zeros(n, np.int32) for n in (w, w, h, h))

    def recall(**change: object) -> int:
        a: dict[str, object] = dict(
            cells=cells, blocks=blocks, bits=bits, data=data, out=out, age=age, w=w, h=h,
            xc=xc, yc=yc, xr=xr, yr=yr,
        )  # fmt: skip
        a.update(change)
        v = list(a.values())
        loose: Any = k  # (called with what the stub would refuse)
        return int(
            loose.recall(
                tuple(v[:3]), tuple(v[3:8]), tuple(v[8:]), 10, 5, (VALUES.unknown, VALUES.free),
                True,
            )
        )  # fmt: skip

    assert recall() == 0  # (as given: nothing remembered yet)
    with pytest.raises(ValueError, match="cells"):
        recall(cells=np.zeros(100, np.int32))
    with pytest.raises(ValueError, match="blocks"):
        recall(blocks=np.zeros(4, np.int32))
    with pytest.raises(ValueError, match="data"):
        recall(data=data[:-1])
    with pytest.raises(ValueError, match="age"):
        recall(age=np.empty(w * h, np.int32))  # (4-byte items, not 2)
    with pytest.raises(ValueError, match="xc"):
        recall(xc=np.zeros(w, np.int64))
    with pytest.raises(ValueError, match="bits"):
        recall(bits=20)
    with pytest.raises(ValueError, match="grid"):
        recall(w=0)
    with pytest.raises(ValueError, match="grid"):
        recall(h=9000)
    with pytest.raises((BufferError, ValueError), match="contiguous"):
        recall(out=np.empty(w * 2 * h, np.int8)[::2])
    read_only = out.copy()
    read_only.flags.writeable = False
    with pytest.raises((BufferError, ValueError), match=r"read-only|writable"):
        recall(out=read_only)
    loose: Any = k
    with pytest.raises(TypeError):
        loose.recall(
            (cells, blocks), (data, out, age, w, h), (xc, yc, xr, yr), 10, 5, (50, 0), True
        )
    f64, i64 = np.zeros(3), np.zeros(3, np.int64)
    with pytest.raises(ValueError, match="npx"):
        k.points(
            (f64, f64, i64), (np.zeros(2), np.zeros(2)), (data, out, age, w, h),
            (np.zeros(4), np.zeros(4), np.zeros(5, np.int64)), (0.0, 0.0, 1.0, 0.0), 0.1, 10,
            5, (VALUES.free, VALUES.occupied),
        )  # fmt: skip
    with pytest.raises(ValueError, match="grid"):
        k.axes((np.zeros(0, np.int32), np.zeros(0, np.int32), xr, yr), 0.0, 0.0, 1.0, 0.0)


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.9, math.pi / 2])
def test_the_kernel_places_cells_where_numpy_does(yaw: float) -> None:
    """Where each grid cell's centre falls in the raster: the kernel's axes and NumPy's."""
    if not memory_module.COMPILED:
        pytest.fail("the memory's compiled kernel is not built here")
    from mapper_service import _memory_kernel as k

    spec = GridSpec(width=301, height=123, resolution=0.05)
    mem = Memory(spec, 1.0)
    pose = Pose(12.345, -6.78, yaw)
    corner = mem._window(pose)
    want = mem._axes(pose, corner)
    got = tuple(np.empty_like(a) for a in want)
    m = mem.side - 1
    fx = pose.x / spec.resolution - corner[0] + (corner[0] & m)
    fy = pose.y / spec.resolution - corner[1] + (corner[1] & m)
    k.axes((got[0], got[1], got[2], got[3]), fx, fy, math.cos(yaw), math.sin(yaw))
    for a, b in zip(got, want, strict=True):
        assert np.array_equal(a, b)
