"""The exact traversal (read third): which cells a beam visits, and the grid that follows.
This is the kernel's definition; the cached tables (:mod:`~mapper_service.grid.tables`) only
make the same answer cheap.

A beam at map angle φ is the ray p(t) = (u0, v0) + t · (cos φ, sin φ) / resolution, t in metres.
The cells it visits are found by exact traversal (Amanatides & Woo): every cell the ray passes
through, none skipped. Each visited cell owns a half-open stretch [t_in, t_out) of the beam; a
point on a cell boundary belongs to the cell the beam is entering (so a beam through a grid
vertex steps diagonally, and a beam along a grid line runs in the cells on its +u / +v side).
For a beam with range r: cells with t_out ≤ r are free, the cell with t_in ≤ r < t_out is
occupied. For a no-echo beam out to R: cells with t_in < R are probably free (see
:mod:`~mapper_service.grid.classify` for which beam is which, and who wins a cell).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mapper_service.grid.classify import FREE, OCCUPIED, PROBABLY_FREE, by_rank, classify
from mapper_service.grid.spec import F64, Cells, GridSpec, Ints

# Crossings generated per chunk while tracing, to bound temporary memory.
TRACE_CHUNK = 2_000_000


def _directions(phi: F64, resolution: float) -> tuple[F64, F64]:
    # math.cos/sin, not np.cos: the same values as any pure-Python reference, on any platform.
    listed = phi.tolist()
    cos = np.array([math.cos(a) for a in listed], dtype=np.float64)
    sin = np.array([math.sin(a) for a in listed], dtype=np.float64)
    return cos / resolution, sin / resolution


def _start_index(u0: float, d: F64) -> Ints:
    """The cell a ray from u0 enters first: on a boundary, the one on the side it heads to."""
    return np.where(d < 0, math.ceil(u0) - 1, math.floor(u0)).astype(np.intp)


@dataclass(frozen=True, slots=True)
class _Lines:
    """The grid lines of one axis that each ray crosses with t ≤ its limit, ascending in t
    per ray. ``padded`` holds ray r's distances at ``at[r] : at[r] + count[r]`` between a
    -inf and a +inf, so a count of them below a value walks from any guess without bounds
    checks; per crossing, ``ray``, ``index`` (0, 1, ... over all crossings), ``t`` and
    ``cell``, the index of the cell the ray enters along this axis."""

    count: Ints
    first: Ints  # per ray: its first crossing's index
    at: Ints
    padded: F64
    ray: Ints
    index: Ints
    t: F64
    cell: Ints


def _lines(u0: float, d: F64, i0: Ints, *, cells: int, limit: F64) -> _Lines:
    rays = d.size
    ahead = np.where(d > 0, cells - i0, np.where(d < 0, i0 + 1, 0))  # lines up to the edge
    n = np.minimum(ahead, np.ceil(np.abs(d) * limit) + 1).astype(np.intp)
    step = np.where(d > 0, 1, -1).astype(np.intp)
    first_line = np.where(d > 0, i0 + 1, i0)  # line j is first_line + step * j
    # Exactly the lines with t ≤ limit: t grows with j, so drop each ray's last while beyond
    # (a line or two at most; the same float expression as for every crossing below).
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        while True:
            over = (n > 0) & ((first_line + step * (n - 1) - u0) / d > limit)
            if not over.any():
                break
            n -= over
    first = np.cumsum(n) - n
    ray = np.repeat(np.arange(rays), n)
    index = np.arange(ray.size)
    line = index * step[ray] + (first_line - step * first)[ray]
    with np.errstate(over="ignore"):  # a direction within 1e-308 of an axis: t = inf
        t = (line - u0) / d[ray]
    at = first + 2 * np.arange(rays) + 1
    padded = np.empty(ray.size + 2 * rays)
    padded[at - 1] = -np.inf
    padded[at + n] = np.inf
    padded[index + 2 * ray + 1] = t
    cell = line - (step[ray] < 0)  # heading down, a ray crossing line k enters cell k - 1
    return _Lines(n, first, at, padded, ray, index, t, cell)


def _count_below(q: F64, ray: Ints, lines: _Lines, guess: F64, *, strict: bool) -> Ints:
    """Per query q (of ray ``ray``): where its ray's first distance ≥ q (``strict``) or > q
    lies in ``lines.padded``, from a guess of how many lie before it, settled by exact
    comparisons (a guess is off by a rounding at most: one or two steps, for a few)."""
    c = np.fmin(np.fmax(np.ceil(guess), 0), lines.count[ray]).astype(np.intp)
    at = lines.at[ray] + c
    pad = lines.padded
    todo: Ints | slice = slice(None)
    while True:
        a, qq = at[todo], q[todo]
        back, fwd = (pad[a - 1] >= qq, pad[a] < qq) if strict else (pad[a - 1] > qq, pad[a] <= qq)
        move = fwd.astype(np.intp) - back
        moved = np.flatnonzero(move)
        if not moved.size:
            return at
        todo = moved if isinstance(todo, slice) else todo[moved]
        at[todo] += move[moved]


def ray_bounds(
    origin: tuple[float, float], du: F64, dv: F64, reach: F64, shape: tuple[int, int]
) -> tuple[Ints, Ints, F64]:
    """Per ray: its start cell (column, row) and how far it is traced (``reach``, or the
    grid's edge)."""
    (u0, v0), (width, height) = origin, shape
    i0, j0 = _start_index(u0, du), _start_index(v0, dv)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        exit_u = np.where(du != 0, (np.where(du > 0, width, 0) - u0) / du, np.inf)
        exit_v = np.where(dv != 0, (np.where(dv > 0, height, 0) - v0) / dv, np.inf)
    return i0, j0, np.minimum(reach, np.minimum(exit_u, exit_v))


def trace(
    origin: tuple[float, float], du: F64, dv: F64, reach: F64, shape: tuple[int, int]
) -> tuple[Ints, F64, Ints, Ints]:
    """Exact traversal of a batch of rays out to ``reach`` (or the grid edge).

    Returns (ray, t, col, row) for each ray's start cell and every cell it enters with t ≤ reach,
    ordered by ray then t. The cell after the grid edge is returned too (col or row out of range).

    Each ray's u-line and v-line crossings are each ascending already: they are merged by
    counting, per crossing, the other axis's crossings before it (no sort), and a crossing of
    both at once (a vertex) is one diagonal step. The same bits as sorting them all would give
    (tests/support/trace_reference.py, checked in tests/unit/test_trace_properties.py).
    """
    (u0, v0), (width, height) = origin, shape
    n = du.size
    i0, j0, limit = ray_bounds(origin, du, dv, reach, shape)
    u = _lines(u0, du, i0, cells=width, limit=limit)
    v = _lines(v0, dv, j0, cells=height, limit=limit)
    # Per u crossing, the v crossings before it (a tie comes after: the cells' order), and per
    # v crossing, the u crossings up to it, guessed from the lines' spacing along the ray.
    off_v = np.where(dv > 0, v0 - j0 - 1, j0 - v0)
    off_u = np.where(du > 0, u0 - i0 - 1, i0 - u0)
    with np.errstate(invalid="ignore", over="ignore"):
        v_at = _count_below(u.t, u.ray, v, u.t * np.abs(dv)[u.ray] + off_v[u.ray], strict=True)
        u_at = _count_below(
            v.t, v.ray, u, np.floor(v.t * np.abs(du)[v.ray] + off_u[v.ray]) + 1, strict=False
        )
    v_before = v_at - v.at[u.ray]
    u_upto = u_at - u.at[v.ray]
    # A crossing followed by another at the same t (through a vertex) is dropped: the cell
    # after both is the one the ray enters.
    drop_u = (u.padded[u.index + 2 * u.ray + 2] == u.t) | (v.padded[v_at] == u.t)
    drop_v = v.padded[v.index + 2 * v.ray + 2] == v.t
    # Where each lands: per ray, its start cell, then its crossings in t order, less the drops.
    g_u = u.index + v.first[u.ray] + v_before  # in all rays' merged crossings
    g_v = v.index + u.first[v.ray] + u_upto
    g_first = u.first + v.first
    dropped = np.sort(np.concatenate((g_u[drop_u], g_v[drop_v])))
    rays = np.arange(n)
    o_first = g_first + rays
    o_u, o_v = g_u + u.ray + 1, g_v + v.ray + 1
    if dropped.size:
        o_first -= np.searchsorted(dropped, g_first)
        keep_u, keep_v = ~drop_u, ~drop_v
        o_u = o_u[keep_u] - np.searchsorted(dropped, g_u[keep_u])
        o_v = o_v[keep_v] - np.searchsorted(dropped, g_v[keep_v])
        u_ray, u_t, u_cell, v_before = u.ray[keep_u], u.t[keep_u], u.cell[keep_u], v_before[keep_u]
        v_ray, v_t, v_cell, u_upto = v.ray[keep_v], v.t[keep_v], v.cell[keep_v], u_upto[keep_v]
    else:
        u_ray, u_t, u_cell = u.ray, u.t, u.cell
        v_ray, v_t, v_cell = v.ray, v.t, v.cell
    total = n + u.ray.size + v.ray.size - dropped.size
    su, sv = np.sign(du).astype(np.intp), np.sign(dv).astype(np.intp)
    ray = np.empty(total, dtype=np.intp)
    t = np.empty(total)
    col = np.empty(total, dtype=np.intp)
    row = np.empty(total, dtype=np.intp)
    ray[o_first], ray[o_u], ray[o_v] = rays, u_ray, v_ray
    t[o_first], t[o_u], t[o_v] = 0.0, u_t, v_t
    col[o_first], col[o_u], col[o_v] = i0, u_cell, i0[v_ray] + su[v_ray] * u_upto
    row[o_first], row[o_u], row[o_v] = j0, j0[u_ray] + sv[u_ray] * v_before, v_cell
    return ray, t, col, row


def trace_beams(
    phi: F64, reach: F64, spec: GridSpec, sinks: npt.NDArray[np.bool_]
) -> tuple[Ints, Ints, F64, Ints]:
    """Trace beams (map angles, reach each) into flat lists: (start, count, t, cell).

    Beam p owns entries start[p] .. start[p] + count[p] - 1: its start cell (t = 0), each cell it
    enters (t = where), and a last sentinel (t = +inf, the sink). Cells outside the grid or in
    the footprint are the sink index ``spec.size``. ``t`` has extra +inf padding at the end.
    """
    u0, v0 = spec.scanner_cell
    du, dv = _directions(phi, spec.resolution)
    w, h = spec.width, spec.height
    # Chunk the beams so the crossings traced at once stay bounded.
    far = np.minimum(reach, 2.0 * (w + h) * spec.resolution)
    est = np.minimum(np.abs(du) * far + 2, w + 1) + np.minimum(np.abs(dv) * far + 2, h + 1)
    bounds = [0]
    acc = 0.0
    for p, e in enumerate(est.tolist()):
        if acc + e > TRACE_CHUNK and p > bounds[-1]:
            bounds.append(p)
            acc = 0.0
        acc += e
    bounds.append(phi.size)
    parts: list[tuple[Ints, F64, Ints]] = []
    for a, b in itertools.pairwise(bounds):
        ray, t, col, row = trace((u0, v0), du[a:b], dv[a:b], reach[a:b], (w, h))
        inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
        cell = np.where(inside, col + row * w, spec.size)
        parts.append((ray + a, t, cell))
    ray = np.concatenate([p[0] for p in parts])
    t = np.concatenate([p[1] for p in parts])
    cell = np.concatenate([p[2] for p in parts])
    cell = np.where(sinks[cell], spec.size, cell)
    nb = phi.size
    count = (np.bincount(ray, minlength=nb) + 1).astype(np.intp)
    start = (np.cumsum(count) - count).astype(np.intp)
    total = int(count.sum())
    pos = np.arange(ray.size) + ray  # each real entry shifts by one sentinel per earlier beam
    t_all = np.full(total + 2, np.inf)
    t_all[pos] = t
    cell_all = np.full(total, spec.size, dtype=np.intp)
    cell_all[pos] = cell
    return start, count, t_all, cell_all


def sink_mask(spec: GridSpec) -> npt.NDArray[np.bool_]:
    """Per flat cell plus the sink (index ``size``): whether writes there must vanish."""
    return np.concatenate([spec.footprint_mask(), [True]])


def kept_beams(angles: npt.NDArray[np.floating], spec: GridSpec) -> Ints:
    """The message indices of the beams inside the spec's angle crop."""
    a = np.asarray(angles, dtype=np.float64)
    return np.flatnonzero((a >= spec.angle_min) & (a <= spec.angle_max)).astype(np.intp)


def traced_grid(
    ranges: npt.NDArray[np.floating],
    angles: npt.NDArray[np.floating],
    spec: GridSpec,
    *,
    limits: tuple[float, float, float],
) -> Cells:
    """The same grid without a table: trace only the beams that mark, only as far as they mark.

    Used without a cache, and for scans whose table would be too large to keep. Works in beam
    chunks and combines them by priority rank, so memory stays bounded for any scan.
    """
    rmin, rmax, reach = limits
    beams = kept_beams(angles, spec)
    r = np.asarray(ranges, dtype=np.float64)[beams]
    is_hit, is_no_echo = classify(r, rmin, rmax, reach)
    no_echo, hit = np.flatnonzero(is_no_echo), np.flatnonzero(is_hit)
    ne = no_echo.size
    pos = np.concatenate((no_echo, hit))
    depth = r[pos]
    depth[:ne] = np.nextafter(reach, -np.inf)
    marks_hit = np.arange(pos.size) >= ne
    phi = spec.beam_angles(np.asarray(angles)[beams[pos]])
    rank = np.zeros(spec.size + 1, dtype=np.uint8)
    sinks = sink_mask(spec)
    span = max(1, TRACE_CHUNK // (2 * (spec.width + spec.height)))
    for a in range(0, pos.size, span):
        sl = slice(a, a + span)
        start, count, _, cell = trace_beams(phi[sl], depth[sl], spec, sinks)
        marks = count - 1  # every real entry is within the beam's depth
        chunk_hit = marks_hit[sl]
        lengths = np.where(chunk_hit, marks - 1, marks)
        ends = np.cumsum(lengths)
        idx = np.repeat(start - (ends - lengths), lengths) + np.arange(int(lengths.sum()))
        cells = cell[idx]
        split = int(lengths[~chunk_hit].sum())  # no-echo beams come first within pos
        pf, fr = cells[:split], cells[split:]
        rank[pf] = np.maximum(rank[pf], PROBABLY_FREE)
        rank[fr] = np.maximum(rank[fr], FREE)
        rank[cell[(start + marks - 1)[chunk_hit]]] = OCCUPIED
    lut = np.array(by_rank(spec.values), dtype=np.int8)
    return lut[rank[: spec.size]]
