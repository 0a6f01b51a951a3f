"""``--memory SECONDS``: what the scan cannot see is kept, carried with the robot's motion,
and forgotten after SECONDS; what it sees follows the seed's rule. Through the mapper's own
stages (tests/support/stages.py), on the moving stand-in of tests/moving_world.py."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from common.grid_age import OBSERVED, UNKNOWN_AGE
from common.pose import Pose
from common.settings import SettingsError
from mapper_service.config import MapperSettings
from mapper_service.fusion import Fusion
from mapper_service.grid import GridSpec, build_grid
from mapper_service.memory import Memory
from tests.support.moving_world import (
    Trajectory,
    cell_centres,
    drive,
    odometry_at,
    room,
    scan_at,
    spin,
    stamp_of,
    to_world,
)
from tests.support.stages import Stages
from tests.unit.test_mapper_config import settings

SPEC = GridSpec()
WORLD = room()
PILLAR = WORLD.pillars[0]  # (1.5, 1.2), r 0.15
OCCUPIED = SPEC.values.occupied


def motion_with(seconds: float, spec: GridSpec = SPEC) -> Stages:
    settings = MapperSettings(spec=spec, memory=seconds)
    return Stages(settings)


def pillar_cells(
    data: npt.NDArray[np.int8], pose: tuple[float, float, float]
) -> npt.NDArray[np.float64]:
    """Distances (in cells) from the pillar's surface of the occupied cells within 0.3 m."""
    pts = cell_centres(data, OCCUPIED, SPEC.width, SPEC.resolution)
    wx, wy = to_world(pts, pose)
    d = np.hypot(wx - PILLAR[0], wy - PILLAR[1]) - PILLAR[2]
    out: npt.NDArray[np.float64] = np.abs(d[d < 0.3]) / SPEC.resolution
    return out


def run(motion: Stages, path: Trajectory, scans: int, dt: float = 0.1) -> list[dict[str, Any]]:
    """Map ``scans`` scans (odometry at 50 Hz); per scan: what the grid and its layer hold, and
    the grid the same mapper makes without memory (``scan``)."""
    out: list[dict[str, Any]] = []
    alone = Stages(MapperSettings(spec=motion.spec))
    fusion, alone_fusion = Fusion(motion.spec), Fusion(motion.spec)
    for k in range(scans):
        t = k * dt
        for s in np.arange(t - 0.1, t + 0.1, 0.02):
            for m in (motion, alone):
                m.odometry(odometry_at(path, float(s)), now_ns=stamp_of(float(s)))
        scan = scan_at(WORLD, path, t, seq=k)
        seen, _, _ = alone.grid(scan, alone_fusion)
        data, odom, age = motion.grid(scan, fusion)
        assert odom is not None and age is not None
        out.append({"t": t, "scan": seen, "grid": data, "age": age, "pose": path(t)})
    return out


def test_a_pillar_is_held_through_the_blind_sector_and_forgotten_after_seconds() -> None:
    # 0.5 rad/s: the pillar spends ~4 s in the 120 degrees behind the scanner
    memory_s = 2.0
    frames = run(motion_with(memory_s), spin(0.5), 130)
    seen = [len(pillar_cells(f["scan"], f["pose"])) > 0 for f in frames]
    gone = [k for k in range(1, len(seen)) if seen[k - 1] and not seen[k]]
    assert gone, "the pillar never left the scanner's view"
    k0 = gone[0]
    last_seen = frames[k0 - 1]["t"]
    back = next(k for k in range(k0, len(seen)) if seen[k])
    assert frames[back]["t"] - last_seen > memory_s + 0.5  # blind for longer than the memory
    held, forgotten = 0, 0
    for f in frames[k0:back]:
        cells = pillar_cells(f["grid"], f["pose"])
        if f["t"] - last_seen < memory_s - 0.05:
            assert len(cells) >= 5, f["t"]  # remembered...
            assert cells.max() <= 1.0  # ...within a cell of its true surface
            held += 1
        elif f["t"] - last_seen > memory_s + 0.05:
            assert len(cells) == 0, f["t"]  # ...and gone once SECONDS old
            forgotten += 1
    assert held >= 15 and forgotten >= 5


def test_a_pillar_seen_once_stays_in_place_while_the_robot_turns_a_full_circle() -> None:
    """Seen in the first scan only (the memory outlives the turn), then remembered through a
    whole turn of 1 rad/s: every remembered cell within a cell of the pillar."""
    motion = motion_with(10.0)
    path = spin(1.0)
    frames = run(motion, path, 1)
    assert len(pillar_cells(frames[0]["grid"], frames[0]["pose"])) >= 5
    # from now on the scanner is blind (every beam no echo): only memory shows the pillar
    fusion = Fusion(motion.spec)
    for k in range(1, 64):
        t = 0.1 * k
        for s in np.arange(t - 0.1, t + 0.1, 0.02):
            motion.odometry(odometry_at(path, float(s)), now_ns=stamp_of(float(s)))
        scan = scan_at(WORLD, path, t)
        blind = dataclasses.replace(scan, ranges=np.full_like(scan.ranges, np.nan))
        data, _, age = motion.grid(blind, fusion)
        assert age is not None
        cells = pillar_cells(data, path(t))
        assert len(cells) >= 5 and cells.max() <= 1.0, (t, cells)
    assert path(6.3)[2] > math.tau


def test_what_the_scan_observes_follows_the_seeds_rule() -> None:
    frames = run(motion_with(5.0), drive(), 25)
    unknown = SPEC.values.unknown
    remembered_any = False
    for f in frames:
        # observed cells: exactly the scan's grid, with age 0; but a probably-free one (weak
        # evidence) may show a remembered obstacle, with its age
        shows = (f["scan"] == SPEC.values.probably_free) & (f["grid"] == OCCUPIED)
        assert (f["age"][shows] != OBSERVED).all()
        observed = (f["scan"] != unknown) & ~shows
        assert (f["grid"][observed] == f["scan"][observed]).all()
        assert (f["age"][observed] == OBSERVED).all()
        # the rest: remembered (an age) or unknown (no age)
        rest = ~observed
        has_age = f["age"] != UNKNOWN_AGE
        assert (f["grid"][rest & ~has_age] == unknown).all()
        assert (f["grid"][rest & has_age] != unknown).all()
        remembered_any |= bool((rest & has_age).any())
    assert remembered_any


def test_ages_count_from_when_a_cell_was_last_seen() -> None:
    spec = GridSpec(width=40, height=40, resolution=0.1)
    mem = Memory(spec, 1.0)
    data = np.full(spec.size, spec.values.unknown, np.int8)
    data[0] = spec.values.free
    t0 = 1_765_000_000 * 10**9
    first = mem.apply(data, Pose(), t0, (np.zeros(0), np.zeros(0)))
    assert first.age[0] == OBSERVED
    blank = np.full(spec.size, spec.values.unknown, np.int8)
    later = mem.apply(blank, Pose(), t0 + 370_000_000, (np.zeros(0), np.zeros(0)))
    assert later.data[0] == spec.values.free and later.age[0] == 37  # 0.37 s
    assert later.remembered == 1
    gone = mem.apply(blank, Pose(), t0 + 1_100_000_000, (np.zeros(0), np.zeros(0)))
    assert gone.data[0] == spec.values.unknown and gone.age[0] == UNKNOWN_AGE


def test_memory_needs_a_pose_and_without_odometry_the_grid_is_the_scans() -> None:
    motion = motion_with(5.0)
    scan = scan_at(WORLD, spin(), 0.0)
    data, odom, age = motion.grid(scan, Fusion(motion.spec))
    assert odom is None and age is None
    want = build_grid(scan.ranges, scan.angles, scan.range_min, scan.range_max, SPEC)
    assert data.tobytes() == want.tobytes()


def test_a_footprint_hit_is_not_remembered_as_an_obstacle() -> None:
    spec = GridSpec(width=40, height=40, resolution=0.1, footprint=(-0.5, -0.5, 0.5, 0.5))
    mem = Memory(spec, 5.0)
    data = np.full(spec.size, spec.values.unknown, np.int8)
    t0 = 1_765_000_000 * 10**9
    mem.apply(data, Pose(), t0, (np.array([0.2]), np.array([0.1])))  # in the footprint
    assert mem.points == 0


def test_a_pillar_passed_driving_stays_in_place_as_the_window_follows_the_robot() -> None:
    """Driving straight at 1 m/s past a pillar: once it is behind (in the blind sector) it is
    remembered where it is, while the memory's window moves with the robot by whole cells."""
    path = drive(1.0, 0.0, start=(-2.0, 0.6, 0.0))
    frames = run(motion_with(3.0), path, 56)
    seen = [len(pillar_cells(f["scan"], f["pose"])) > 0 for f in frames]
    k0 = next(k for k in range(1, len(seen)) if seen[k - 1] and not seen[k])
    assert not any(seen[k0:])  # behind for good
    assert frames[-1]["t"] - frames[k0]["t"] > 1.0  # and held for a second at least
    assert path(frames[-1]["t"])[0] - path(frames[k0]["t"])[0] > 1.0  # while driving a metre
    tol = 1.5 * SPEC.resolution
    for f in frames[k0:]:
        cells = pillar_cells(f["grid"], f["pose"])
        assert len(cells) >= 5 and cells.max() <= 1.0, (f["t"], cells)
        # the free cells remembered from the raster are where free space is: in the room
        remembered = (f["age"] != OBSERVED) & (f["age"] != UNKNOWN_AGE)
        free = np.where(remembered, f["grid"], SPEC.values.unknown)
        wx, wy = to_world(
            cell_centres(free, SPEC.values.free, SPEC.width, SPEC.resolution), f["pose"]
        )
        assert wx.size > 500
        assert ((wx > -3.8 - tol) & (wx < 4.0 + tol) & (wy > -2.0 - tol) & (wy < 3.0 + tol)).all()
        assert (np.hypot(wx - PILLAR[0], wy - PILLAR[1]) > PILLAR[2] - tol).all()


def test_a_grid_too_large_to_remember_is_refused_with_a_reason() -> None:
    with pytest.raises(ValueError, match="too large to remember"):
        Memory(GridSpec(width=20_000, height=8, resolution=0.04), 5.0)
    big = ["--width", "16000", "--height", "1000"]
    with pytest.raises(SettingsError, match="too large to remember"):
        settings([*big, "--memory", "1"])
    assert settings(big).memory == 0.0
