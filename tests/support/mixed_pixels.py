"""A stand-in URG-04LX with mixed pixels: a room with pillars, read halfway between the near
and the far surface at every depth edge (the URG-04LX's veiling), and the yardstick of ghosts:
occupied cells far from every true surface. Shared by the filter and costmap tests; also the
real scans of tests/data/scip (a URG-04LX, a UTM-30LX, a UXM-30LX-E) as Scan v1, and a grazing
wall, for the shadow filter's tests and bench/bench_shadow.py."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import numpy.typing as npt

from common.messages import DeviceInfo, Scan
from mapper_service.grid import GridSpec, build_grid
from scanner_service.geometry import Geometry
from scanner_service.scip import InfoReply, ReplyParser, ScanReply
from tests.support.messages import scan_of

F64 = npt.NDArray[np.float64]
ANGLES = (np.arange(44, 726) - 384) * (2 * math.pi / 1024)  # the URG-04LX's data steps
INC = 2 * math.pi / 1024
ROOM = 3.0  # walls at x, y = ±ROOM (m)
PILLARS = ((1.5, 0.4, 0.15), (-0.6, 1.7, 0.1), (0.9, -1.7, 0.2))  # centre x, y, radius (m)


SCIP = Path(__file__).resolve().parents[1] / "data" / "scip"
# The real sessions (each holds its scanner's PP reply and one scan reply).
CAPTURES = {
    "URG-04LX": "urg04lx_aist_session_sensor_to_host.bin",
    "UTM-30LX": "utm30lx_aist_session_sensor_to_host.bin",
    "UXM-30LX-E": "uxm30lxe_aist_session_sensor_to_host.bin",
}


def real_scan(model: str) -> Scan:
    """The scan of a real session, as the scanner service builds it (every code no echo)."""
    p = ReplyParser()
    p.feed((SCIP / CAPTURES[model]).read_bytes())
    pp: dict[str, str] = {}
    scan: ScanReply | None = None
    while (r := p.next_reply()) is not None:
        if isinstance(r, InfoReply) and "ARES" in r.fields:
            pp = r.fields
        elif isinstance(r, ScanReply) and r.values.size:
            scan = r
    assert scan is not None, model
    g = Geometry.from_pp(pp)
    return scan_of(scan, g, DeviceInfo(model=model))


def grazing_wall_scan(distance: float = 0.4, rng: np.random.Generator | None = None) -> Scan:
    """A URG-04LX beside a long straight wall (y = ``distance``) with nothing else in range:
    the wall is seen face-on abeam and ever more grazing ahead and behind, out to 5.6 m. With
    ``rng``, the spec sheet's noise (σ half of ±30 mm / ±3 %, clipped to it)."""
    s = np.sin(ANGLES)
    with np.errstate(divide="ignore"):
        r = np.where(s > 0, distance / s, np.inf)
    r[r > 5.6] = np.inf
    if rng is not None:
        tol = np.maximum(0.03, 0.03 * np.where(np.isfinite(r), r, 0.0))
        r = r + np.clip(rng.normal(0.0, 0.5, r.shape) * tol, -tol, tol)
    return _urg_scan(r, 1, EPOCH_NS)


EPOCH_NS = 1_700_000_000_000_000_000  # the scans' stamps: late 2023


def _urg_scan(r: F64, seq: int, stamp_ns: int) -> Scan:
    """A URG-04LX scan of ranges ``r`` over :data:`ANGLES`."""
    return Scan(
        seq=seq,
        stamp_ns=stamp_ns,
        angle_min=float(ANGLES[0]),
        angle_max=float(ANGLES[-1]),
        angle_increment=INC,
        range_min=0.02,
        range_max=5.6,
        ranges=r.astype(np.float32),
        angles=ANGLES.astype(np.float32),
    )


def _true_ranges(angles: npt.NDArray[np.floating]) -> tuple[F64, npt.NDArray[np.intp]]:
    """Each beam's range to the nearest surface, and what it hit (0 the walls, k pillar k)."""
    c, s = np.cos(angles), np.sin(angles)
    with np.errstate(divide="ignore"):
        wall = np.minimum(np.where(c != 0, ROOM / np.abs(c), np.inf), ROOM / np.abs(s))
    r, what = wall.copy(), np.zeros(angles.size, dtype=np.intp)
    for k, (px, py, pr) in enumerate(PILLARS, start=1):
        b = c * px + s * py  # |p|² - 2 t (d·p) + t² = pr²  →  t = b - sqrt(b² - |p|² + pr²)
        disc = b * b - (px * px + py * py - pr * pr)
        with np.errstate(invalid="ignore"):
            t = b - np.sqrt(disc)
        hit = (disc > 0) & (t > 0) & (t < r)
        r[hit], what[hit] = t[hit], k
    return r, what


def mixed_pixel_scan(seq: int = 0) -> tuple[Scan, Scan, int]:
    """(the mixed-pixel scan, the clean scan, the number of mixed pixels): at each depth edge
    the far beam next to the near one reads halfway between the two."""
    clean, what = _true_ranges(ANGLES)
    mixed = clean.copy()
    edges = 0
    for i in range(1, clean.size - 1):
        for j in (i - 1, i + 1):
            if what[j] != what[i] and clean[j] < clean[i] - 0.3:  # i is the far side
                mixed[i] = (clean[i] + clean[j]) / 2
                edges += 1
                break

    stamp = EPOCH_NS + seq * 100_000_000  # (10 Hz)
    return _urg_scan(mixed, seq, stamp), _urg_scan(clean, seq, stamp), edges


def _surface_distance(x: npt.NDArray[np.floating], y: npt.NDArray[np.floating]) -> F64:
    """Distance from map points to the nearest true surface (walls, pillars' rims)."""
    d: F64 = np.minimum(np.abs(np.abs(x) - ROOM), np.abs(np.abs(y) - ROOM)).astype(np.float64)
    for px, py, pr in PILLARS:
        d = np.minimum(d, np.abs(np.hypot(x - px, y - py) - pr))
    return d


def occupied_cells(scan: Scan, spec: GridSpec) -> tuple[npt.NDArray[np.floating], ...]:
    g = build_grid(scan.ranges, scan.angles, scan.range_min, scan.range_max, spec)
    idx = np.flatnonzero(g == spec.values.occupied)
    col, row = idx % spec.width, idx // spec.width
    ox, oy = spec.origin
    return ox + (col + 0.5) * spec.resolution, oy + (row + 0.5) * spec.resolution


def ghosts(scan: Scan, spec: GridSpec) -> int:
    """Occupied cells whose centre is more than 1.5 cells from every true surface."""
    x, y = occupied_cells(scan, spec)
    return int(np.count_nonzero(_surface_distance(x, y) > 1.5 * spec.resolution))
