"""What every kernel takes in (read before build): one scan's arrays and range limits, and the
same scan made ready for mapping by :func:`prepare`, which all of them call first. The plain
kernel (:func:`~mapper_service.grid.build_grid`), the moving robot's
(:func:`~mapper_service.deskew.build_deskewed`) and the memory's obstacles
(:func:`~mapper_service.motion.end_points`) then agree on which readings count.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from mapper_service.footprint import drop_inside
from mapper_service.grid.classify import Mask, classify
from mapper_service.grid.spec import F64, GridSpec, effective_limits

__all__ = ["Beams", "ScanInput", "ScanLike", "prepare"]

Floats = npt.NDArray[np.floating[Any]]


class ScanLike(Protocol):
    """What the kernel needs of one scan: a :class:`~common.messages.Scan`, or a
    :class:`ScanInput`."""

    @property
    def ranges(self) -> Floats: ...
    @property
    def angles(self) -> Floats: ...
    @property
    def range_min(self) -> float: ...
    @property
    def range_max(self) -> float: ...


@dataclass(frozen=True, slots=True)
class ScanInput:
    """A scan's arrays and limits, without the rest of a message."""

    ranges: Floats
    angles: Floats
    range_min: float
    range_max: float


@dataclass(frozen=True, slots=True)
class Beams:
    """A scan ready to map on one grid: the limits clipped to the grid's (hits are
    ``rmin ≤ r < rmax``; no-echo beams mark out to ``reach``), and the readings that end on the
    robot itself (the spec's footprint) turned into no data."""

    ranges: Floats
    angles: Floats
    rmin: float
    rmax: float
    reach: float
    # every beam's (ranges, hit, no_echo), once the first classify() made them (read-only)
    _classes: list[tuple[F64, Mask, Mask]] = field(
        default_factory=list, init=False, repr=False, compare=False
    )

    @property
    def depth(self) -> float:
        """How far any beam's cells go: a table traced this deep serves the scan."""
        return max(self.rmax, self.reach)

    def classify(self, beams: npt.NDArray[np.intp] | None = None) -> tuple[F64, Mask, Mask]:
        """(ranges, hit, no_echo) of the ``beams`` given (all by default), as float64. The scan
        is classified once, at the first call: the kernel and the memory share it (the arrays
        of all beams are read-only; those of some beams are the caller's own)."""
        if not self._classes:
            r: F64 = self.ranges.astype(np.float64)
            hit, no_echo = classify(r, self.rmin, self.rmax, self.reach)
            for a in (r, hit, no_echo):
                a.flags.writeable = False
            self._classes.append((r, hit, no_echo))
        r, hit, no_echo = self._classes[0]
        if beams is None:
            return r, hit, no_echo
        return r[beams], hit[beams], no_echo[beams]


def prepare(scan: ScanLike, spec: GridSpec) -> Beams:
    """``scan`` made ready for ``spec``'s grid; ValueError unless it has one angle per range."""
    ranges, angles = np.asarray(scan.ranges), np.asarray(scan.angles)
    if ranges.shape != angles.shape or ranges.ndim != 1:
        msg = f"{ranges.shape} ranges for {angles.shape} angles"
        raise ValueError(msg)
    rmin, rmax, reach = effective_limits(scan.range_min, scan.range_max, spec)
    ranges = drop_inside(ranges, angles, spec, rmax)  # the robot seen: no data
    return Beams(ranges, angles, rmin, rmax, reach)
