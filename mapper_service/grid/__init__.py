"""The grid kernel: one laser scan in, one occupancy grid out. Pure NumPy: no Zenoh, no clock,
no logging, no globals.

Read it in this order:

1. :mod:`~mapper_service.grid.spec`: what shapes a grid (:class:`GridSpec`) and the cell-unit
   geometry; every check on a spec lives there.
2. :mod:`~mapper_service.grid.classify`: which beams hit, which have no echo, and the priority
   rule (occupied > free > probably free > unknown, whatever the beams' order).
3. :mod:`~mapper_service.grid.traversal`: the exact traversal (Amanatides & Woo), and the grid
   it defines. This is the kernel's definition.
4. :mod:`~mapper_service.grid.tables`: the accelerator. Each beam's cell list, traced once per
   angle set and geometry, with the union of each group of adjacent beams.
5. :mod:`~mapper_service.grid.cache`: which tables are kept, under a memory budget.
6. :mod:`~mapper_service.grid.scan`: what a kernel takes in (a scan's arrays and limits), and
   :func:`~mapper_service.grid.scan.prepare`, the checks and clipping every kernel starts with.
7. :mod:`~mapper_service.grid.build`: :func:`build_grid`, one scan through its table (or traced,
   when there is none); the same bytes either way.
"""

from mapper_service.grid.build import build_grid
from mapper_service.grid.cache import TraversalCache
from mapper_service.grid.scan import ScanInput, ScanLike
from mapper_service.grid.spec import F64, Cells, GridSpec, Ints, effective_limits

__all__ = [
    "F64",
    "Cells",
    "GridSpec",
    "Ints",
    "ScanInput",
    "ScanLike",
    "TraversalCache",
    "build_grid",
    "effective_limits",
]
