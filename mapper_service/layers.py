"""The layers stage (see :data:`mapper_service.core.STAGES`): what is drawn over the fused grid
of the scans, one :class:`Layer` after another, as nav2's ``LayeredCostmap`` runs its layers.

A layer says which outputs it feeds (:data:`Output`: the local map ``grid``, its ``age`` layer,
the ``costmap``) and has two moments:

- :meth:`Layer.update`, for each mapped scan, before its grid goes out: it sees the scan
  (:class:`Mapped`: the grid so far, the scan prepared for its scanner, where the odometry
  placed it) and may change the grid or add its age layer;
- :meth:`Layer.make`, for a published grid, after it went out: an output of its own made from
  the grid (the costmap), called only by an output that has a listener, at most once per grid
  (the core hands it over lazily, :attr:`mapper_service.core.Publish.costmap`), so it never
  delays the local map and costs nothing while nobody subscribes.

Adding a layer: a class with ``name``, ``feeds``, ``update``, ``make`` and ``status`` (in a
module of its own, or beside what it draws, as these are) and one line in :func:`layers_of`.
A new output it feeds needs its key in common/keys.py and its put in the service.

Today's layers, in the order they run:

- **footprint** (``--footprint``, :class:`~mapper_service.footprint.FootprintLayer`): feeds the
  grid: the robot's own cells are never marked (unknown) and a reading that ends on the robot
  is no data. It declares what it does; the kernel does it, inside its one pass over the scan
  (the traversal tables send the footprint's cells to their sink index, and ``prepare`` drops
  the end points inside it): re-marking the cells after the kernel would cost a pass per scan
  and, for the end points, could not give the same cells (a beam dropped before tracing marks
  nothing; one traced and then unmarked could leave its free cells), so the pinned grid hashes
  would change. Its ``update`` changes nothing.
- **memory** (``--memory``, :class:`MemoryLayer`): feeds the grid (remembered cells filled in)
  and the age layer.
- **costmap** (``--inflation-radius``, :class:`~mapper_service.costmap.CostmapLayer`): feeds
  the costmap, made by :meth:`Layer.make` from each published grid.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, Protocol

from common.messages import Grid
from mapper_service.config import MapperSettings
from mapper_service.costmap import CostmapLayer
from mapper_service.deskew import Directions
from mapper_service.footprint import FootprintLayer
from mapper_service.grid import Cells, GridSpec
from mapper_service.grid.scan import Beams
from mapper_service.memory import Ages, Memory
from mapper_service.motion import ScanMotion, end_points

__all__ = ["Layer", "Mapped", "MemoryLayer", "Output", "layers_of"]

Output = Literal["grid", "age", "costmap"]  # what a layer can feed


@dataclass(slots=True)
class Mapped:
    """One scan's grid on its way through the layers: ``data`` (the fused grid so far) and
    ``age`` (its age layer, None until a layer makes one) change; the rest is what the layers
    read: the scan stamped ``stamp_ns``, prepared (``ready``) for its scanner's ``spec``, and
    where the odometry placed it."""

    data: Cells
    stamp_ns: int
    ready: Beams
    spec: GridSpec
    placed: ScanMotion
    age: Ages | None = None
    uncorrected: bool = False  # taken moving, mapped as if still (the correction not ready)


class Layer(Protocol):
    """One layer over the fused grid."""

    name: str
    feeds: tuple[Output, ...]

    def update(self, mapped: Mapped) -> None:
        """Change ``mapped`` (its grid, its age layer) for this scan, before its grid goes
        out."""
        ...

    def make(self, grid: Grid) -> Grid | None:
        """Its own output of the published ``grid`` (None: it makes none), when asked."""
        ...

    def status(self) -> dict[str, Any]:
        """Its MapperStatus fields (any thread)."""
        ...


class MemoryLayer:
    """``--memory SECONDS``: what the scan cannot see, remembered (mapper_service/memory.py).
    Needs the scan's odometry pose: a scan without one passes as the scan made it; one held at
    the last pose (past the odometry's horizon), or taken moving and mapped uncorrected (the
    first moving scans, while the correction's table is built), is filled from memory by its
    pose but adds nothing to it (its own cells may be misplaced)."""

    name = "memory"
    feeds: tuple[Output, ...] = ("grid", "age")

    def __init__(self, spec: GridSpec, seconds: float) -> None:
        self._memory = Memory(spec, seconds)
        self._directions = Directions()  # the beams' nominal directions, per scanner
        self._lock = threading.Lock()
        self._cells = 0
        self._points = 0

    def update(self, mapped: Mapped) -> None:
        placed = mapped.placed
        if placed.pose is None:
            return
        hits = end_points(mapped.ready, mapped.spec, placed.beams, self._directions)
        memory = self._memory
        learn = placed.fresh and not mapped.uncorrected
        out = memory.apply(
            mapped.data, placed.pose, mapped.stamp_ns, hits, placed.frame_id, learn=learn
        )
        mapped.data, mapped.age = out.data, out.age
        with self._lock:
            self._cells, self._points = out.remembered, memory.points

    def make(self, grid: Grid) -> None:
        return None

    def status(self) -> dict[str, Any]:
        with self._lock:
            return {
                "memory_cells": self._cells,
                "memory_points": self._points,
                "memory_kernel": self._memory.kernel,
            }


def layers_of(settings: MapperSettings, stopwatch: Callable[[], int]) -> tuple[Layer, ...]:
    """The layers ``settings`` ask for, in the order they run (``stopwatch``: the core's, for
    a layer that times itself)."""
    spec = settings.spec
    layers: list[Layer] = []
    if spec.footprint is not None:
        layers.append(FootprintLayer(spec.footprint))
    if settings.memory > 0:
        layers.append(MemoryLayer(spec, settings.memory))
    if settings.inflation is not None:
        layers.append(CostmapLayer(settings.inflation, spec, stopwatch))
    return tuple(layers)
