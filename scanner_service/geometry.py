"""Scanner geometry as reported by PP: never hard-coded, so any SCIP 2.0 URG works."""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from scanner_service.errors import ProtocolError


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
            raise ProtocolError(msg) from None
        if not (0 <= g.amin <= g.amax and g.ares > 0 and g.rpm > 0 and 0 < g.dmin < g.dmax):
            msg = f"PP parameters are inconsistent: {g}"
            raise ProtocolError(msg)
        return g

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

    def angles(self, start: int, count: int, cluster: int) -> npt.NDArray[np.float32]:
        """Angles of ``count`` values starting at ``start`` (each cluster's first step).

        Cached and read-only: every scan of a stream has the same angles.
        """
        return _angles(self.afrt, self.ares, start, count, max(1, cluster))


@functools.lru_cache(maxsize=16)
def _angles(afrt: int, ares: int, start: int, count: int, cluster: int) -> npt.NDArray[np.float32]:
    steps = start + np.arange(count, dtype=np.float64) * cluster
    out = ((steps - afrt) * (2.0 * math.pi / ares)).astype(np.float32)
    out.flags.writeable = False
    return out
