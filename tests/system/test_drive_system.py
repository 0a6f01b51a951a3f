"""The driving emulator through Zenoh: its odometry (rate, stamps, noise and drift as set), and
scans and odometry on one clock: both agree with the drive's true trajectory at their stamps."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from common.keys import Keys
from common.messages import Grid, Scan, decode_grid, decode_scan, decode_status
from common.odometry import Odometry, decode_odometry
from common.settings import settings_of
from scanner_service.emulator.drive import Drive, Driven, Odometer
from scanner_service.emulator.odom_publisher import OdometryPublisher, read_together
from scanner_service.emulator.robot import Robot, RobotSettings
from scanner_service.emulator.world import World, default_world
from tests.conftest import Router, Service
from tests.support.moving_world import Room, cell_centres, on_surfaces
from tests.support.samples import Samples, decoded

STEP_S = 0.1 / 1024


def _keys() -> Keys:
    return Keys(f"t{time.monotonic_ns()}")


def still_world() -> World:
    """The default room without its walking person: every surface stays put."""
    w = default_world()
    return World(w.walls, w.boxes, w.circles, (), w.pose, w.optics)


def room_of(world: World) -> Room:
    """The world's true surfaces, for the tests' distance checks (tests/moving_world.py)."""
    segs = [(*a, *b) for wall in world.walls for a, b in wall.segments()]
    for b in world.boxes:
        cs = b.corners()
        segs += [(*cs[i], *cs[(i + 1) % 4]) for i in range(4)]
    pillars = [(*c.center, c.radius) for c in world.circles]
    return Room(np.array(segs, dtype=np.float64), np.array(pillars, dtype=np.float64))


def settings(**kw: object) -> RobotSettings:
    return settings_of(RobotSettings, kw)


def test_a_reading_is_the_pose_at_its_stamps_instant(zsession: zenoh.Session) -> None:
    """Hand-driven clocks: each reading's pose is the drive's at the instant its stamp names."""
    mono, unix = [500.0], [1_800_000_000_000_000_000]
    drive = Drive("circle", speed=0.5, turn_rate=0.5)
    driven = Driven(drive, start=501.0)
    pub = OdometryPublisher(
        zsession,
        _keys().odom,
        Odometer(drive),
        driven,
        clock=lambda: mono[0],
        unix_ns=lambda: unix[0],
    )
    try:
        first = pub.reading()  # before the start: standing at the start pose
        assert (first.x, first.y, first.yaw, first.stamp_ns) == (0.0, 0.0, 0.0, unix[0])
        for _ in range(100):
            mono[0] += 0.02
            unix[0] += 20_000_000
            r = pub.reading()
            p = drive.pose(max(0.0, mono[0] - 501.0))
            assert (r.x, r.y, r.yaw) == pytest.approx((p.x, p.y, p.yaw), abs=1e-12)
            assert r.stamp_ns == unix[0]
            assert (r.vx, r.vy, r.wz) == (0.5, 0.0, 0.5)
    finally:
        pub.stop()


def test_the_clocks_are_read_together_past_a_preemption() -> None:
    """A thread preempted between its UNIX reads (20 ms, twice) would stamp the device clock's
    instant 10 ms off; the closest pair of reads is the one kept."""
    ticks = iter([0, 20_000_000, 20_000_100, 40_000_000, 40_000_200, 40_000_300])
    mono = iter([1.0, 2.0, 3.0])
    now, stamp = read_together(lambda: next(mono), lambda: next(ticks))
    assert (now, stamp) == (3.0, 40_000_250)


def truth_yaw(rate: float, start_ns: int, stamp_ns: int) -> float:
    return rate * max(0.0, (stamp_ns - start_ns) / 1e9)


def test_odometry_published_on_prefix_odom_follows_the_drive_with_its_drift(
    zsession: zenoh.Session, router: Router
) -> None:
    keys = _keys()
    got = Samples(zsession, keys.odom, decoded(decode_odometry))
    start_ns = time.time_ns()
    robot = Robot(settings(drive="spin", odom=True, odom_drift=0.05, drive_start=start_ns))
    publisher = router.client()
    try:
        robot.publish(publisher, keys)
        got.wait(lambda o: True)
        n = got.mark()
        last: Odometry = got.wait(lambda o: True, after=n + 49)
        samples = [o for o in got.values() if isinstance(o, Odometry)]
    finally:
        robot.stop()
        publisher.close()
    assert last.frame_id == "odom" and last.child_frame_id == "base_link"
    stamps = [o.stamp_ns for o in samples]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    for o in samples:
        t = (o.stamp_ns - start_ns) / 1e9
        want = truth_yaw(1.0, start_ns, o.stamp_ns) + 0.05 * t
        assert math.remainder(o.yaw - want, math.tau) == pytest.approx(0.0, abs=2e-3)
        assert (o.x, o.y) == (0.0, 0.0)
        assert (o.vx, o.vy) == (0.0, 0.0) and o.wz == pytest.approx(1.05)
    # 50 Hz: the median spacing of the stamps is the period (the rate asked for)
    assert np.median(np.diff(stamps)) == pytest.approx(20e6, rel=0.2)


def test_odometry_noise_is_as_set(zsession: zenoh.Session, router: Router) -> None:
    keys = _keys()
    got = Samples(zsession, keys.odom, decoded(decode_odometry))
    start_ns = time.time_ns()
    robot = Robot(
        settings(drive="spin", odom=True, odom_noise=0.05, odom_rate=200.0, drive_start=start_ns)
    )
    publisher = router.client()
    try:
        robot.publish(publisher, keys)
        got.wait(lambda o: True, after=300)
        samples = got.values()
    finally:
        robot.stop()
        publisher.close()
    yaw = [math.remainder(o.yaw - truth_yaw(1.0, start_ns, o.stamp_ns), math.tau) for o in samples]
    xs = [o.x for o in samples]
    assert np.std(xs) == pytest.approx(0.05, rel=0.2)
    assert np.std(yaw) == pytest.approx(0.05, rel=0.2)


def test_the_drive_settings_are_checked() -> None:
    with pytest.raises(ValueError, match="--odom needs --drive"):
        Robot(settings(odom=True))
    with pytest.raises(ValueError, match="--odom-noise needs --odom"):
        Robot(settings(drive="spin", odom_noise=0.1))
    with pytest.raises(ValueError, match="turn rate must not be 0"):
        Robot(settings(drive="circle", turn_rate=0.0))


def beam_offset(room: Room, scan: Scan, path: Drive, start_ns: int) -> float:
    """The time shift (s) that best lines the scan up with the room when beam i is placed from
    the true pose at ``stamp + i · time_increment + shift``: 0 when the scan's stamps are on the
    drive's clock."""
    ok = np.isfinite(scan.ranges)
    r = scan.ranges[ok].astype(np.float64)
    a = scan.angles[ok].astype(np.float64)
    t0 = (scan.stamp_ns - start_ns) / 1e9
    ti = t0 + np.flatnonzero(ok) * scan.time_increment
    shifts = np.arange(-0.03, 0.03 + 1e-9, 0.0005)
    cost = []
    for d in shifts:
        x, y, yaw = path.poses(ti + d)
        cost.append(float(np.mean(room.distance(x + r * np.cos(yaw + a), y + r * np.sin(yaw + a)))))
    return float(shifts[int(np.argmin(cost))])


def driving_robot(
    tmp_path: Path,
    router: Router,
    spawn: type[Service],
    keys: Keys,
    *,
    world: World,
    pattern: str,
    more: tuple[str, ...] = (),
) -> int:
    """The emulator's CLI driving ``pattern`` in ``world`` with odometry, exact ranges, and the
    scanner service on its pty; returns the UNIX ns the robot sets off at (1 s from now)."""
    (tmp_path / "room.json").write_text(json.dumps(world.to_dict()))
    start_ns = time.time_ns() + 1_000_000_000
    link = str(tmp_path / "hokuyo")
    emulator = [*("-m", "scanner_service.emulator", "--link", link), "--no-noise"]
    emulator += ["--world", str(tmp_path / "room.json"), "--drive", pattern, *more]
    emulator += ["--drive-start", str(start_ns), "--odom", "--prefix", keys.prefix]
    spawn([*emulator, *router.client_args]).wait_for(r"emulator ready")
    scanner = ["-m", "scanner_service", "--port", link, "--no-ros2", "--prefix", keys.prefix]
    spawn([*scanner, *router.client_args]).wait_for(r"scanner ready")
    return start_ns


def test_scans_and_odometry_share_the_drives_clock(
    tmp_path: Path, router: Router, zsession: zenoh.Session, spawn: type[Service]
) -> None:
    """The emulator's CLI spinning at 1 rad/s with odometry, the scanner service on its pty:
    the scans' first-beam stamps and the odometry's stamps both name the true instant."""
    keys = _keys()
    world = still_world()
    scans = Samples(zsession, keys.scan, decoded(decode_scan))
    odom = Samples(zsession, keys.odom, decoded(decode_odometry))
    start_ns = driving_robot(tmp_path, router, spawn, keys, world=world, pattern="spin")
    drive = Drive("spin")
    # the scanner's clock fit settles over its first scans; judge the ones after 2 s of spin
    scans.wait(lambda s: s.stamp_ns > start_ns + 2_000_000_000, timeout=30)
    n = scans.mark()
    scans.wait(lambda s: True, after=n + 19)
    room = room_of(world)
    offsets = [beam_offset(room, s, drive, start_ns) for s in scans.values()[n : n + 20]]
    # 5 ms: 5 mrad at 1 rad/s. The scanner's clock keeps the lower envelope of arrival less
    # device time, so a loaded machine's late arrivals do not move the stamps (bench_stamps:
    # +0.35 ms median idle, +0.72 ms with four busy processes; the clock's simulation, 2.1 ms
    # median, 4.4 ms at worst, under 20 ms average delays); clocks that were not shared would
    # be off by a sweep or more (0.1 s)
    assert abs(float(np.median(offsets))) <= 0.005, offsets
    for o in odom.values()[-50:]:
        want = truth_yaw(1.0, start_ns, o.stamp_ns)
        assert math.remainder(o.yaw - want, math.tau) == pytest.approx(0.0, abs=2e-3)


@pytest.mark.parametrize(("pattern", "deskew"), [("spin", True), ("loop", True), ("spin", False)])
def test_the_mapper_maps_the_driving_emulator_onto_the_worlds_surfaces(
    tmp_path: Path,
    router: Router,
    zsession: zenoh.Session,
    spawn: type[Service],
    *,
    pattern: str,
    deskew: bool,
) -> None:
    """Emulator (--drive, --odom) + scanner + mapper (--memory 5): every grid carries its
    odometry pose, the status counts deskewed scans, and the occupied cells, the remembered
    ones included, lie on the world's true surfaces at the grid's pose. Without the
    correction the same spin smears the walls (the figure the emulator has to reproduce)."""
    keys = _keys()
    world = still_world()
    grids = Samples(zsession, keys.grid, decoded(decode_grid))
    status = Samples(zsession, keys.status("mapper"), decoded(decode_status))
    mapper = ["-m", "mapper_service", "--prefix", keys.prefix, "--memory", "5"]
    mapper += ["--status-every", "1", *([] if deskew else ["--no-deskew"])]
    spawn([*mapper, *router.client_args]).wait_for(r"mapper ready")
    more = ("--turn-rate", "1")
    start_ns = driving_robot(tmp_path, router, spawn, keys, world=world, pattern=pattern, more=more)
    # judge the grids of the robot's motion after 2 s (memory in use, odometry flowing)
    grids.wait(lambda g: g.stamp_ns > start_ns + 2_000_000_000 and g.odom is not None, timeout=30)
    # The next ten grids placed at a pose. On a loaded machine a scan whose odometry came
    # later than one scan period gets a grid without one, as the mapper's policy says, and is
    # counted (below); a scanner starved past the stale timeout gives a stale grid, which maps
    # nothing. Neither may be more than a few.
    maps: list[Grid] = []
    i = first = grids.mark()
    while sum(g.odom is not None for g in maps) < 10:
        g = grids.wait_count(i + 1, timeout=30)[i]
        i += 1
        if not g.stale:
            maps.append(g)
    assert i - first - len(maps) <= 3, f"{i - first - len(maps)} stale grids"
    placed = [g for g in maps if g.odom is not None]
    assert len(maps) - len(placed) <= 2, [g.scan_seq for g in maps if g.odom is None]
    room = room_of(world)
    drive = Drive(pattern, turn_rate=1.0)
    near = []
    for g in placed:
        assert g.odom is not None and g.odom.frame_id == "odom"
        truth = drive.pose((g.stamp_ns - start_ns) / 1e9)  # the odometry is exact here
        pose = g.odom.pose
        assert (pose.x, pose.y) == pytest.approx((truth.x, truth.y), abs=0.01)
        assert math.remainder(pose.yaw - truth.yaw, math.tau) == pytest.approx(0, abs=0.01)
        pts = cell_centres(g.data, g.values.occupied, g.width, g.resolution)
        near.append(on_surfaces(room, pts, (pose.x, pose.y, pose.yaw), 1.5 * g.resolution))
    # a status from after the judged grids: it counts their scans
    judged = maps[-1].scan_seq
    counted = status.wait(lambda s: s.fields.get("last_scan_seq", -1) >= judged)
    assert counted.fields["odom_in"] > 0
    assert (counted.fields["deskewed"] > 0) == deskew
    skipped = counted.fields["deskew_skipped"]
    causes = {"stale_odometry", "before_odometry", "no_velocity", "no_odometry"}
    assert set(skipped) <= causes, skipped
    assert sum(skipped.values()) >= len(maps) - len(placed), skipped
    if deskew:
        # every grid on the surfaces; on a loaded machine, one whose odometry came late may be
        # corrected only in part (past the newest odometry it holds), still short of the smear
        assert sorted(near)[1] >= 0.98 and min(near) >= 0.95, near
    else:
        assert float(np.mean(near)) < 0.97, near  # the smear the correction removes
