"""One scan in, one grid out (read last): :func:`build_grid` looks the scan's beams up in its
cached table (:mod:`~mapper_service.grid.tables`) and writes the cells in priority order: a few
dozen vectorised NumPy calls, no Python loop per beam. Without a cache, or for a table too large
to keep, it traces the scan instead (:func:`~mapper_service.grid.traversal.traced_grid`): the
same grid, byte for byte, slower.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from mapper_service.grid.cache import TraversalCache
from mapper_service.grid.scan import Beams, ScanInput, prepare
from mapper_service.grid.spec import Cells, GridSpec
from mapper_service.grid.traversal import traced_grid


def build_grid(
    ranges: npt.NDArray[np.floating],
    angles: npt.NDArray[np.floating],
    range_min: float,
    range_max: float,
    spec: GridSpec,
    *,
    cache: TraversalCache | None = None,
) -> Cells:
    """The grid of one scan: int8, ``spec.size`` cells, index ``col + row * width``.

    ``ranges`` follow REP 117 (+inf: no echo; NaN, −inf: invalid); ``angles`` are the beams'
    scanner-frame angles, one per range. With a ``cache``, each angle set is traced once.
    The result is a fresh array (a view of a buffer one cell longer).
    """
    return grid_of(prepare(ScanInput(ranges, angles, range_min, range_max), spec), spec, cache)


def grid_of(beams: Beams, spec: GridSpec, cache: TraversalCache | None) -> Cells:
    """:func:`build_grid` of a scan already :func:`prepared <mapper_service.grid.scan.prepare>`
    for ``spec``."""
    reach = beams.reach
    table = cache.table(beams.angles, spec, beams.depth, reach) if cache is not None else None
    if table is None:
        limits = (beams.rmin, beams.rmax, reach)
        return traced_grid(beams.ranges, beams.angles, spec, limits=limits)
    r, is_hit, is_no_echo = beams.classify(None if table.all_kept else table.beams)
    n_beams = table.size
    # no echo: the cells entered before the reach (any query past the table means "all")
    reach_query = min(math.nextafter(reach, -math.inf), 1e300)
    # Groups whose beams are all hits (or all no-echo) mark their union's near cells at once.
    lists, group_start, group_of = table.lists, table.group_start, table.group_of
    n_groups = group_start.size
    all_hit = np.add.reduceat(is_hit, group_start, dtype=np.intp) == table.group_size
    all_no_echo = np.add.reduceat(is_no_echo, group_start, dtype=np.intp) == table.group_size
    # an all-hit group's shortest range (-1 for the other groups: they mark no union cell)
    group_range = np.where(all_hit, np.fmin.reduceat(r, group_start), -1.0)
    # A group marks the union cells its list's start point counts at its range: all those with
    # a farthest exit below some lam ≥ range - 2 bins (no exact count needed: all are ≤ the
    # range). Its beams then mark from lam - margin on, or a little earlier: from range - 2 bins
    # - margin (margin ≥ a cell's diagonal, the most two beams' exits from one cell can differ).
    near = group_range[group_of] - table.skip_margin
    # One look-up for every list: beams at their range (or reach), groups at their range, and
    # beams again at their group's range less the margins.
    query = np.concatenate((np.where(is_hit, r, reach_query), group_range, near))
    reached = lists.start_point(query)
    # Exact counts along the beams: at most two cells are entered within a start point's
    # margin (bins are a quarter of a cell), so two steps settle every beam.
    beam_end, beam_query, t = reached[:n_beams], query[:n_beams], lists.t
    beam_end += t[beam_end] <= beam_query
    beam_end += t[beam_end] <= beam_query
    beam_start = lists.start[:n_beams]
    beam_count = beam_end - beam_start
    union_count = reached[n_beams : n_beams + n_groups] - lists.start[n_beams : n_beams + n_groups]
    after_union = np.maximum(reached[n_beams + n_groups :] - table.after_start, 0)
    skip = np.where(all_no_echo[group_of], table.no_echo_skip, after_union)
    begin = beam_start + skip
    todo = beam_count - skip
    starts = np.concatenate(
        (begin, table.no_echo_start, begin, lists.start[n_beams : n_beams + n_groups])
    )
    lengths = np.concatenate(
        (
            np.where(is_no_echo, todo, 0),
            np.where(all_no_echo, table.no_echo_count, 0),
            np.where(is_hit, todo - 1, 0),  # a hit frees the cells before the one it ends in
            np.where(all_hit, union_count, 0),
        )
    )
    ends = np.add.accumulate(lengths)  # (ufunc methods: less call overhead than np.cumsum)
    idx = (starts - (ends - lengths)).repeat(lengths)
    idx += table.positions[: idx.size]
    cells = table.cell.take(idx, mode="clip", out=table.gathered[: idx.size])
    split = int(ends[n_beams + n_groups - 1])  # the no-echo beams' and groups' cells come first
    v = spec.values
    out = table.blank.copy()  # all unknown, plus the sink
    out[cells[:split]] = v.probably_free
    out[cells[split:]] = v.free
    last = table.cell.take(beam_end - 1, mode="clip")
    out[np.where(is_hit, last, spec.size)] = v.occupied
    return out[: spec.size]
