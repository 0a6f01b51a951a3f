"""Memory for what the scan cannot see (``--memory SECONDS``): cells behind the scanner, beyond
its range or masked keep their last measured value, carried with the robot's motion, until they
are SECONDS old. Pure NumPy; the caller gives each grid's odometry pose.

It keeps the evidence it has, by its strength (docs/mapper.md, "Memory"):

- an **obstacle** seen (a hit) is strong: it is kept, and only a scan that measures its cell
  (free: crossed by a beam that ended on a hit further on; occupied: a hit there, which
  becomes the cell's point in its turn) erases it;
- a **free** cell (crossed by a beam that ended on a hit) is kept;
- a **probably-free** cell (crossed only by no-echo beams: an assumption, not a measurement;
  a code 6 on a dark or grazing wall is one, and its ray runs on through the wall) is **never
  remembered**. The scan that makes it shows it while it is in view, so no more of it is ever
  shown than a single scan shows, and it erases nothing: a remembered obstacle in a cell the
  scan says only "probably free" is shown (occupied over probably-free, as within one scan),
  and a remembered free cell stays free.

Cells the current scan observes follow the seed's rule otherwise: memory fills the cells the
scan left unknown, and the probably-free ones holding a remembered obstacle. What is remembered
lives in the odometry frame, never in a grid frame, so nothing is resampled from a resampled
copy and no blur accumulates:

- **obstacles** as points: the exact end point of every hit (odometry frame, metres, with the
  time it was seen). Each grid re-projects them; a point falls in the cell that holds it, so a
  pillar stays within a cell of its true place however the robot turns. A point whose cell a
  later scan sees free or occupied is dropped (that scan says what is there now).
- **free** cells in a raster aligned with the odometry frame, at the grid's resolution, a
  window that follows the robot by whole cells (the rolling window of nav2's local costmap,
  addressed modulo its size: moving it clears what enters, it never copies or resamples a
  cell). Each cell observed free writes the raster cell its centre falls in; each unobserved
  one reads the raster cell its centre falls in. Every remembered free cell is a sample of one
  observed grid, within about a cell of where it was seen.

Each output cell also has an age (:data:`OBSERVED` for the scan's own cells, :data:`UNKNOWN_AGE`
where nothing is known, else how long ago it was seen), published as the grid's age layer.
With ``--probably-free`` set to the free value the two cannot be told apart, and the memory
keeps both as free.

Two implementations of one rule: a compiled kernel (mapper_service/_memory_kernel.c, built
with the package where a C compiler is at hand) visits each cell once, and skips the grid's
tiles whose raster cells hold nothing fresh; the NumPy path (the reference, and the fallback
where the kernel is not built) spends a pass over the grid per operation. Their outputs and
what they remember are equal bit for bit (tests/unit/test_memory_kernel.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from common.grid_age import OBSERVED, UNKNOWN_AGE
from common.pose import Pose
from mapper_service.grid import Cells, GridSpec

try:
    from mapper_service import _memory_kernel

    COMPILED = True  # the compiled kernel is built here
except ImportError:  # (no C compiler when the package was built: the NumPy path)
    COMPILED = False

__all__ = [
    "AGE_UNIT_S",
    "COMPILED",
    "MAX_MEMORY_S",
    "MAX_RASTER_BITS",
    "OBSERVED",
    "UNKNOWN_AGE",
    "Memory",
    "Remembered",
    "raster_bits",
]

AGE_UNIT_S = 0.01  # the age layer counts in hundredths of a second
MAX_MEMORY_S = 600.0  # ages up to 65534 hundredths fit the layer's uint16
_UNIT_NS = round(AGE_UNIT_S * 1e9)
_FIX = 16  # fractional bits of the raster's fixed-point coordinates (int32: 2.5 sides fit)
# The raster's side, 8192 cells at most (268 MB): any grid up to 8188 cells in diagonal (the
# largest square one, 4000 x 4000, is 5657).
MAX_RASTER_BITS = 13
_NEVER = -(2**31)  # a raster cell holding nothing (seen "never")
_BLOCK_BITS = 4  # the compiled kernel's raster blocks: 16 x 16 cells (_memory_kernel.c)
_MAX_POINTS = 200_000

F64 = npt.NDArray[np.float64]
Ages = npt.NDArray[np.uint16]
Ints32 = npt.NDArray[np.int32]


@dataclass(frozen=True, slots=True)
class Remembered:
    """A grid with memory: its cells (the scan's where it saw, memory elsewhere) and each
    cell's age in AGE_UNIT_S (OBSERVED, UNKNOWN_AGE, or how long ago)."""

    data: Cells
    age: Ages
    remembered: int  # cells filled from memory


def raster_bits(spec: GridSpec) -> int:
    """log2 of the memory raster's side: the grid's diagonal (it turns), plus a little."""
    return max(4, math.ceil(math.log2(math.hypot(spec.width, spec.height) + 4)))


class Memory:
    """What the grids of one mapper have seen, in the odometry frame. Not thread-safe.

    ``compiled``: run the compiled kernel (True: it must be built), the NumPy path (False), or
    the kernel where it is built (None)."""

    def __init__(self, spec: GridSpec, seconds: float, *, compiled: bool | None = None) -> None:
        if compiled and not COMPILED:
            msg = "the memory's compiled kernel is not built here (no C compiler at install)"
            raise RuntimeError(msg)
        self.compiled = COMPILED if compiled is None else compiled
        if not 0 < seconds <= MAX_MEMORY_S:
            msg = f"memory must be more than 0 and at most {MAX_MEMORY_S:g} s, not {seconds!r}"
            raise ValueError(msg)
        self.spec = spec
        self.keep = round(seconds / AGE_UNIT_S)  # in AGE_UNIT_S
        if raster_bits(spec) > MAX_RASTER_BITS:
            msg = (
                f"a {spec.width} x {spec.height} grid is too large to remember: its diagonal "
                f"needs more than {1 << MAX_RASTER_BITS} cells of raster"
            )
            raise ValueError(msg)
        # The raster: odometry-aligned, wide enough for the grid at any heading (its diagonal,
        # plus slack), a power of two so that odometry cell (ix, iy) lives at (ix & m, iy & m).
        # It follows the robot as a window: when the window moves, the strips that enter it
        # are cleared, so every raster cell in the window holds its own odometry cell or
        # nothing (no copying, no resampling).
        self._bits = raster_bits(spec)
        self.side = 1 << self._bits
        # per raster cell: when it was last seen free (AGE_UNIT_S since the epoch), or _NEVER
        # (free is the only value it keeps, so it holds no value)
        self._cells = np.full(self.side * self.side, _NEVER, dtype=np.int32)
        # (the compiled kernel's) per 16 x 16 raster cells, the newest time written there: a
        # bound, so that a tile of the grid reading only older blocks is not read at all
        bside = self.side >> _BLOCK_BITS
        self._blocks = np.full(bside * bside, _NEVER, dtype=np.int32)
        self._corner: tuple[int, int] | None = None  # the window's lowest odometry cell
        self._last_slots: tuple[Pose, npt.NDArray[np.intp]] | None = None
        # Buffers every scan reuses: what the raster holds at each grid cell, and two masks.
        n = spec.width * spec.height
        self._packed = np.empty(n, dtype=np.int32)
        self._observed = np.empty(n, dtype=np.bool_)
        self._mask = np.empty(n, dtype=np.bool_)
        # the slots' buffers (fresh arrays this large cost page faults each scan)
        self._u = np.empty((spec.height, spec.width), dtype=np.int32)
        self._v = np.empty((spec.height, spec.width), dtype=np.int32)
        self._slot = np.empty(n, dtype=np.intp)
        # (the compiled kernel's) where the cell centres fall, by column and by row (_axes)
        self._xy = (
            np.empty(spec.width, dtype=np.int32),
            np.empty(spec.width, dtype=np.int32),
            np.empty(spec.height, dtype=np.int32),
            np.empty(spec.height, dtype=np.int32),
        )
        self._epoch_ns = 0
        self._px = np.zeros(0)
        self._py = np.zeros(0)
        self._pt = np.zeros(0, dtype=np.int64)
        self.frame_id = ""
        # cell centres in the grid frame, in cells, along columns and rows
        self._cols = np.arange(spec.width, dtype=np.float64) + 0.5 - spec.width / 2
        self._rows = np.arange(spec.height, dtype=np.float64) + 0.5 - spec.height / 2

    @property
    def points(self) -> int:
        return int(self._px.size)

    @property
    def kernel(self) -> str:
        """Which implementation runs: "compiled" or "numpy" (the status's memory_kernel)."""
        return "compiled" if self.compiled else "numpy"

    def clear(self) -> None:
        self._cells.fill(_NEVER)
        self._blocks.fill(_NEVER)
        self._corner = None
        self._px, self._py, self._pt = np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64)

    def apply(
        self,
        data: Cells,
        pose: Pose,
        stamp_ns: int,
        hits: tuple[F64, F64],
        frame_id: str = "odom",
        *,
        learn: bool = True,
    ) -> Remembered:
        """The grid ``data`` (placed at odometry ``pose`` at ``stamp_ns``, with the scan's hit
        end points ``hits`` in the grid frame, metres) with the memory filled in; then
        remember what it observed (unless not ``learn``: a grid held at the last pose)."""
        if frame_id != self.frame_id:
            self.clear()  # another odometry frame: nothing remembered applies
            self.frame_id = frame_id
        vals = self.spec.values
        now = self._units(stamp_ns)
        if self.compiled:
            return self._apply_compiled(data, pose, now, hits, learn)
        observed = np.not_equal(data, vals.unknown, out=self._observed)
        slot = self._slots(pose)
        # free, from the raster (whole-grid operations: cheaper here than gathering and
        # scattering the unobserved cells)
        packed = self._cells.take(slot, out=self._packed, mode="wrap")  # (in range; unbuffered)
        old = np.greater_equal(packed, now - self.keep, out=self._mask)  # (not _NEVER)
        np.greater(old, observed, out=old)  # (old and not observed)
        # Merged by bit masks, not masked copies (measured slower here): old's cells become
        # free, the others keep the grid's. The age layer's merge relies on OBSERVED being all
        # zeros and UNKNOWN_AGE all ones (tests/unit/test_memory_reference.py).
        out = np.bitwise_xor(data, np.int8(vals.free))
        out &= np.negative(old.view(np.int8))  # (all ones where old)
        out ^= data
        np.subtract(now, packed, out=packed)  # the ages: at most keep (< 65535) where old
        age = packed.astype(np.uint16)
        age |= np.subtract(old, 1, dtype=np.uint16)  # UNKNOWN_AGE (all ones) where not old...
        age &= np.subtract(observed, 1, dtype=np.uint16)  # ...OBSERVED (0) where observed
        remembered = int(np.count_nonzero(old))
        # obstacles, from the points, and this scan's hits, both located in one pass: a point
        # in a cell this grid sees free or occupied is dropped (one it sees probably free
        # shows it), a hit in a cell it marks becomes a point
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        dx, dy = self._px - pose.x, self._py - pose.y
        hx, hy = hits
        cell = self._cells_of(
            np.concatenate((c * dx + s * dy, hx)), np.concatenate((c * dy - s * dx, hy))
        )
        there = data[cell]  # (-1, outside: any cell; masked below)
        n = dx.size
        pc, hc, dv = cell[:n], cell[n:], there[:n]
        keep = self._pt >= now - self.keep  # (fresh...
        keep &= (pc < 0) | ((dv != vals.free) & (dv != vals.occupied))  # ...and not erased)
        shown = keep & (pc >= 0)
        at = pc[shown]
        remembered += int(np.count_nonzero(out[at] != vals.occupied))
        out[at] = vals.occupied
        age[at] = now - self._pt[shown]  # (fresh: at most keep)
        if not learn:
            return Remembered(out, age, remembered)
        marked = there[n:] == vals.occupied  # (or outside the grid: not in the footprint)
        marked |= hc < 0
        hx, hy = hx[marked], hy[marked]
        # remember: this grid's free cells in the raster (an obstacle's point stands for it,
        # and outlives any free value the raster holds there; a probably-free cell writes
        # nothing, so it neither piles up nor erases an older free one), its hits as points
        free = np.equal(data, vals.free, out=self._mask)
        self._cells[slot[free]] = now
        px = np.concatenate((self._px[keep], pose.x + c * hx - s * hy))
        py = np.concatenate((self._py[keep], pose.y + s * hx + c * hy))
        pt = np.concatenate((self._pt[keep], np.full(hx.size, now, dtype=np.int64)))
        if px.size > _MAX_POINTS:  # the oldest go first
            px, py, pt = px[-_MAX_POINTS:], py[-_MAX_POINTS:], pt[-_MAX_POINTS:]
        self._px, self._py, self._pt = px, py, pt
        return Remembered(out, age, remembered)

    def _apply_compiled(
        self, data: Cells, pose: Pose, now: int, hits: tuple[F64, F64], learn: bool
    ) -> Remembered:
        """:meth:`apply` in the compiled kernel: the same steps, in one loop over the grid
        (recall, and learn two rows behind) and one over the points."""
        spec, vals, kernel = self.spec, self.spec.values, _memory_kernel
        w, h, keep, m = spec.width, spec.height, self.keep, self.side - 1
        data = np.ascontiguousarray(data, dtype=np.int8)
        corner = self._window(pose)
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        fx, fy = pose.x / spec.resolution - corner[0], pose.y / spec.resolution - corner[1]
        axes = self._xy
        kernel.axes(axes, fx + (corner[0] & m), fy + (corner[1] & m), c, s)
        out = np.empty_like(data)
        age: Ages = np.empty(data.shape, dtype=np.uint16)
        grid = (data, out, age, w, h)
        raster = (self._cells, self._blocks, self._bits)
        remembered = kernel.recall(raster, grid, axes, now, keep, (vals.unknown, vals.free), learn)
        hx, hy = (np.ascontiguousarray(a, dtype=np.float64) for a in hits)
        room = self._px.size + hx.size
        into = (np.empty(room), np.empty(room), np.empty(room, dtype=np.int64))
        count, marked = kernel.points(
            (self._px, self._py, self._pt),
            (hx, hy),
            grid,
            into,
            (pose.x, pose.y, c, s),
            spec.resolution,
            now,
            keep,
            (vals.free, vals.occupied),
        )
        if learn:
            first = max(0, count - _MAX_POINTS)  # the oldest go first
            px, py, pt = into
            self._px, self._py, self._pt = px[first:count], py[first:count], pt[first:count]
        return Remembered(out, age, remembered + marked)

    def _units(self, stamp_ns: int) -> int:
        """A stamp in AGE_UNIT_S since the memory's epoch (the epoch restarts, and the memory
        is forgotten, when a stamp goes back or is 2**23 units past it: once a day)."""
        if not self._epoch_ns or not 0 <= stamp_ns - self._epoch_ns < (1 << 23) * _UNIT_NS:
            self.clear()
            self._epoch_ns = stamp_ns
        return (stamp_ns - self._epoch_ns) // _UNIT_NS

    def _slots(self, pose: Pose) -> npt.NDArray[np.intp]:
        """Per grid cell: the raster cell its centre falls in (after moving the window so that
        the robot is at its centre)."""
        corner = self._window(pose)
        if self._last_slots is not None and self._last_slots[0] == pose:
            return self._last_slots[1]  # a robot standing still: the same cells as before
        xc, yc, xr, yr = self._axes(pose, corner)
        # In fixed point (1/65536 cell for any grid up to 8192 cells across), int32: this is the
        # memory's largest cost (every cell of the grid, each scan).
        fix, bits, m = _FIX, self._bits, self.side - 1
        u, v, slots = self._u, self._v, self._slot
        np.add(xc[None, :], xr[:, None], out=u)
        u >>= fix
        u &= m
        np.add(yc[None, :], yr[:, None], out=v)
        v >>= fix - bits  # (the row, already times the raster's width...
        v &= m << bits  # ...once the fraction's bits are masked off)
        u |= v
        slots[:] = u.ravel()  # (indexing converts to intp anyway: once, here)
        self._last_slots = (pose, slots)
        return slots

    def _window(self, pose: Pose) -> tuple[int, int]:
        """Move the window so that the robot is at its centre; its lowest odometry cell."""
        res, side = self.spec.resolution, self.side
        corner = (math.floor(pose.x / res) - side // 2, math.floor(pose.y / res) - side // 2)
        self._move(corner)
        return corner

    def _axes(self, pose: Pose, corner: tuple[int, int]) -> tuple[Ints32, Ints32, Ints32, Ints32]:
        """Where the grid's cell centres fall in the raster, in fixed point (1/65536 cell), by
        column (xc, yc) and by row (xr, yr): cell (row r, column c) is in raster cell
        ((xc[c] + xr[r]) >> 16 & m, (yc[c] + yr[r]) >> 16 & m). Adding the corner's raster
        offset (a whole number of cells) turns window cells into raster cells."""
        res, m, one = self.spec.resolution, self.side - 1, float(1 << _FIX)
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        fx, fy = pose.x / res - corner[0], pose.y / res - corner[1]  # the robot, window cells
        cols, rows = self._cols, self._rows
        xc = np.floor((fx + (corner[0] & m) + c * cols) * one).astype(np.int32)
        yc = np.floor((fy + (corner[1] & m) + s * cols) * one).astype(np.int32)
        xr = np.floor(-s * rows * one).astype(np.int32)
        yr = np.floor(c * rows * one).astype(np.int32)
        return xc, yc, xr, yr

    def _move(self, corner: tuple[int, int]) -> None:
        """Move the window to ``corner``: clear the raster cells of the strips entering it."""
        old, self._corner = self._corner, corner
        if old is None or old == corner:
            return
        side, m = self.side, self.side - 1
        grid = self._cells.reshape(side, side)
        for axis, (a, b) in enumerate(zip(old, corner, strict=True)):
            if abs(b - a) >= side:
                grid.fill(_NEVER)
                return
            lo, hi = (a + side, b + side) if b > a else (b, a)  # the odometry cells entering
            strip = np.arange(lo, hi) & m
            if axis == 0:
                grid[:, strip] = _NEVER
            else:
                grid[strip, :] = _NEVER

    def _cells_of(self, gx: F64, gy: F64) -> npt.NDArray[np.intp]:
        """Per point (grid frame, metres): its flat cell in the grid, or -1 outside it."""
        spec = self.spec
        u = np.floor(spec.width / 2 + gx / spec.resolution).astype(np.intp)
        v = np.floor(spec.height / 2 + gy / spec.resolution).astype(np.intp)
        inside = u.view(np.uintp) < spec.width  # (negative: huge)
        inside &= v.view(np.uintp) < spec.height
        v *= spec.width
        v += u
        return np.where(inside, v, -1)
