"""Scan clean-up before mapping: the shadow (veiling) filter and laser_filters' speckle filter.
Pure NumPy; a dropped reading becomes NaN (no data), never +inf (no echo), so the grid neither
marks it nor frees the cells along it.

**Shadows.** At a depth edge the URG's spot falls partly on the near and partly on the far
surface, and the scanner reports a range in between: a *mixed pixel*, a ghost in the free space
between the two. Both modes call a pair of neighbouring readings a *depth jump* when the line
from one to the other lies within ``angle`` of either's beam (laser_filters' ``min_angle`` =
``angle``, ``max_angle`` = 180° − ``angle``).

``edges`` (the default) drops only a reading that lies *between two depth layers* and continues
no surface: it is farther than one neighbour across a jump and, on its other side, either nearer
than the next across a jump the same way (near < it < far) or beside no data; and it is not the
end of a steep straight run (the two readings beyond it on one side, with it, jump the same way
twice and lie on one straight line to within the range noise). A wall seen at a grazing angle is
such a run, however steep, and stays; a mixed pixel is alone between a near and a far surface
and goes. Straightness is tested on inverse ranges, in which a line is exact (1/r = A cos θ +
B sin θ): the residual of three readings against the tolerance the scanner's range noise
(``noise`` of the range, at least ``noise_floor``; the URG-04LX's ±3 %, ±30 mm) allows them.

``laser_filters`` is its ScanShadowsFilter reading for reading: for each reading i and each
neighbour j up to ``window`` beams away, if the pair jumps, i starts a shadow, and every reading
up to ``neighbors`` beams from i that is *farther* than i is dropped (i itself stays:
``remove_shadow_start_point`` false). With the defaults (10°, window 1, neighbours 1) a depth
edge loses its mixed pixel and the first far reading past it, and a grazing wall (every pair of
it a jump) loses most of its readings. ``window`` and ``neighbors`` are this mode's only.

**Speckle** (laser_filters' LaserScanSpeckleFilter, distance mode): a run of ``window``
consecutive readings is valid when none is NaN and each is within ``max_range_difference`` of
the run's first; a reading stays if some valid run holds it, or if it is beyond ``max_range``
(far readings are spread apart and never judged; no echo is +inf, beyond any limit). The rest
are isolated returns and go.

Order: shadows first (they make the edges), then speckles (what is left isolated). Each
filter counts what it dropped.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from common.messages import Scan

F64 = npt.NDArray[np.float64]
Mask = npt.NDArray[np.bool_]
_ANGLE_SETS = 8  # angle sets whose trigonometry is kept
SHADOW_MODES = ("edges", "laser_filters")


@dataclass(frozen=True, slots=True)
class ShadowTrig:
    """A scan's angles' trigonometry, which rarely changes (:class:`ScanFilters` keeps it):
    per neighbour offset y, cos and |sin| / tan(angle) of the angle between beams i and i + y;
    and for the edges mode's straightness test, sin(a[i+1] − a[i]) and sin(a[i+2] − a[i])."""

    pairs: list[tuple[F64, F64]]
    sin1: F64
    sin2: F64


@dataclass(frozen=True, slots=True, kw_only=True)
class ShadowFilter:
    angle: float = 10.0  # degrees, 0 < angle < 90: a pair this near a beam is a depth jump
    window: int = 1  # laser_filters mode: neighbours looked at on each side
    neighbors: int = 1  # laser_filters mode: beams each side dropped if farther than a start
    mode: str = "edges"  # or "laser_filters" (SHADOW_MODES)
    noise: float = 0.03  # edges mode: range noise, a fraction of the range ...
    noise_floor: float = 0.03  # ... and at least this (m): the URG-04LX's ±3 %, ±30 mm

    def __post_init__(self) -> None:
        if self.mode not in SHADOW_MODES:
            msg = f"shadow mode {self.mode!r}: want one of {', '.join(SHADOW_MODES)}"
            raise ValueError(msg)
        if not (self.noise >= 0 and self.noise_floor >= 0):
            msg = f"shadow noise {self.noise}, floor {self.noise_floor}: want 0 or more"
            raise ValueError(msg)
        if not 0 < self.angle < 90:
            msg = f"shadow angle {self.angle!r}: want more than 0 and less than 90 degrees"
            raise ValueError(msg)
        if self.window < 1 or self.neighbors < 0:
            msg = f"shadow window {self.window} (≥ 1), neighbours {self.neighbors} (≥ 0)"
            raise ValueError(msg)

    def trig(self, a: F64) -> ShadowTrig:
        """The trigonometry of angles ``a`` (float64) that :meth:`drops` needs."""
        tan = math.tan(math.radians(self.angle))
        out = []
        for y in range(1, max(min(self.window if self.laser_filters else 1, a.size - 1), 0) + 1):
            d = a[y:] - a[:-y]
            out.append((np.cos(d), np.abs(np.sin(d)) / tan))
        return ShadowTrig(out, np.sin(a[1:] - a[:-1]), np.sin(a[2:] - a[:-2]))

    @property
    def laser_filters(self) -> bool:
        return self.mode == "laser_filters"

    def drops(self, r: F64, a: F64, trig: ShadowTrig | None = None) -> Mask:
        """Which readings go (``r`` ranges, ``a`` their angles, both float64)."""
        # Echoes only: no echo (±inf) as NaN, which fails every comparison, so a pair with one
        # never jumps and such a reading is never dropped (NaN is no data already); and NaN
        # arithmetic does not warn, as inf − inf would.
        r0 = r.copy()
        r0[np.isinf(r)] = np.nan
        t = trig if trig is not None else self.trig(a)
        if self.laser_filters:
            return self._laser_filters(r0, t.pairs)
        return self._edges(r0, t)

    def _edges(self, r0: F64, t: ShadowTrig) -> Mask:
        """The edges mode (module docstring): mixed pixels between two depth layers."""
        n = r0.size
        drop = np.zeros(n, dtype=bool)
        if n < 3:
            return drop
        (c, s), s1, s2 = t.pairs[0], t.sin1, t.sin2
        ri, rj = r0[:-1], r0[1:]
        # pair (p, p+1) jumps when the nearer reading would start a shadow in laser_filters'
        # test (the line from it to the farther lies within the angle of its own beam)
        up = rj > ri  # the pair's second reading is the farther
        jump = np.where(up, rj * s < np.abs(ri - rj * c), ri * s < np.abs(rj - ri * c))
        data = ~np.isnan(r0)
        # between: farther than the left across a jump, and nearer than the right across one
        # (or the mirror); or farther than one neighbour across a jump with no data beyond it
        same = up[:-1] == up[1:]
        between = jump[:-1] & jump[1:] & same
        between |= jump[:-1] & up[:-1] & ~data[2:]
        between |= jump[1:] & ~up[1:] & ~data[:-2]
        # straight: readings p, p+1, p+2 on one line within the noise (inverse ranges: a line
        # is 1/r = A cos θ + B sin θ; the residual is p+2's against the line of the other two)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = 1.0 / r0
            tol = np.maximum(self.noise_floor, self.noise * r0) * u * u
            sab, sbc, sac = s1[:-1], s1[1:], s2
            res = (u[:-2] * sbc - u[1:-1] * sac + u[2:] * sab) / sab
            bound = tol[:-2] * np.abs(sbc / sab) + tol[1:-1] * np.abs(sac / sab) + tol[2:]
            run = jump[:-1] & jump[1:] & same & (np.abs(res) <= bound)  # steep straight run
        # a reading ends a run on its left (p = i - 2) or on its right (p = i)
        ends = np.zeros(n, dtype=bool)
        ends[2:] |= run
        ends[:-2] |= run
        drop[1:-1] = between & ~ends[1:-1]
        return drop

    def _laser_filters(self, r0: F64, pairs: list[tuple[F64, F64]]) -> Mask:
        """laser_filters' ScanShadowsFilter, reading for reading (module docstring)."""
        n = r0.size
        start = np.zeros(n, dtype=bool)
        for y, (c, s) in enumerate(pairs, start=1):
            ri, rj = r0[:-y], r0[y:]
            # i's line to j against i's beam: across rj·|sin|, along ri − rj·cos (and the
            # mirror for j's line to i); a shadow when the line is within the angle of the beam
            start[:-y] |= rj * s < np.abs(ri - rj * c)
            start[y:] |= ri * s < np.abs(rj - ri * c)
        drop = np.zeros(n, dtype=bool)
        for o in range(1, min(self.neighbors, n - 1) + 1):
            drop[o:] |= start[:-o] & (r0[o:] > r0[:-o])  # farther, o beams on
            drop[:-o] |= start[o:] & (r0[:-o] > r0[o:])  # farther, o beams back
        return drop


@dataclass(frozen=True, slots=True, kw_only=True)
class SpeckleFilter:
    max_range_difference: float = 0.4  # metres between a run's readings and its first
    window: int = 4  # readings in a run
    max_range: float = 2.0  # readings beyond this (m) are never dropped

    def __post_init__(self) -> None:
        if not (self.max_range_difference > 0 and self.max_range > 0):
            msg = "speckle range difference and max range must be more than 0 m"
            raise ValueError(msg)
        if self.window < 1:
            msg = f"speckle window {self.window}: want at least 1 reading"
            raise ValueError(msg)

    def drops(self, r: F64) -> Mask:
        n, w = r.size, self.window
        nan = np.isnan(r)
        keep = nan | (r > self.max_range)
        if n < w:
            return ~keep
        runs = n - w + 1
        # ±inf as huge numbers: inf next to inf is "equal" (laser_filters: NaN > d is false),
        # next to a number it is not; NaN fails every comparison, so its runs are invalid
        rf = np.minimum(np.maximum(r, -1e300), 1e300)
        first = rf[:runs]
        valid = ~nan[:runs]
        for k in range(1, w):
            valid &= np.abs(rf[k : k + runs] - first) <= self.max_range_difference
        for k in range(w):
            keep[k : k + runs] |= valid
        out: Mask = ~keep
        return out


@dataclass(slots=True)
class ScanFilters:
    """The filters the mapper runs on every scan, and how many readings each dropped."""

    shadow: ShadowFilter | None = None
    speckle: SpeckleFilter | None = None
    shadow_dropped: int = 0
    speckle_dropped: int = 0
    # The shadow filter's trigonometry per angle set (a few: one per scanner, as a rule).
    _trig: dict[bytes, ShadowTrig] = dataclasses.field(default_factory=dict)

    def status(self) -> dict[str, Any]:
        """Its MapperStatus fields."""
        return {"shadow_dropped": self.shadow_dropped, "speckle_dropped": self.speckle_dropped}

    @property
    def active(self) -> bool:
        return self.shadow is not None or self.speckle is not None

    def apply(self, scan: Scan) -> Scan:
        """The scan with its dropped readings NaN (the same scan when nothing goes)."""
        if not self.active or scan.ranges.size == 0:
            return scan
        r = scan.ranges.astype(np.float64)  # (float32 → float64 → float32 is exact)
        before = self.shadow_dropped + self.speckle_dropped
        if self.shadow is not None:
            angles = scan.angles.astype(np.float64)
            if (trig := self._trig.get(key := scan.angles.tobytes())) is None:
                if len(self._trig) >= _ANGLE_SETS:
                    self._trig.clear()
                trig = self._trig[key] = self.shadow.trig(angles)
            gone = self.shadow.drops(r, angles, trig)
            if k := int(np.count_nonzero(gone)):
                self.shadow_dropped += k
                r[gone] = np.nan
        if self.speckle is not None:
            gone = self.speckle.drops(r)
            if k := int(np.count_nonzero(gone)):
                self.speckle_dropped += k
                r[gone] = np.nan
        if self.shadow_dropped + self.speckle_dropped == before:
            return scan
        return dataclasses.replace(scan, ranges=r.astype(np.float32))
