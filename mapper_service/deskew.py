"""Every beam where it was measured: the grid of a scan taken while the robot moved.

Pure NumPy, like the kernel. Beam i was measured at ``stamp_ns + i · time_increment``; the
caller gives each beam's robot pose then, relative to the pose at ``stamp_ns`` (a
:class:`BeamMotion`, from the odometry). The grid is the seed's, centred where the scanner was
at ``stamp_ns``: each beam's end cell and its free cells are placed from the scanner's pose at
the beam's own time, expressed in that frame.

How, fast: a *fan table* (:class:`FanTable`) holds the exact traversal (the kernel's own
tracer) of N rays spread over the full circle from the scanner's cell, in a grid padded by
``PAD`` cells on every side. A beam that starts off the scanner's cell by a few cells and points
a little off its nominal angle is then:

- its **end cell**: exact, the cell holding the end point (origin + range · direction);
- its **free cells** (probably-free for no echo): those of the fan ray nearest in angle to the
  line from its origin, rounded to a whole cell, to its end point, shifted by that whole-cell
  offset (a traversal shifted by whole cells is the traversal from the shifted origin). The
  origin is then within half a cell of the true one, and with N chosen so that the fan's angle
  step spans half a cell at the table's depth (the nearest ray strays a quarter cell at most),
  every free cell lies within about 0.7 cells of the true beam.

Per scan that is one table look-up per beam and one gather of its cells, as in the kernel; and,
as the kernel's groups do, a run of beams on one block of adjacent fan rays, all hits (or all
no echo) from one whole-cell shift, frees (marks probably free) the block's union of cells out
to its shortest range (the reach) at once: the cells near the scanner that every beam crosses
are written once, not once per beam. A motion
too small to matter (no end point moves by a tenth of a cell) is mapped by the ordinary kernel,
so a robot standing still gets exactly its grid.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Executor, Future
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from common.pose import Pose
from mapper_service.grid import F64, Cells, GridSpec, Ints, TraversalCache
from mapper_service.grid.build import grid_of
from mapper_service.grid.scan import Beams, ScanLike, prepare
from mapper_service.grid.tables import SortedLists, group_unions, sorted_lists
from mapper_service.grid.traversal import kept_beams, trace_beams

__all__ = [
    "PAD",
    "BeamMotion",
    "Directions",
    "FanCache",
    "FanMaker",
    "FanTable",
    "build_deskewed",
    "is_still",
]

PAD = 24  # cells: the farthest a beam's origin may move during one scan (0.96 m at 4 cm)
# The fan's angle step spans this many cells at its depth (the farthest a free cell's ray
# strays from the beam's own, besides the half cell of the rounded origin).
_ANGLE_CELLS = 0.5
_MAX_RAYS = 16_384
_BLOCK = 16  # adjacent fan rays per union (about 3°: 8 URG-04LX beams)
_SPAN = 2 * PAD + 1  # (a beam's whole-cell shift, one number: (su + PAD) * _SPAN + sv + PAD)
_STILL = 0.1  # cells: a motion that moves no end point more than this is no motion
_MARGIN_CELLS = 1.0  # a cell's diagonal, rounded up, in cells (× 2 for safety, + 2 bins)


@dataclass(frozen=True, slots=True)
class BeamMotion:
    """Each beam's robot pose at its own time, in the frame of the robot at the scan's stamp
    (metres, radians), one per beam of the message."""

    x: F64
    y: F64
    yaw: F64
    _trig: tuple[F64, F64] | None = field(default=None, init=False, repr=False, compare=False)

    def trig(self) -> tuple[F64, F64]:
        """cos and sin of every beam's yaw, computed once: the correction and the memory's end
        points both turn each beam by it."""
        if self._trig is None:
            object.__setattr__(self, "_trig", (np.cos(self.yaw), np.sin(self.yaw)))
        assert self._trig is not None
        return self._trig


class Directions:
    """The beams a crop keeps and their nominal directions (cos, sin of their grid-frame
    angles), kept per scanner (geometry and angle set: a scanner's rarely change), for a
    handful of scanners."""

    def __init__(self, maxsize: int = 8) -> None:
        self.maxsize = maxsize
        self._kept: list[tuple[GridSpec, bytes, tuple[Ints, F64, F64]]] = []

    def of(self, angles: npt.NDArray[np.floating], spec: GridSpec) -> tuple[Ints, F64, F64]:
        raw = np.ascontiguousarray(angles).tobytes()
        for i, (sp, a, found) in enumerate(self._kept):
            if sp is spec and a == raw:  # (hashing a GridSpec costs more than comparing)
                if i:
                    self._kept.insert(0, self._kept.pop(i))
                return found
        beams = kept_beams(angles, spec)
        phi = spec.beam_angles(np.asarray(angles)[beams])
        found = (beams, np.cos(phi), np.sin(phi))
        self._kept.insert(0, (spec, raw, found))
        del self._kept[self.maxsize :]
        return found


@dataclass(frozen=True, slots=True, eq=False)
class FanTable:
    """The exact traversal of ``rays`` rays (ray j at angle j · 2π / rays) from the scanner's
    cell out to ``depth`` metres, in the grid padded by PAD cells. ``lists`` owner j holds ray
    j's entry distances, owner ``rays + b`` block b's union sorted by farthest exit (for hits),
    owner ``rays + blocks + b`` the same by farthest entry (for no echo); ``cell``
    the padded flat index (plus ``base``) of each entry. A beam writes into a copy of
    ``blank``, from which the grid's own cells are cut (the footprint's then unmarked)."""

    rays: int
    blocks: int
    depth: float
    lists: SortedLists  # owners: the rays, the blocks' unions by exit, the same by entry
    cell: Ints
    pad_width: int
    resolution: float
    base: int  # cell indices are offset by this, so that a shift never makes one negative
    blank: Cells  # the padded grid, all unknown, with ``base`` spare cells on each side
    footprint: npt.NDArray[np.bool_] | None
    arange: Ints

    @property
    def nbytes(self) -> int:
        arrays = (self.lists.t, self.lists.lut, self.cell, self.blank, self.arange)
        return int(sum(a.nbytes for a in arrays))


def _fan_rays(depth: float, resolution: float) -> int:
    n = math.ceil(math.tau * depth / (_ANGLE_CELLS * resolution))
    return int(min(max(n, 360), _MAX_RAYS))


def build_fan(spec: GridSpec, depth: float) -> FanTable:
    """The fan table of ``spec``'s scanner cell traced to ``depth`` metres (about 0.1 s and
    10 MB for the default grid and a URG-04LX)."""
    w, h = spec.width + 2 * PAD, spec.height + 2 * PAD
    padded = GridSpec(
        width=w, height=h, resolution=spec.resolution, mount=Pose(spec.mount.x, spec.mount.y)
    )
    reach = min(depth, math.hypot(w, h) * spec.resolution)
    rays = _fan_rays(reach, spec.resolution)
    phi = np.arange(rays, dtype=np.float64) * (math.tau / rays)
    sink = np.zeros(w * h + 1, dtype=bool)
    sink[-1] = True
    _, count, t, cell = trace_beams(phi, np.full(rays, reach), padded, sink)
    total = int(count.sum())
    owner = np.repeat(np.arange(rays, dtype=np.intp), count)
    # the start cell and every cell entered inside the padded grid (not the one after its edge)
    inside = np.isfinite(t[:total]) & (cell != w * h)
    t_in, t_out, cells = t[:total], t[1 : total + 1], cell[:total]
    # Per block of _BLOCK adjacent rays, the union of their cells (as the kernel's groups),
    # listed by farthest exit for blocks of hits.
    blocks = -(-rays // _BLOCK)
    u = group_unions(owner[inside] // _BLOCK, cells[inside], t_in[inside], t_out[inside], w * h + 1)
    fin = np.isfinite(u.exit)  # (a cell not left within the depth is never in a union)
    o = np.lexsort((u.exit[fin], u.group[fin]))
    # and the same unions by farthest entry, for blocks of no-echo beams (probably free)
    oe = np.lexsort((u.entry, u.group))
    step = spec.resolution / 4
    lists, where = sorted_lists(
        np.concatenate((owner[inside], rays + u.group[fin][o], rays + blocks + u.group[oe])),
        np.concatenate((t_in[inside], u.exit[fin][o], u.entry[oe])),
        np.full(rays + 2 * blocks, step),
        np.concatenate((np.ones(rays, np.intp), np.zeros(2 * blocks, np.intp))),
    )
    base = PAD * w + PAD
    listed = np.full(lists.t.size - 2, 0, dtype=np.intp)
    listed[where] = np.concatenate((cells[inside], u.cell[fin][o], u.cell[oe])) + base
    mask = spec.footprint_mask()
    return FanTable(
        rays=rays,
        blocks=blocks,
        depth=reach,
        lists=lists,
        cell=listed,
        pad_width=w,
        resolution=spec.resolution,
        base=base,
        blank=np.full(w * h + 2 * base, spec.values.unknown, dtype=np.int8),
        footprint=mask if mask.any() else None,
        arange=np.arange(listed.size, dtype=np.intp),
    )


FanMaker = Callable[[GridSpec, float], FanTable]  # builds a fan table (build_fan's shape)


class FanCache:
    """Fan tables per (geometry, depth); a handful at most (one per scanner and range limit).

    With a ``builder`` (an executor: one worker thread), a missing table is built there, by
    ``make`` if given (the service's builds it in a child process) or :func:`build_fan`; until
    it is done, :meth:`table` returns None, and :func:`build_deskewed` maps the scan with the
    ordinary kernel, uncorrected (counted in ``waited``): a build takes ~0.1 s, and the first
    scans of a robot moving at start must not wait behind it (and a robot standing still with
    its odometry flowing has it built ahead: :meth:`prefetch`). Without one, it is built at
    once.
    """

    def __init__(
        self, maxsize: int = 4, *, builder: Executor | None = None, make: FanMaker | None = None
    ) -> None:
        self.maxsize = maxsize
        self._builder = builder
        self._make: FanMaker = make or build_fan
        self._tables: OrderedDict[tuple[GridSpec, float], FanTable] = OrderedDict()
        self._last: tuple[GridSpec, float, FanTable] | None = None
        self._directions = Directions()
        self._pending: tuple[tuple[GridSpec, float], Future[FanTable]] | None = None
        self.misses = 0
        self.waited = 0  # scans mapped uncorrected while their table was being built

    def directions(self, angles: npt.NDArray[np.floating], spec: GridSpec) -> tuple[Ints, F64, F64]:
        """The beams the crop keeps and their nominal directions (:class:`Directions`)."""
        return self._directions.of(angles, spec)

    def table(self, spec: GridSpec, depth: float) -> FanTable | None:
        """The fan table of ``spec`` to ``depth``; None while the builder builds it."""
        last = self._last
        if last is not None and last[0] is spec and last[1] == depth:
            return last[2]  # (hashing a GridSpec costs more than the rest of a look-up)
        fan = self._lookup(spec, depth)
        if fan is None:
            self.waited += 1
        return fan

    def prefetch(self, spec: GridSpec, depth: float) -> None:
        """With a builder, have the table built now, ahead of the first scan that needs it (a
        robot standing still with its odometry flowing: when it moves, its scans are
        corrected from the first)."""
        last = self._last
        if self._builder is not None and not (last and last[0] is spec and last[1] == depth):
            self._lookup(spec, depth)

    def _lookup(self, spec: GridSpec, depth: float) -> FanTable | None:
        key = (spec, depth)
        self._collect()
        fan = self._tables.get(key)
        if fan is None:
            if self._builder is not None:
                if self._pending is None:  # one build at a time; another key asks again
                    self.misses += 1
                    self._pending = (key, self._builder.submit(self._make, spec, depth))
                return None
            self.misses += 1
            fan = self._keep(key, self._make(spec, depth))
        self._tables.move_to_end(key)
        self._last = (spec, depth, fan)
        return fan

    def _collect(self) -> None:
        """Keep the table the builder finished, if any (its failure is raised here, once: the
        scan is counted as an error and the next one asks for it again)."""
        pending = self._pending
        if pending is None or not pending[1].done():
            return
        self._pending = None
        self._keep(pending[0], pending[1].result())

    def _keep(self, key: tuple[GridSpec, float], fan: FanTable) -> FanTable:
        self._tables[key] = fan
        while len(self._tables) > self.maxsize:
            self._tables.popitem(last=False)
        self._last = None
        return fan


def is_still(motion: BeamMotion, depth: float, spec: GridSpec) -> bool:
    """Whether no beam's end point (out to ``depth``) moves by more than a tenth of a cell
    (a bound: the base's displacement plus its turn times the farthest lever)."""
    if motion.x.size == 0:
        return True
    lever = math.hypot(spec.mount.x, spec.mount.y) + min(depth, 1e6)
    shift = float(np.abs(motion.x).max() + np.abs(motion.y).max())
    return shift + float(np.abs(motion.yaw).max()) * lever < _STILL * spec.resolution


def build_deskewed(
    scan: ScanLike,
    spec: GridSpec,
    *,
    motion: BeamMotion | None,
    fans: FanCache,
    cache: TraversalCache | None = None,
    ready: Beams | None = None,
) -> Cells:
    """The grid of one scan whose beam i was measured from pose ``motion[i]``: int8,
    ``spec.size`` cells. No motion, or a still one, gives
    :func:`~mapper_service.grid.build_grid`'s grid (with ``cache``). ``ready``: the scan
    already :func:`prepared <mapper_service.grid.scan.prepare>` for ``spec``."""
    ready = prepare(scan, spec) if ready is None else ready
    if motion is not None and motion.x.shape != ready.ranges.shape:
        msg = f"{ready.ranges.shape} ranges for {motion.x.shape} poses"
        raise ValueError(msg)
    depth, reach = ready.depth, ready.reach
    if motion is None:
        return grid_of(ready, spec, cache)
    if is_still(motion, depth, spec):
        fans.prefetch(spec, depth)  # (odometry flows: the robot may move next)
        return grid_of(ready, spec, cache)
    fan = fans.table(spec, depth)
    if fan is None:  # being built (see FanCache): this scan as if the robot stood still
        return grid_of(ready, spec, cache)
    beams, cn, sn = fans.directions(ready.angles, spec)
    r, is_hit, is_ne = ready.classify(beams)
    # each beam's scanner pose at its time: origin (u, v) in cell units, direction (cos, sin)
    x, y = motion.x[beams], motion.y[beams]
    turn_c, turn_s = motion.trig()
    c, s = turn_c[beams], turn_s[beams]
    mx, my = spec.mount.x / spec.resolution, spec.mount.y / spec.resolution
    u0, v0 = spec.scanner_cell
    u = (u0 - mx) + x / spec.resolution + (c * mx - s * my)
    v = (v0 - my) + y / spec.resolution + (s * mx + c * my)
    cos, sin = cn * c - sn * s, sn * c + cn * s
    su, sv = np.rint(u - u0), np.rint(v - v0)
    ok = (np.abs(su) <= PAD) & (np.abs(sv) <= PAD)
    is_hit &= ok
    is_ne &= ok
    rc = np.where(is_hit, r, 0.0) / spec.resolution
    eu, ev = u + rc * cos, v + rc * sin  # end points (cell units)
    # each beam's fan ray: from the rounded origin to the end point (hits), along it (no echo)
    du, dv = eu - (u0 + su), ev - (v0 + sv)
    psi = np.arctan2(np.where(is_hit, dv, sin), np.where(is_hit, du, cos))
    ray = np.rint(psi * (fan.rays / math.tau)).astype(np.intp) % fan.rays
    q_reach = min(math.nextafter(reach, -math.inf), 1e300)
    q = np.where(is_hit, np.sqrt(du * du + dv * dv) * spec.resolution, q_reach)
    shift = ((su + PAD) * _SPAN + (sv + PAD)).astype(np.intp)
    lists, t = fan.lists, fan.lists.t
    n = ray.size
    owners_u, rho, u_shift, u_ne, in_block, near = _blocks(
        fan, ray, q, shift=shift, is_hit=is_hit, is_ne=is_ne
    )
    # one start-point look-up for every list: the beams at their range (or reach), the beams
    # in a marking block at its range less a margin, the blocks' unions at their range
    inside = np.flatnonzero(in_block)
    owners = np.concatenate((ray, ray[inside], owners_u))
    at = _start(lists, owners, np.concatenate((q, near[inside], rho)))
    start = lists.start[owners]
    # exact counts along each beam's ray: at most two cells are entered within a start
    # point's margin (bins are a quarter of a cell), so two steps settle every beam
    at_b, start_b = at[:n], start[:n]
    at_b += t[at_b] <= q
    at_b += t[at_b] <= q
    k = at_b - start_b  # the cells entered up to the end point (hits) or the reach (no echo)
    # a beam in a marking block skips its cells entered before the block's range less the
    # margin: a cell's entries (exits) along two rays from one origin differ by at most its
    # diagonal, so those cells are all in the union (which counts only cells whose farthest
    # entry, or exit, is below the block's range)
    skip = np.zeros(n, dtype=np.intp)
    skip[inside] = np.maximum(at[n : n + inside.size] - start[n : n + inside.size] - 1, 0)
    u_start = start[n + inside.size :]
    u_len = at[n + inside.size :] - u_start
    # segments: no-echo beams and their blocks' unions (probably free), then hits' cells before
    # their end cell and their blocks' unions (free): probably-free cells are written first
    ne, hit = np.flatnonzero(is_ne), np.flatnonzero(is_hit)
    une, uhit = np.flatnonzero(u_ne), np.flatnonzero(~u_ne)
    starts = np.concatenate(
        (start_b[ne] + skip[ne], u_start[une], start_b[hit] + skip[hit], u_start[uhit])
    )
    lengths = np.concatenate(
        (
            np.maximum(k[ne] - skip[ne], 0),
            u_len[une],
            np.maximum(k[hit] - 1 - skip[hit], 0),
            u_len[uhit],
        )
    )
    shifts = np.concatenate((shift[ne], u_shift[une], shift[hit], u_shift[uhit]))
    split = ne.size + une.size
    ends = np.add.accumulate(lengths)
    idx = (starts - (ends - lengths)).repeat(lengths)
    idx += fan.arange[: idx.size]
    cells = fan.cell.take(idx, mode="clip")
    offset = (shifts // _SPAN - PAD) + (shifts % _SPAN - PAD) * fan.pad_width
    cells += offset.repeat(lengths)
    out = fan.blank.copy()
    vals = spec.values
    cut = int(ends[split - 1]) if split else 0
    out[cells[:cut]] = vals.probably_free
    out[cells[cut:]] = vals.free
    cu, cv = np.floor(eu[is_hit]).astype(np.intp), np.floor(ev[is_hit]).astype(np.intp)
    in_grid = (cu >= 0) & (cu < spec.width) & (cv >= 0) & (cv < spec.height)
    out[np.where(in_grid, fan.base + (cv + PAD) * fan.pad_width + cu + PAD, 0)] = vals.occupied
    w, h = spec.width, spec.height
    grid = out[fan.base : fan.base + fan.pad_width * (h + 2 * PAD)].reshape(h + 2 * PAD, -1)
    data = grid[PAD : PAD + h, PAD : PAD + w].ravel()
    if fan.footprint is not None:
        data[fan.footprint] = vals.unknown
    return data


def _blocks(
    fan: FanTable,
    ray: Ints,
    q: F64,
    *,
    shift: Ints,
    is_hit: npt.NDArray[np.bool_],
    is_ne: npt.NDArray[np.bool_],
) -> tuple[Ints, F64, Ints, npt.NDArray[np.bool_], npt.NDArray[np.bool_], F64]:
    """Runs of beams on one block of the fan, all hits (or all no echo) from one whole-cell
    shift and covering the block end to end: such a block marks its union's cells out to the
    run's shortest range (or the reach) at once, and its beams only from a little before that
    on. Returns the blocks' union lists, ranges and shifts, which of them are no echo, which
    beams are in one, and the range each such beam marks from."""
    rays, n = fan.rays, ray.size
    block = ray // _BLOCK
    # runs along the beams (a scan's rays go round in order: a block is one run, or two
    # where the scan crosses ray 0; each run is judged, and marks, on its own)
    cut = np.flatnonzero(np.concatenate(([True], block[1:] != block[:-1]))) if n else ray
    count = np.diff(np.append(cut, n))
    hits = np.add.reduceat(is_hit, cut, dtype=np.intp) if n else count
    nes = np.add.reduceat(is_ne, cut, dtype=np.intp) if n else count
    ids = block[cut]
    lo = ids * _BLOCK
    hi = np.minimum(lo + _BLOCK, rays) - 1
    good = count >= 4
    if n:
        good &= np.minimum.reduceat(shift, cut) == np.maximum.reduceat(shift, cut)
        good &= (np.minimum.reduceat(ray, cut) - lo <= 2) & (
            hi - np.maximum.reduceat(ray, cut) <= 2
        )
    no_echo = good & (nes == count)
    good &= (hits == count) | no_echo
    rho = np.minimum.reduceat(q, cut) if n else q
    run = np.repeat(np.arange(cut.size), count)
    in_block = good[run]
    near = (rho - (2 * _MARGIN_CELLS + 0.5) * fan.resolution)[run]
    owners = rays + ids + np.where(no_echo, fan.blocks, 0)
    return owners[good], rho[good], shift[cut][good], no_echo[good], in_block, near


def _start(lists: SortedLists, owner: Ints, q: F64) -> Ints:
    """:meth:`SortedLists.start_point` for chosen owners (one query each, any owner any times)."""
    b = q * lists.inv_step[owner]
    b -= 1.0
    np.maximum(b, 0.0, out=b)
    np.minimum(b, lists.last_bin[owner], out=b)
    at: Ints = lists.lut[lists.lut_at[owner] + b.astype(np.intp)] + lists.start[owner]
    return at
