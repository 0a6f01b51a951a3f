"""The layers stage (see :data:`mapper_service.core.STAGES`): what is drawn over the fused grid
of the scans, one :class:`Layer` after another, as nav2's ``LayeredCostmap`` runs its layers.

A layer sees each mapped scan (:class:`Mapped`: the grid so far, the scan prepared for its
scanner, where the odometry placed it) and may change the grid or add to what goes out; it says
which outputs it feeds (:data:`Output`), and reports its own status fields. Adding one is a new
class here (or a module of its own) and one line in :func:`layers_of`.

Where each of today's layers lives:

- **memory** (``--memory``, :class:`MemoryLayer`): feeds the grid (remembered cells filled in)
  and the age layer; here.
- **footprint** (``--footprint``): the robot's own cells are part of the grid's spec; the kernel
  applies it (a reading that ends on the robot is no data, its cells are never marked), so it
  costs nothing per scan: not a layer of this list.
- **costmap** (``--inflation-radius``): expensive and optional, so it is made from each
  published grid on the output side (:mod:`mapper_service.costmap_out`), only while someone
  subscribes to it, and never delays the local map.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any, Literal, Protocol

from mapper_service.config import MapperSettings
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


class Layer(Protocol):
    """One layer over the fused grid."""

    name: str
    feeds: tuple[Output, ...]

    def update(self, mapped: Mapped) -> None:
        """Change ``mapped`` (its grid, its age layer) for this scan."""
        ...

    def status(self) -> dict[str, Any]:
        """Its MapperStatus fields (any thread)."""
        ...


class MemoryLayer:
    """``--memory SECONDS``: what the scan cannot see, remembered (mapper_service/memory.py).
    Needs the scan's odometry pose: a scan without one passes as the scan made it."""

    name = "memory"
    feeds: tuple[Output, ...] = ("grid", "age")

    def __init__(self, spec: GridSpec, seconds: float) -> None:
        self._memory = Memory(spec, seconds)
        self._lock = threading.Lock()
        self._cells = 0
        self._points = 0

    def update(self, mapped: Mapped) -> None:
        placed = mapped.placed
        if placed.pose is None:
            return
        hits = end_points(mapped.ready, mapped.spec, placed.beams)
        memory = self._memory
        out = memory.apply(mapped.data, placed.pose, mapped.stamp_ns, hits, placed.frame_id)
        mapped.data, mapped.age = out.data, out.age
        with self._lock:
            self._cells, self._points = out.remembered, memory.points

    def status(self) -> dict[str, Any]:
        with self._lock:
            return {"memory_cells": self._cells, "memory_points": self._points}


def layers_of(settings: MapperSettings) -> tuple[Layer, ...]:
    """The layers ``settings`` ask for, in the order they run."""
    layers: list[Layer] = []
    if settings.memory > 0:
        layers.append(MemoryLayer(settings.spec, settings.memory))
    return tuple(layers)
