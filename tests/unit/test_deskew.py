"""Every beam where it was measured: a moving stand-in UG01 (tests/moving_world.py) in a known
room, mapped through the mapper's own stages (tests/support/stages.py: odometry buffer,
per-beam poses, kernel)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from common.messages import Scan
from common.odometry import encode_odometry
from common.pose import Pose
from mapper_service.config import MapperSettings
from mapper_service.deskew import BeamMotion, FanCache, build_deskewed, is_still
from mapper_service.fusion import Fusion, ScannerMount, build_fused
from mapper_service.grid import GridSpec, build_grid
from tests.support.moving_world import (
    Room,
    Trajectory,
    best_time,
    cell_centres,
    drive,
    odometry_at,
    on_surfaces,
    room,
    scan_at,
    spin,
    stamp_of,
    still,
)
from tests.support.stages import Stages

SPEC = GridSpec()
TOLERANCE = 1.5 * SPEC.resolution
WORLD = room()
OCCUPIED = SPEC.values.occupied


def motion_for(settings: MapperSettings | None = None) -> Stages:
    return Stages(settings or MapperSettings())


def feed(motion: Stages, path: Trajectory, t0: float, t1: float, rate: float = 50.0) -> None:
    """Odometry samples from t0 to t1 s, as a base publishing at ``rate`` Hz."""
    for t in np.arange(t0, t1 + 1e-9, 1.0 / rate):
        motion.odometry(odometry_at(path, float(t)), now_ns=stamp_of(float(t)))


def on_walls(data: np.ndarray, path: Trajectory, t: float) -> float:
    pts = cell_centres(data, OCCUPIED, SPEC.width, SPEC.resolution)
    return on_surfaces(WORLD, pts, path(t), TOLERANCE)


def plain(scan: Scan) -> np.ndarray:
    return build_grid(scan.ranges, scan.angles, scan.range_min, scan.range_max, SPEC)


@pytest.mark.parametrize(
    ("name", "path"), [("spinning at 1 rad/s", spin(1.0)), ("1 m/s turning 0.5 rad/s", drive())]
)
def test_a_moving_robot_maps_its_walls_where_they_are(name: str, path: Trajectory) -> None:
    motion = motion_for()
    fusion = Fusion(motion.spec)
    fractions, uncorrected, offsets = [], [], []
    feed(motion, path, -0.3, 0.0)
    for k in range(12):
        t = 0.1 * k + 0.0137  # first beam between odometry samples
        feed(motion, path, 0.1 * k - 0.08, 0.1 * k + 0.1)  # what arrived while it swept
        scan = scan_at(WORLD, path, t, seq=k)
        data, odom, age = motion.grid(scan, fusion)
        assert odom is not None and age is None
        fractions.append(on_walls(data, path, t))
        uncorrected.append(on_walls(plain(scan), path, t))
        pts = cell_centres(data, OCCUPIED, SPEC.width, SPEC.resolution)
        offsets.append(best_time(WORLD, pts, path, t))
    assert min(fractions) >= 0.98, (name, fractions)
    assert max(uncorrected) < 0.98, (name, uncorrected)  # (the correction is what did it)
    assert max(abs(d) for d in offsets) <= 0.010, offsets  # the grid is the pose at its stamp
    assert motion.counters().deskewed == 12


def test_the_pose_extrapolated_from_the_twist_serves_a_scan_ahead_of_the_odometry() -> None:
    path, motion = spin(1.0), motion_for()
    feed(motion, path, -0.3, 0.0)  # nothing newer than the first beam: its twist carries it
    scan = scan_at(WORLD, path, 0.0)
    data, odom, _ = motion.grid(scan, Fusion(motion.spec))
    assert odom is not None
    assert on_walls(data, path, 0.0) >= 0.98


def test_odometry_older_than_a_scan_period_corrects_nothing_and_is_counted() -> None:
    path, motion = spin(1.0), motion_for()
    feed(motion, path, -0.5, -0.2)
    scan = scan_at(WORLD, path, 0.0)
    data, odom, _ = motion.grid(scan, Fusion(motion.spec))
    assert odom is None
    assert data.tobytes() == plain(scan).tobytes()
    assert motion.counters().deskew_skipped == {"stale_odometry": 1}
    motion2 = motion_for()
    data2, odom2, _ = motion2.grid(scan, Fusion(motion2.spec))
    assert odom2 is None and data2.tobytes() == plain(scan).tobytes()
    assert motion2.counters().deskew_skipped == {"no_odometry": 1}


@pytest.mark.parametrize("footprint", [None, (-0.3, -0.2, 0.1, 0.2)])
def test_standing_still_the_grid_is_todays_with_or_without_odometry(
    footprint: tuple[float, float, float, float] | None,
) -> None:
    spec = dataclasses.replace(SPEC, footprint=footprint)
    settings = MapperSettings(spec=spec)
    path = still()
    scan = scan_at(WORLD, path, 0.0)
    today = build_grid(scan.ranges, scan.angles, scan.range_min, scan.range_max, spec)
    with_odom, without = motion_for(settings), motion_for(settings)
    feed(with_odom, path, -0.3, 0.1)
    a, odom, _ = with_odom.grid(scan, Fusion(with_odom.spec))
    b, none, _ = without.grid(scan, Fusion(without.spec))
    assert odom is not None and none is None
    assert a.tobytes() == today.tobytes() == b.tobytes()


def test_still_means_no_end_point_moves_a_tenth_of_a_cell() -> None:
    n = 682
    zero = np.zeros(n)
    assert is_still(BeamMotion(zero, zero, zero), 5.6, SPEC)
    nudge = np.full(n, 0.001)  # 1 mm, and 1e-4 rad (0.56 mm at 5.6 m)
    assert is_still(BeamMotion(nudge, zero, zero), 5.6, SPEC)
    assert is_still(BeamMotion(zero, zero, nudge / 10), 5.6, SPEC)
    assert not is_still(BeamMotion(nudge * 5, zero, zero), 5.6, SPEC)
    assert not is_still(BeamMotion(zero, zero, nudge), 5.6, SPEC)


def test_deskewed_free_cells_stay_out_of_the_walls_and_the_robot_keeps_its_view() -> None:
    """Free cells lie in free space (none beyond a wall by more than a cell), and about as many
    cells are free as standing still sees (the correction moves them, it does not lose them)."""
    path = spin(1.0)
    motion = motion_for()
    feed(motion, path, -0.3, 0.2)
    scan = scan_at(WORLD, path, 0.05)
    data, _, _ = motion.grid(scan, Fusion(motion.spec))
    standing = plain(scan_at(WORLD, still(path(0.05)), 0.05))
    free = cell_centres(data, SPEC.values.free, SPEC.width, SPEC.resolution)
    x, y, a = path(0.05)
    wx = x + np.cos(a) * free[:, 0] - np.sin(a) * free[:, 1]
    wy = y + np.sin(a) * free[:, 0] + np.cos(a) * free[:, 1]
    inside = (wx > -3.8 - 0.04) & (wx < 4.0 + 0.04) & (wy > -2.0 - 0.04) & (wy < 3.0 + 0.04)
    assert inside.all()
    n_free, n_still = int((data == 0).sum()), int((standing == 0).sum())
    assert abs(n_free - n_still) < 0.05 * n_still


def test_several_scanners_each_beam_by_its_own_mount_and_time() -> None:
    front = ScannerMount("front", Pose(0.25, 0.05, 0.1))
    rear = ScannerMount("rear", Pose(-0.2, 0.0, 3.1))
    settings = MapperSettings(scanners=(front, rear))
    path = drive(0.8, 0.6)
    motion = motion_for(settings)
    fusion = Fusion(SPEC, [front, rear])
    feed(motion, path, -0.3, 0.0)
    for k, (m, t) in enumerate([(front, 0.0), (rear, 0.05), (front, 0.1), (rear, 0.15)]):
        feed(motion, path, t - 0.05, t + 0.1)
        mount = (m.pose.x, m.pose.y, m.pose.yaw)
        scan = scan_at(WORLD, path, t, seq=k, mount=mount)
        data, odom, _ = motion.grid(scan, fusion, m.name)
        assert odom is not None
        # both scanners' cells (the other's scan 50 ms older) seen from the robot at the stamp
        assert on_walls(data, path, t) >= 0.98
        if k:
            assert fusion.held == ("front", "rear")
    # uncorrected, the same scans smear
    scan = scan_at(WORLD, path, 0.1, mount=(front.pose.x, front.pose.y, front.pose.yaw))
    assert on_walls(build_fused(SPEC, {front: scan}), path, 0.1) < 0.98


def test_no_deskew_places_every_beam_at_the_stamp_but_keeps_the_pose() -> None:
    path = spin(1.0)
    motion = motion_for(MapperSettings(no_deskew=True))
    feed(motion, path, -0.3, 0.2)
    scan = scan_at(WORLD, path, 0.05)
    data, odom, _ = motion.grid(scan, Fusion(motion.spec))
    assert odom is not None and data.tobytes() == plain(scan).tobytes()


def test_the_kernel_refuses_mismatched_motion() -> None:
    scan = scan_at(WORLD, still(), 0.0)
    short = BeamMotion(np.zeros(3), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="poses"):
        build_deskewed(scan, SPEC, motion=short, fans=FanCache())


def test_bad_odometry_never_changes_a_map_and_is_counted() -> None:
    """Good samples with every kind of bad one in between: the grid is byte for byte the grid
    of the good samples alone, and each bad one is counted by kind."""
    path = drive()
    good, mixed = motion_for(), motion_for()
    t_scan = 0.3
    for t in np.arange(0.0, t_scan + 0.1, 0.02):
        o = odometry_at(path, float(t))
        now = stamp_of(float(t))
        good.odometry(o, now_ns=now)
        mixed.odometry(o, now_ns=now)
        bad = [
            dataclasses.replace(o, stamp_ns=o.stamp_ns + 1, x=o.x + 3.0),  # a jump
            dataclasses.replace(o, stamp_ns=now + 10**9),  # a second in the future
            dataclasses.replace(o, stamp_ns=now - 10 * 10**9),  # ten seconds old
            o,  # a duplicate
        ]
        for wrong in bad:
            mixed.odometry(wrong, now_ns=now)
        mixed.odometry_payload(b"\xc1 not msgpack", now)
        mixed.odometry_payload(encode_odometry(o).replace(b"yaw", b"yay"), now)
    scan = scan_at(WORLD, path, t_scan)
    a, pose_a, _ = good.grid(scan, Fusion(good.spec))
    b, pose_b, _ = mixed.grid(scan, Fusion(mixed.spec))
    assert pose_a == pose_b is not None
    assert a.tobytes() == b.tobytes()
    assert on_walls(b, path, t_scan) >= 0.98
    n = len(np.arange(0.0, t_scan + 0.1, 0.02))
    rejected = mixed.counters().odom_rejected
    # (each jump is followed by a good sample, never by a second jump agreeing with it: no reset)
    assert rejected == {
        "odom_jump": n,
        "odom_future": n,
        "odom_old": n,
        "odom_out_of_order": n,
        "not_msgpack": n,
        "missing_field": n,
    }, rejected
    assert mixed.counters().odom_in == good.counters().odom_in == n


def test_no_echo_beams_of_a_turning_scanner_mark_the_swept_sector() -> None:
    """Nothing in range, spinning at 1 rad/s: the probably-free cells fill the sector the beams
    swept (240° plus the 3.8° the robot turned meanwhile), out to the range and no further."""
    empty = Room(np.zeros((0, 4)), np.zeros((0, 3)))
    path = spin(1.0, 0.0, 0.0)
    motion = motion_for()
    feed(motion, path, -0.3, 0.2)
    scan = scan_at(empty, path, 0.0)
    assert np.isinf(scan.ranges).all()
    data, _, _ = motion.grid(scan, Fusion(motion.spec))
    pf = cell_centres(data, SPEC.values.probably_free, SPEC.width, SPEC.resolution)
    standing = int((plain(scan) == SPEC.values.probably_free).sum())
    swept = (240.0 + math.degrees(0.1 * 681 / 1024)) / 240.0
    assert abs(pf.shape[0] / (standing * swept) - 1) < 0.01
    radius = np.hypot(pf[:, 0], pf[:, 1])
    assert radius.max() < 5.6 + SPEC.resolution
    bearing = np.degrees(np.arctan2(pf[:, 1], pf[:, 0]))
    far = radius > 2.0  # (near the scanner a cell's bearing spans degrees)
    first, last = math.degrees(scan.angles[0]), math.degrees(scan.angles[-1]) + 3.8
    assert bearing[far].min() > first - 1.2 and bearing[far].max() < last + 1.2
    behind = (bearing > last + 2.0) | (bearing < first - 2.0)
    assert not (behind & far).any()
