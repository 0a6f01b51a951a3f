"""An emulated UG01 spinning in place in the emulator's room (scanner_service/emulator/world.py,
its optics seeded: noise, code 6 on the dark panel and at grazing incidence, and a spurious
code 6 on ``dropout`` of the steps), mapped in-process by the mapper's stages with and without
``--memory``, and judged against the world's own surfaces:

- **beyond**: the share of the free and probably-free cells that lie beyond the first surface
  seen from the scanner (behind a wall, inside an obstacle): what no-echo rays through a wall
  leave, and what memory must not pile up;
- **held**: of the surface seen within the memory window that lies in the blind sector (the
  120 degrees behind the scanner, with a margin), the share the grid still shows occupied.

The scanner stays at the world's origin (a spin), so "beyond a surface" is a fixed function of
each cell's range and bearing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from common.messages import Scan
from common.odometry import Odometry
from mapper_service.config import MapperSettings
from mapper_service.fusion import Fusion
from mapper_service.grid import GridSpec
from scanner_service.emulator.drive import Drive, Driven
from scanner_service.emulator.world import AFRT, AMAX, AMIN, ARES, World, default_world
from scanner_service.scan import ALL_CODES, to_ranges
from tests.support.stages import Stages

F64 = npt.NDArray[np.float64]
STAMP0 = 1_765_000_000_000_000_000
PERIOD = 0.1
STEP_S = PERIOD / ARES
BEARINGS = 1 << 14  # the table of the first surface's distance, per bearing
BLIND_MARGIN = math.radians(10)  # the blind sector, kept clear of the scan's edges


def still_room(dropout: float = 0.005) -> World:
    """The emulator's default room without its walking person, its optics' spurious code 6 on
    ``dropout`` of the steps."""
    w = default_world()
    return World(w.walls, w.boxes, w.circles, (), w.pose, replace(w.optics, dropout=dropout))


def surface_points(world: World, spacing: float = 0.02) -> F64:
    """(n, 2): points along every wall, box side and circle of ``world``."""
    pts: list[F64] = []

    def segment(a: tuple[float, float], b: tuple[float, float]) -> None:
        n = max(2, math.ceil(math.dist(a, b) / spacing))
        t = np.linspace(0.0, 1.0, n)
        pts.append(np.column_stack((a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))))

    for wall in world.walls:
        for a, b in wall.segments():
            segment(a, b)
    for box in world.boxes:
        cs = box.corners()
        for i in range(4):
            segment(cs[i], cs[(i + 1) % 4])
    for c in world.circles:
        n = max(8, math.ceil(math.tau * c.radius / spacing))
        phi = np.linspace(0.0, math.tau, n, endpoint=False)
        x, y = c.center[0] + c.radius * np.cos(phi), c.center[1] + c.radius * np.sin(phi)
        pts.append(np.column_stack((x, y)))
    return np.concatenate(pts)


@dataclass
class Figures:
    """Per grid: the share of free and probably-free cells beyond a surface, and of the blind
    sector's recently seen surface still shown occupied (None: no grid had any)."""

    beyond: list[float] = field(default_factory=list)
    held: list[float] = field(default_factory=list)
    blind_seen: list[int] = field(default_factory=list)

    @property
    def beyond_pct(self) -> float:
        return 100.0 * float(np.mean(self.beyond))

    @property
    def held_share(self) -> float:
        return float(np.mean(self.held)) if self.held else math.nan


class SpinningRoom:
    """The room, the spin and the judging tables, for one grid spec."""

    def __init__(self, world: World, spec: GridSpec, rate: float = 1.0, seed: int = 33) -> None:
        self.world, self.spec, self.drive = world, spec, Drive("spin", turn_rate=rate)
        self.rng = np.random.default_rng(seed)
        # (the same world, carried by the spinning robot)
        self.moving = replace(world, robot=Driven(self.drive, start=0.0))
        bearings = np.arange(BEARINGS) * (math.tau / BEARINGS)
        still = World(world.walls, world.boxes, world.circles, (), world.pose, world.optics)
        self.first = still.raycast(bearings).distance  # the first surface, per world bearing
        w, h, res = spec.width, spec.height, spec.resolution
        gx = (np.arange(w) + 0.5 - w / 2) * res
        gy = (np.arange(h) + 0.5 - h / 2) * res
        x, y = np.meshgrid(gx, gy)  # row-major: index = col + row * width
        self.cell_range = np.hypot(x, y).ravel()
        self.cell_bearing = np.arctan2(y, x).ravel()
        self.surface = surface_points(world)
        d = np.hypot(self.surface[:, 0], self.surface[:, 1])
        b = np.arctan2(self.surface[:, 1], self.surface[:, 0])
        seen_from_here = np.abs(self.first[self._index(b)] - d) < 0.03  # not behind another
        self.surface = self.surface[seen_from_here]
        self.surface_bearing = b[seen_from_here]

    @staticmethod
    def _index(bearing: F64) -> npt.NDArray[np.intp]:
        return (np.round(bearing / (math.tau / BEARINGS)).astype(np.intp)) % BEARINGS

    def scan(self, k: int) -> Scan:
        """Scan ``k``: its step 0 at k · PERIOD s, its first beam (step AMIN) the stamp."""
        t0 = k * PERIOD
        raw = self.moving.measure(t0, PERIOD, self.rng)[AMIN : AMAX + 1]
        angles = ((np.arange(AMIN, AMAX + 1) - AFRT) * (math.tau / ARES)).astype(np.float32)
        return Scan(
            seq=k,
            stamp_ns=STAMP0 + round((t0 + AMIN * STEP_S) * 1e9),
            frame_id="laser",
            angle_min=float(angles[0]),
            angle_max=float(angles[-1]),
            angle_increment=math.tau / ARES,
            time_increment=STEP_S,
            scan_time=PERIOD,
            range_min=0.02,
            range_max=5.6,
            ranges=to_ranges(raw.astype(np.uint32), 20, ALL_CODES),
            angles=angles,
        )

    def odometry(self, t: float) -> Odometry:
        p = self.drive.pose(t)
        vx, wz = self.drive.rate_at(t)
        return Odometry(
            stamp_ns=STAMP0 + round(t * 1e9), x=p.x, y=p.y, yaw=p.yaw, vx=vx, vy=0.0, wz=wz
        )

    def beyond(self, data: npt.NDArray[np.int8], yaw: float) -> float:
        """The share of free and probably-free cells beyond the first surface (by more than a
        cell and a half) seen from the scanner, the grid at heading ``yaw``."""
        vals = self.spec.values
        passable = (data == vals.free) | (data == vals.probably_free)
        first = self.first[self._index(self.cell_bearing[passable] + yaw)]
        behind = self.cell_range[passable] > first + 1.5 * self.spec.resolution
        return float(np.mean(behind)) if behind.size else 0.0

    def near_occupied(self, data: npt.NDArray[np.int8], yaw: float) -> npt.NDArray[np.bool_]:
        """Per surface point: an occupied cell within a cell of it (3 x 3), the grid at
        heading ``yaw``."""
        spec = self.spec
        c, s = math.cos(yaw), math.sin(yaw)
        px, py = self.surface[:, 0], self.surface[:, 1]
        gx, gy = c * px + s * py, -s * px + c * py
        u = np.floor(spec.width / 2 + gx / spec.resolution).astype(np.intp)
        v = np.floor(spec.height / 2 + gy / spec.resolution).astype(np.intp)
        occ = (data == spec.values.occupied).reshape(spec.height, spec.width)
        padded = np.zeros((spec.height + 2, spec.width + 2), dtype=np.bool_)
        padded[1:-1, 1:-1] = occ
        out = np.zeros(u.shape, dtype=np.bool_)
        inside = (u >= 0) & (u < spec.width) & (v >= 0) & (v < spec.height)
        for du in (-1, 0, 1):
            for dv in (-1, 0, 1):
                out[inside] |= padded[v[inside] + 1 + dv, u[inside] + 1 + du]
        return out

    def blind(self, yaw: float) -> npt.NDArray[np.bool_]:
        """Per surface point: in the sector the scan does not cover, with a margin."""
        half = (AMAX - AFRT) * (math.tau / ARES)
        rel = np.abs(np.remainder(self.surface_bearing - yaw + math.pi, math.tau) - math.pi)
        return rel > half + BLIND_MARGIN


def run(room: SpinningRoom, memory: float, scans: int, warm: int) -> tuple[Figures, Figures]:
    """``scans`` scans mapped without memory and with ``memory`` s; the figures of the grids
    after the first ``warm`` (the memory filled)."""
    spec = room.spec
    alone, remembering = (
        Stages(MapperSettings(spec=spec)),
        Stages(MapperSettings(spec=spec, memory=memory)),
    )
    fa, fm = Fusion(spec), Fusion(spec)
    plain, kept = Figures(), Figures()
    window = round(memory / PERIOD) - 1
    seen: list[npt.NDArray[np.bool_]] = []
    for k in range(scans):
        t = k * PERIOD
        for s in np.arange(t - 0.1, t + 0.2, 0.02):
            for m in (alone, remembering):
                m.odometry(room.odometry(float(s)), now_ns=STAMP0 + round(float(s) * 1e9))
        scan = room.scan(k)
        a, pa, _ = alone.grid(scan, fa)
        d, pm, _ = remembering.grid(scan, fm)
        assert pa is not None and pm is not None
        yaw = pm.pose.yaw
        seen.append(room.near_occupied(a, pa.pose.yaw))
        if k < warm:
            continue
        plain.beyond.append(room.beyond(a, pa.pose.yaw))
        kept.beyond.append(room.beyond(d, yaw))
        recent = np.logical_or.reduce(seen[-window:])
        blind = room.blind(yaw) & recent
        kept.blind_seen.append(int(np.count_nonzero(blind)))
        if blind.any():
            kept.held.append(float(np.mean(room.near_occupied(d, yaw)[blind])))
    return plain, kept
