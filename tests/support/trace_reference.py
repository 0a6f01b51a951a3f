"""The exact traversal as it was first written (a lexsort of every crossing by ray and
distance), kept as the reference the fast :func:`mapper_service.grid.traversal.trace` must
equal bit for bit (tests/unit/test_trace_properties.py, bench/bench_startup.py)."""

from __future__ import annotations

import numpy as np

from mapper_service.grid.spec import F64, Ints
from mapper_service.grid.traversal import ray_bounds


def _axis_crossings(
    u0: float, d: F64, i0: Ints, *, cells: int, limit: F64, axis: int
) -> tuple[Ints, F64, Ints]:
    """Every grid line each ray crosses with t ≤ limit: (ray, t, axis), unsorted."""
    ahead = np.where(d > 0, cells - i0, np.where(d < 0, i0 + 1, 0))  # lines up to the edge
    n = np.minimum(ahead, np.ceil(np.abs(d) * limit) + 1).astype(np.intp)
    ray = np.repeat(np.arange(d.size), n)
    j = np.arange(ray.size) - np.repeat(np.cumsum(n) - n, n)
    dr = d[ray]
    line = np.where(dr > 0, i0[ray] + 1 + j, i0[ray] - j)
    with np.errstate(over="ignore"):  # a direction within 1e-308 of an axis: t = inf
        t = (line - u0) / dr
    keep = t <= limit[ray]
    return ray[keep], t[keep], np.full(int(keep.sum()), axis, dtype=np.intp)


def reference_trace(
    origin: tuple[float, float], du: F64, dv: F64, reach: F64, shape: tuple[int, int]
) -> tuple[Ints, F64, Ints, Ints]:
    """(ray, t, col, row): each ray's start cell, then every cell it enters with t ≤ reach,
    ordered by ray then t (the contract of :func:`~mapper_service.grid.traversal.trace`)."""
    (u0, v0), (width, height) = origin, shape
    n = du.size
    i0, j0, limit = ray_bounds(origin, du, dv, reach, shape)
    ru, tu, au = _axis_crossings(u0, du, i0, cells=width, limit=limit, axis=0)
    rv, tv, av = _axis_crossings(v0, dv, j0, cells=height, limit=limit, axis=1)
    ray = np.concatenate([ru, rv])
    t = np.concatenate([tu, tv])
    ax = np.concatenate([au, av])
    order = np.lexsort((t, ray))
    ray, t, ax = ray[order], t[order], ax[order]
    # Cell index after each crossing: start + signed count of crossings so far, per ray.
    step_u = np.where(ax == 0, np.sign(du[ray]), 0).astype(np.intp)
    step_v = np.where(ax == 1, np.sign(dv[ray]), 0).astype(np.intp)
    per_ray = np.bincount(ray, minlength=n)
    first = np.cumsum(per_ray) - per_ray
    cu = np.cumsum(step_u)
    cv = np.cumsum(step_v)
    before_u = np.concatenate([[0], cu])[first]
    before_v = np.concatenate([[0], cv])[first]
    col = i0[ray] + cu - before_u[ray]
    row = j0[ray] + cv - before_v[ray]
    # Simultaneous crossings (through a vertex) are one diagonal step: keep the last of a tie.
    last = np.ones(ray.size, dtype=bool)
    last[:-1] = (ray[1:] != ray[:-1]) | (t[1:] != t[:-1])
    ray, t, col, row = ray[last], t[last], col[last], row[last]
    # Prepend each ray's start cell (t = 0).
    rays = np.arange(n)
    ray = np.concatenate([rays, ray])
    t = np.concatenate([np.zeros(n), t])
    col = np.concatenate([i0, col])
    row = np.concatenate([j0, row])
    order = np.argsort(ray, kind="stable")
    return ray[order], t[order], col[order], row[order]
