"""Scanners, one grid: each scanner's newest scan mapped from its own mount pose, the results
combined by the kernel's priority rule (occupied > free > probably free > unknown). One scanner
is a fusion of one, so the mapper has a single way to map. Pure NumPy, like the kernel: no
Zenoh, no clock, no logging.

How: every source runs the kernel (:func:`~mapper_service.deskew.build_deskewed`: the
ordinary :func:`~mapper_service.grid.build_grid` when the robot is still) with its own
:class:`~mapper_service.grid.GridSpec` (the shared grid, its own mount) and its own traversal
cache. With several sources the kernel writes each cell's priority rank (0..3) as its
value, so combining sources is one ``np.maximum`` per extra source, and one byte look-up table
turns the winners back into the grid's values. A lone source writes the grid's own values. A
source's output is kept until its next scan, so a grid made on one scanner's scan maps that
scan alone and reuses the others' (their newest scan has not changed): one kernel call per
grid, whatever the number of scanners.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from common.keys import scanner_name
from common.messages import CellValues
from common.pose import Pose
from mapper_service.deskew import BeamMotion, FanCache, FanMaker, build_deskewed
from mapper_service.grid import Cells, GridSpec, TraversalCache
from mapper_service.grid.classify import RANKS, by_rank
from mapper_service.grid.scan import Beams, ScanLike
from mapper_service.grid.tables import TableMaker

__all__ = ["Fusion", "ScannerMount", "build_fused", "source_spec"]

Bytes = npt.NDArray[np.uint8]


@dataclass(frozen=True, slots=True)
class ScannerMount:
    """One named scanner and its pose on the robot (in the grid's frame)."""

    name: str
    pose: Pose = dataclasses.field(default_factory=Pose)
    frame_id: str = ""  # the scanner's frame (the static transform's child); "" → NAME_laser

    def __post_init__(self) -> None:
        scanner_name(self.name)

    @property
    def frame(self) -> str:
        return self.frame_id or f"{self.name}_laser"


def source_spec(spec: GridSpec, mount: ScannerMount) -> GridSpec:
    """The grid ``spec`` with ``mount``'s pose (raises ValueError if it is off the grid)."""
    return dataclasses.replace(spec, mount=mount.pose)


def _decoding(values: CellValues) -> bytes:
    """The byte table from a rank (0..3, :data:`~mapper_service.grid.classify.RANKS`) back to
    the grid's value (as a byte)."""
    return bytes([v & 0xFF for v in by_rank(values)] + [0] * 252)


class Fusion:
    """The fused grid of named scanners: give it each scan as it comes (:meth:`update`), drop
    a scanner gone stale (:meth:`drop`), and take the grid of what it holds (:meth:`grid`).

    Each scanner has its own traversal cache and keeps its last kernel output, so a grid costs
    one kernel call (the scanner whose scan is new) plus, with several, one ``np.maximum`` per
    other scanner held and one decoding pass. Not thread-safe: the mapping thread owns it.

    Without ``mounts``, the fusion of one: the unnamed scanner ``""`` at ``spec.mount``. Each
    scanner's cache keeps ``cache_size`` tables (default: 16 for one scanner, 4 each for more),
    built on ``builder``'s thread if given, pausing at ``pause`` between stages, or by ``make``
    (see :class:`~mapper_service.grid.TraversalCache`); so is each scanner's fan table for
    scans taken moving, by ``make_fan`` if given (:class:`~mapper_service.deskew.FanCache`).
    """

    def __init__(
        self,
        spec: GridSpec,
        mounts: Iterable[ScannerMount] = (),
        *,
        cache_size: int | None = None,
        builder: Executor | None = None,
        pause: Callable[[], None] | None = None,
        make: TableMaker | None = None,
        make_fan: FanMaker | None = None,
    ) -> None:
        self.spec = spec
        self.mounts = {m.name: m.pose for m in mounts} or {"": spec.mount}
        lone = len(self.mounts) == 1
        self._decode = None if lone else _decoding(spec.values)
        kernel = spec if lone else dataclasses.replace(spec, values=RANKS)
        self._specs = {n: dataclasses.replace(kernel, mount=p) for n, p in self.mounts.items()}
        # One scanner's memory budget, shared: N scanners' tables take no more than one's.
        default = TraversalCache()
        budget = default.max_bytes / len(self.mounts)
        size = cache_size or (default.maxsize if lone else 4)
        self.caches = {
            n: TraversalCache(
                maxsize=size, max_bytes=budget, builder=builder, pause=pause, make=make
            )
            for n in self.mounts
        }
        # (for scans taken moving: with a builder, built there too, the scans meanwhile
        # mapped uncorrected)
        self.fans = {n: FanCache(maxsize=1, builder=builder, make=make_fan) for n in self.mounts}
        self._held: dict[str, Bytes] = {}
        self._out = np.empty(spec.size, dtype=np.uint8)  # scratch for the combined ranks
        self._fresh = False  # the lone scanner's output not yet handed out by grid()

    @property
    def held(self) -> tuple[str, ...]:
        """The scanners whose newest scan is in the grid, in declaration order."""
        return tuple(n for n in self.mounts if n in self._held)

    def cached(self, name: str, scan: ScanLike) -> bool:
        """Whether scanner ``name``'s traversal table for this scan is built (see
        :meth:`~mapper_service.grid.TraversalCache.cached`)."""
        return self.caches[name].cached(
            scan.angles, scan.range_min, scan.range_max, self._specs[name]
        )

    def spec_of(self, name: str) -> GridSpec:
        """Scanner ``name``'s grid spec: the shared grid with its mount."""
        return self._specs[name]

    def update(
        self,
        name: str,
        scan: ScanLike,
        *,
        motion: BeamMotion | None = None,
        ready: Beams | None = None,
    ) -> None:
        """Map scanner ``name``'s new scan (replacing its previous one); with ``motion``, each
        beam from the robot's pose at its own time (mapper_service/deskew.py); ``ready``: the
        scan already prepared for :meth:`spec_of` ``(name)``."""
        out = build_deskewed(
            scan,
            self._specs[name],
            motion=motion,
            fans=self.fans[name],
            cache=self.caches[name],
            ready=ready,
        )
        self._held[name] = out.view(np.uint8)
        self._fresh = True

    def fuse(
        self,
        name: str,
        scan: ScanLike,
        *,
        motion: BeamMotion | None,
        ready: Beams | None,
        again: Iterable[tuple[str, ScanLike, BeamMotion]] = (),
    ) -> Cells:
        """(The fuse stage) the grid with scanner ``name``'s new scan (see :meth:`update`) and
        the held scans of ``again`` placed anew (the robot moved since they were placed)."""
        self.update(name, scan, motion=motion, ready=ready)
        for other, held, beams in again:
            self.update(other, held, motion=beams)
        return self.grid()

    def drop(self, name: str) -> None:
        """Leave scanner ``name`` out of the grid until its next scan."""
        self._held.pop(name, None)

    def grid(self) -> Cells:
        """The grid of every scan held (all unknown if none): a fresh int8 array."""
        held = [self._held[n] for n in self.held]
        if not held:
            return np.full(self.spec.size, self.spec.values.unknown, dtype=np.int8)
        if self._decode is None:  # a lone scanner's output is already in the grid's values
            grid = held[0].view(np.int8)
            fresh, self._fresh = self._fresh, False  # hand the kernel's own array out once
            return grid if fresh else grid.copy()
        out = self._out
        if len(held) == 1:
            np.copyto(out, held[0])
        else:
            np.maximum(held[0], held[1], out=out)
            for h in held[2:]:
                np.maximum(out, h, out=out)
        return np.frombuffer(out.tobytes().translate(self._decode), dtype=np.int8).copy()


def build_fused(
    spec: GridSpec,
    scans: Mapping[ScannerMount, ScanLike] | Sequence[tuple[ScannerMount, ScanLike]],
) -> Cells:
    """The fused grid of these scans, each from its scanner's mount: a pure function (traces
    afresh; :class:`Fusion` keeps caches and outputs between scans)."""
    pairs = list(scans.items()) if isinstance(scans, Mapping) else list(scans)
    fusion = Fusion(spec, [m for m, _ in pairs], cache_size=1)
    for m, s in pairs:
        fusion.update(m.name, s)
    return fusion.grid()
