"""Scanner geometry as reported by PP: never hard-coded, so any SCIP 2.0 URG works."""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from scanner_service.errors import DeviceFault
from scanner_service.scip.commands import MAX_STEP

# The models with no intensities, by the start of PP's MODL: the URG-04LX family (the classic
# and the UG01). The driver never sends them ME, which one report has leave a URG-04LX silent
# until power-cycled (docs/scip.md §5.2, §5.4). Any other model is asked, and a refusal read.
NO_INTENSITY = ("URG-04LX",)


@dataclass(frozen=True, slots=True)
class Geometry:
    model: str
    dmin: int  # mm
    dmax: int  # mm
    ares: int  # steps per full turn
    amin: int  # first valid step
    amax: int  # last valid step
    afrt: int  # step pointing straight ahead (0 rad)
    rpm: int

    @classmethod
    def from_pp(cls, fields: Mapping[str, str]) -> Geometry:
        """The geometry a PP reply describes; :class:`DeviceFault` if no scanner could be it."""
        try:
            g = cls(
                model=fields.get("MODL", ""),
                **{
                    k.lower(): int(fields[k].split("[", 1)[0])
                    for k in ("DMIN", "DMAX", "ARES", "AMIN", "AMAX", "AFRT")
                },
                rpm=int(fields["SCAN"].split("[", 1)[0]),
            )
        except (KeyError, ValueError) as e:
            msg = f"PP reply lacks a usable parameter: {e}"
            raise DeviceFault(msg) from None
        if (problem := g._impossible()) is not None:
            msg = f"PP parameters are impossible: {problem}"
            raise DeviceFault(msg)
        return g

    def _impossible(self) -> str | None:
        """Why no scan could be asked for or read with these parameters, or None."""
        if not 0 <= self.amin <= self.amax <= MAX_STEP:
            return f"steps AMIN {self.amin}..AMAX {self.amax} do not fit 0..{MAX_STEP}"
        if self.ares <= 0 or self.rpm <= 0:
            return f"ARES {self.ares} and SCAN {self.rpm} must be positive"
        if self.amax - self.amin + 1 > self.ares:
            steps = self.amax - self.amin + 1
            return f"a scan of {steps} steps is longer than a turn of ARES {self.ares}"
        if not 0 < self.dmin < self.dmax:
            return f"DMIN {self.dmin} mm is not below DMAX {self.dmax} mm"
        return None

    @property
    def has_intensity(self) -> bool:
        """Whether ME may be sent: not to a model of :data:`NO_INTENSITY`."""
        return not self.model.startswith(NO_INTENSITY)

    @property
    def scan_period(self) -> float:
        """Seconds per revolution."""
        return 60.0 / self.rpm

    @property
    def step_time(self) -> float:
        """Seconds between adjacent steps."""
        return self.scan_period / self.ares

    def angle(self, step: float) -> float:
        """Counter-clockwise angle of ``step``; AFRT is straight ahead."""
        return (step - self.afrt) * 2.0 * math.pi / self.ares

    def steps_covering(self, lo: float | None, hi: float | None) -> tuple[int, int]:
        """The steps to request for the angles ``lo..hi`` (rad; None: the device's own end):
        from the step at or before ``lo`` to the one at or after ``hi``. An angle within half
        a step of the valid steps means the end step; one further out is a ``ValueError``."""
        check_crop(lo, hi)
        start = self.amin if lo is None else max(self.amin, math.floor(self._step_of(lo)))
        end = self.amax if hi is None else min(self.amax, math.ceil(self._step_of(hi)))
        return start, end

    def _step_of(self, a: float) -> float:
        """The (fractional) step at angle ``a``; a ``ValueError`` beyond the valid steps."""
        x = a * self.ares / (2.0 * math.pi) + self.afrt
        if not self.amin - 0.5 <= x <= self.amax + 0.5:
            first, last = self.angle(self.amin), self.angle(self.amax)
            msg = (
                f"crop angle {a:g} rad is outside this device's field of view "
                f"{first:.4f}..{last:.4f} rad (steps {self.amin}..{self.amax})"
            )
            raise ValueError(msg)
        near = round(x)
        return near if abs(x - near) < 1e-3 else x  # on a step (to float32): that step

    def angles(self, start: int, count: int, cluster: int) -> npt.NDArray[np.float32]:
        """Angles of ``count`` values starting at ``start`` (each cluster's first step).

        Cached and read-only: every scan of a stream has the same angles.
        """
        return _angles(self.afrt, self.ares, start, count, max(1, cluster))


def check_crop(lo: float | None, hi: float | None) -> None:
    """A ``ValueError`` unless the crop ``lo..hi`` (rad) runs forwards (one step: lo = hi)."""
    if lo is not None and hi is not None and lo > hi:
        msg = f"the crop's start {lo:g} rad is after its end {hi:g} rad"
        raise ValueError(msg)


@functools.lru_cache(maxsize=16)
def _angles(afrt: int, ares: int, start: int, count: int, cluster: int) -> npt.NDArray[np.float32]:
    steps = start + np.arange(count, dtype=np.float64) * cluster
    out = ((steps - afrt) * (2.0 * math.pi / ares)).astype(np.float32)
    out.flags.writeable = False
    return out
