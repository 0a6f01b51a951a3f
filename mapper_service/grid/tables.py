"""The cached traversal tables (read fourth): the accelerator. Each beam's cell list (flat
indices plus the distance at which the beam enters each cell) is traced once per angle set and
geometry, with the union of the cells of each group of :data:`GROUP` adjacent beams, so that
mapping a scan is a handful of look-ups (:mod:`~mapper_service.grid.build`) instead of a trace.

Why it pays: the grid is fixed to the scanner and a scanner's angles rarely change. The tables
hold nothing the traversal (:mod:`~mapper_service.grid.traversal`) does not define: a grid made
with them is the traced grid, byte for byte.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mapper_service.grid.spec import F64, Cells, GridSpec, Ints
from mapper_service.grid.traversal import sink_mask, trace_beams

# Adjacent beams per group (see BeamTable).
GROUP = 8
# A table's per-entry arrays (cell indices, positions, gathered) in 4 bytes, not 8: a grid has
# at most MAX_CELLS (16 M) cells and a table far fewer entries than 2^31. A 682-beam table is
# then ~40 % smaller (its distances stay float64: the grid must be the traced one, byte for byte).
Index = npt.NDArray[np.int32]


@dataclass(frozen=True, slots=True, eq=False)
class SortedLists:
    """Ascending lists of distances, one per owner, flat, with a start-point table.

    Owner p's values are ``t[start[p]:]`` up to a +inf sentinel. ``lut[lut_at[p] + i]`` never
    exceeds the number of owner p's values below ``i * step[p]``, so a count of the values ≤ q
    can start there and finish with a step or two of exact comparisons.
    """

    start: Ints
    t: F64  # padded at the end with +inf
    lut: npt.NDArray[np.int16] | npt.NDArray[np.int32]
    lut_at: Ints
    last_bin: F64
    inv_step: F64

    def start_point(self, q: F64) -> Ints:
        """Per owner, in order: a position at or before its first value above q[i].

        Every value below about ``i * step`` with ``i = floor(q / step) - 1`` is counted, so
        the uncounted values ≤ q lie within two bins of q.
        """
        b = q * self.inv_step
        b -= 1.0  # one bin of margin: the start point never passes a value above q
        np.maximum(b, 0.0, out=b)
        np.minimum(b, self.last_bin, out=b)
        at: Ints = self.lut[self.lut_at + b.astype(np.intp)] + self.start
        return at


def sorted_lists(owner: Ints, t: F64, steps: F64, at_least: Ints) -> tuple[SortedLists, Ints]:
    """Lists from (owner, t) pairs sorted by owner then t (``steps`` and ``at_least`` per owner:
    the start-point bin width, and a count every query is known to reach); also where each
    pair went in the flat layout."""
    owners = steps.size
    count = (np.bincount(owner, minlength=owners) + 1).astype(np.intp)
    start = (np.cumsum(count) - count).astype(np.intp)
    where = np.arange(owner.size, dtype=np.intp) + owner  # one sentinel per earlier owner
    t_all = np.full(int(count.sum()) + 2, np.inf)
    t_all[where] = t
    t_max = np.zeros(owners)
    if t.size:
        np.maximum.at(t_max, owner, t)
    bins = (t_max / steps).astype(np.intp) + 2
    lut_at = (np.cumsum(bins) - bins).astype(np.intp)
    first_bin = np.minimum((t / steps[owner]).astype(np.intp) + 1, bins[owner] - 1)
    hist = np.bincount(lut_at[owner] + first_bin, minlength=int(bins.sum()))
    # cumulative per owner: subtract each owner's running total before its first bin
    run = np.cumsum(hist)
    before = np.concatenate(([0], run))[lut_at]
    lut = np.maximum(run - np.repeat(before, bins), np.repeat(at_least, bins))
    # int16 when counts allow: a smaller table stays in cache (one look-up per list per scan)
    lut = lut.astype(np.int16 if lut.size == 0 or int(lut.max()) < 2**15 else np.int32)
    lists = SortedLists(
        start=start,
        t=t_all,
        lut=lut,
        lut_at=lut_at,
        last_bin=(bins - 1).astype(np.float64),
        inv_step=1.0 / steps,
    )
    return lists, where


@dataclass(frozen=True, slots=True)
class Unions:
    """Per group of adjacent beams, the union of their cells: each cell once, with its farthest
    entry and exit over the group's beams, sorted by group then cell. Near the scanner, where
    a scan's beams cross the same cells, a group whose beams all hit (or all have no echo)
    writes its union once instead of once per beam."""

    group: Ints
    cell: Ints
    entry: F64
    exit: F64


def group_unions(group: Ints, cell: Ints, t_in: F64, t_out: F64, cells: int) -> Unions:
    """The :class:`Unions` of traversal entries: entry i is ``cell[i]`` (< ``cells``), entered
    at ``t_in[i]`` and left at ``t_out[i]`` by a beam of group ``group[i]``."""
    key = group * cells + cell
    order = np.argsort(key, kind="stable")
    key = key[order]
    first = np.flatnonzero(np.concatenate(([True], key[1:] != key[:-1]))) if key.size else key
    if not first.size:
        empty = np.zeros(0)
        return Unions(key, key, empty, empty)
    entry = np.maximum.reduceat(t_in[order], first)
    exit_ = np.maximum.reduceat(t_out[order], first)
    return Unions(key[first] // cells, key[first] % cells, entry, exit_)


@dataclass(frozen=True, slots=True, eq=False)
class BeamTable:
    """Every kept beam's cells in order, and per group of adjacent beams, their union.

    ``lists`` owners 0 .. n_beams-1 are the beams: the distance at which the beam enters each of its
    cells (its start cell at 0), and ``cell[lists.start[p] + j]`` is beam p's j-th cell. Cells
    outside the grid or in the footprint are the sink index ``size`` (writes there vanish).

    Owners n_beams .. n_beams+n_groups-1 are groups of :data:`GROUP` adjacent beams. When
    every beam of a group is a hit, each cell of the group's union whose farthest exit (over
    the group's beams) is within the group's shortest range is free: those exits are listed
    ascending, their cells follow in ``cell``, and each beam of the group then only marks from
    a little before that range on. Groups of no-echo beams do the same with entry distances
    against the fixed no-echo reach (``no_echo_*``). Near the scanner, where adjacent beams
    cross the same cells, this writes each cell once instead of once per beam.
    """

    beams: Ints  # message index of each kept beam
    all_kept: bool  # beams == arange(n): no crop
    reach: float
    margin: float
    group_of: Ints  # per beam
    group_start: Ints  # first beam of each group
    group_size: Ints
    lists: SortedLists
    skip_margin: float  # margin + two union bins: see build_grid
    after_start: Ints  # each beam's list start + 1
    no_echo_start: Ints  # per group: its no-echo union cells in ``cell`` (entered before reach)
    no_echo_count: Ints
    no_echo_skip: Ints  # per beam: its entries entered before reach - margin
    cell: Index  # per list entry (then the no-echo unions): the flat cell index
    blank: Cells  # an all-unknown grid plus the sink cell, copied for each scan
    # Scratch space for the per-scan index arithmetic: 0, 1, 2, ...; gathered cell indices.
    positions: Index
    gathered: Index

    @property
    def size(self) -> int:
        return int(self.beams.size)

    @property
    def nbytes(self) -> int:
        arrays = (self.lists.t, self.lists.lut, self.cell, self.positions, self.gathered)
        return int(sum(a.nbytes for a in arrays))


def build_table(
    beams: Ints,
    phi: F64,
    depth: float,
    reach: float,
    spec: GridSpec,
    *,
    pause: Callable[[], None] | None = None,
) -> BeamTable:
    """The table of the kept ``beams`` at map angles ``phi``, traced out to ``depth`` metres,
    with no-echo unions against ``reach``. ``pause`` is called between its stages: a builder
    on a thread of its own waits there while the mapping thread maps a scan (they would
    otherwise take turns at the GIL, each at half speed)."""
    step_done = pause or _no_pause
    n_beams = beams.size
    size = spec.size
    step = spec.resolution / 4
    margin = 2 * spec.resolution  # ≥ a cell's diameter: how far two beams' views of a cell differ
    step_done()
    _, count, t, cell = trace_beams(phi, np.full(n_beams, depth), spec, sink_mask(spec))
    step_done()
    total = int(count.sum())
    owner = np.repeat(np.arange(n_beams, dtype=np.intp), count)
    t_in = t[:total]
    t_out = t[1 : total + 1]  # the next entry's start; +inf past a beam's last cell
    real = np.isfinite(t_in)
    # Per group of beams: the union of their cells, with each cell's farthest exit and entry.
    group_of = np.arange(n_beams, dtype=np.intp) // GROUP
    n_groups = int(group_of[-1]) + 1
    group_start = np.arange(0, n_beams, GROUP, dtype=np.intp)
    group_size = np.diff(np.append(group_start, n_beams)).astype(np.intp)
    on_grid = real & (cell != size)
    u = group_unions(
        group_of[owner[on_grid]], cell[on_grid], t_in[on_grid], t_out[on_grid], size + 1
    )
    step_done()
    union_group, union_cell, union_entry, union_exit = u.group, u.cell, u.entry, u.exit
    exits = np.isfinite(union_exit)
    by_exit = np.lexsort((union_exit[exits], union_group[exits]))
    # One set of lists: the beams' entry distances, then the groups' farthest exits.
    lists, where = sorted_lists(
        np.concatenate((owner[real], n_beams + union_group[exits][by_exit])),
        np.concatenate((t_in[real], union_exit[exits][by_exit])),
        np.concatenate((np.full(n_beams, step), np.full(n_groups, step))),
        np.concatenate((np.ones(n_beams, np.intp), np.zeros(n_groups, np.intp))),
    )
    # Query the beams twice per scan (their ranges, then their group's range): list them twice.
    lists = dataclasses.replace(
        lists,
        start=np.concatenate((lists.start, lists.start[:n_beams])),
        lut_at=np.concatenate((lists.lut_at, lists.lut_at[:n_beams])),
        last_bin=np.concatenate((lists.last_bin, lists.last_bin[:n_beams])),
        inv_step=np.concatenate((lists.inv_step, lists.inv_step[:n_beams])),
    )
    step_done()
    listed = np.full(lists.t.size - 2, size, dtype=np.intp)  # t has two cells of padding
    listed[where] = np.concatenate((cell[real], union_cell[exits][by_exit]))
    near = union_entry < reach
    no_echo_count = np.bincount(union_group[near], minlength=n_groups).astype(np.intp)
    no_echo_start = (listed.size + np.cumsum(no_echo_count) - no_echo_count).astype(np.intp)
    early = real & (t_in < reach - margin)
    no_echo_skip = np.bincount(owner[early], minlength=n_beams).astype(np.intp)
    cells = np.concatenate([listed, union_cell[near]]).astype(np.int32)
    return BeamTable(
        beams=beams,
        all_kept=False,
        reach=reach,
        margin=margin,
        group_of=group_of,
        group_start=group_start,
        group_size=group_size,
        lists=lists,
        skip_margin=margin + 2 * step,
        after_start=lists.start[:n_beams] + 1,
        no_echo_start=no_echo_start,
        no_echo_count=no_echo_count,
        no_echo_skip=no_echo_skip,
        cell=cells,
        blank=np.full(size + 1, spec.values.unknown, dtype=np.int8),
        positions=np.arange(cells.size, dtype=np.int32),
        gathered=np.empty(cells.size, dtype=np.int32),
    )


# Builds a table as build_table does (kept beams, their map angles, depth, reach, spec), maybe
# elsewhere: e.g. in a child process (mapper_service.table_worker). The same table either way.
TableMaker = Callable[[Ints, F64, float, float, GridSpec], BeamTable]


def _no_pause() -> None:
    pass


def table_bytes(phi: F64, depth: float, spec: GridSpec) -> float:
    """About how many bytes a table would take: beam and union entries (t, cell and scratch,
    ~1.5 x 20 B per beam entry) plus the two start-point tables (4 B per bin)."""
    reach = min(depth, math.hypot(spec.width, spec.height) * spec.resolution)
    cells = (np.abs(np.cos(phi)) + np.abs(np.sin(phi))) * (reach / spec.resolution) + 3
    lut = 2 * phi.size * (4 * reach / spec.resolution + 2) * 4
    return float(cells.sum()) * 30 + lut
