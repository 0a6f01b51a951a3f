"""The emulated robot's motion: each step measured at its own time from its own pose, the drive
patterns' trajectories, and the odometer's noise and drift."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import numpy.typing as npt
import pytest

from common.pose import Pose
from scanner_service.emulator.drive import DRIVES, LOOP_RADIUS, Drive, Driven, Odometer
from scanner_service.emulator.world import (
    AFRT,
    AMAX,
    AMIN,
    ARES,
    DMIN_MM,
    Wall,
    World,
    default_world,
)

F64 = npt.NDArray[np.float64]
HALF_X, HALF_Y = 3.0, 2.0  # the test room: x in [-3, 3], y in [-2, 2]
STEP_S = 0.1 / ARES  # 600 rpm, 1024 steps a turn: 97.66 µs


def room(**kw: object) -> World:
    corners = ((-HALF_X, -HALF_Y), (HALF_X, -HALF_Y), (HALF_X, HALF_Y), (-HALF_X, HALF_Y))
    return World(walls=(Wall(corners, closed=True),), **kw)  # type: ignore[arg-type]


def box_range(ox: F64, oy: F64, ang: F64) -> F64:
    """Distance from (ox, oy) inside the room along world angle ``ang`` to its walls."""
    c, s = np.cos(ang), np.sin(ang)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (HALF_X - ox) / c, (-HALF_X - ox) / c)
        ty = np.where(s > 0, (HALF_Y - oy) / s, (-HALF_Y - oy) / s)
    return np.minimum(np.abs(tx), np.abs(ty))


def expected_mm(t0: float, rate: float, mount: Pose) -> F64:
    """Step i's range from first principles: the robot at yaw rate·(t0 + i·dt), the scanner at
    ``mount`` on it."""
    steps = np.arange(AMIN, AMAX + 1)
    yaw = rate * (t0 + steps * STEP_S)
    ox = np.cos(yaw) * mount.x - np.sin(yaw) * mount.y
    oy = np.sin(yaw) * mount.x + np.cos(yaw) * mount.y
    ang = yaw + mount.yaw + (steps - AFRT) * (math.tau / ARES)
    return box_range(ox, oy, ang) * 1000.0


@pytest.mark.parametrize("mount", [Pose(), Pose(0.2, -0.1, 0.5)])
def test_a_spinning_robots_scan_casts_step_i_from_its_pose_at_t0_plus_i_dt(mount: Pose) -> None:
    rate, t0 = 1.0, 0.37
    world = room(pose=mount, robot=Driven(Drive("spin", turn_rate=rate), start=0.0))
    got = world.measure(t0, 0.1, rng=None)[AMIN : AMAX + 1].astype(np.float64)
    want = expected_mm(t0, rate, mount)
    ok = got >= DMIN_MM  # error codes: grazing incidence near the corners
    assert ok.mean() > 0.9
    assert np.abs(got[ok] - want[ok]).max() <= 0.5 + 1e-6  # only the rounding to mm
    # ... and not from one pose for the whole scan: the sweep's 66 ms turn 66 mrad
    frozen = room(pose=Pose(0, 0, rate * t0).compose(mount)).measure(t0, 0.1, rng=None)
    moved = np.abs(frozen[AMIN : AMAX + 1][ok] - want[ok]) > 20
    assert moved.mean() > 0.5


def test_a_robot_stands_at_its_start_pose_before_it_starts() -> None:
    spin = Driven(Drive("spin"), start=10.0)
    x, y, yaw = spin.poses(np.array([0.0, 9.99, 10.0, 10.5]))
    assert list(yaw) == [0.0, 0.0, 0.0, 0.5]
    assert not x.any() and not y.any()


def test_a_standing_world_measures_as_before() -> None:
    """No robot: every beam from the world's pose, the emulator's behaviour unchanged."""
    world = default_world()
    assert world.robot is None
    values = world.measure(0.0, 0.1, rng=None)
    # a robot that starts long after
    still = dataclasses.replace(world, robot=Driven(Drive("spin", turn_rate=1.0), start=1e9))
    assert (still.measure(0.0, 0.1, rng=None) == values).all()


@pytest.mark.parametrize("pattern", DRIVES)
def test_each_pattern_comes_back_to_its_start_after_a_lap(pattern: str) -> None:
    d = Drive(pattern, speed=0.4, turn_rate=0.8)
    for laps in (1, 3):
        p = d.pose(laps * d.lap_time)
        assert math.hypot(p.x, p.y) < 1e-9
        assert abs(p.yaw) < 1e-9
    half = d.pose(d.lap_time / 2)
    assert abs(half.yaw) > 3.0 or math.hypot(half.x, half.y) > 1.0  # it did go somewhere


def path_speed(d: Drive, t: F64) -> F64:
    x, y, _ = d.poses(t)
    return np.hypot(np.diff(x), np.diff(y)) / np.diff(t)


@pytest.mark.parametrize(("speed", "rate"), [(0.5, 1.0), (0.3, -0.2), (1.2, 0.6)])
def test_the_circle_has_radius_speed_over_turn_rate_through_the_start(
    speed: float, rate: float
) -> None:
    d = Drive("circle", speed=speed, turn_rate=rate)
    r = speed / rate  # signed: the centre is to the left for a positive rate
    t = np.linspace(0.0, 2 * d.lap_time, 4001)
    x, y, yaw = d.poses(t)
    assert np.abs(np.hypot(x, y - r) - abs(r)).max() < 1e-9
    assert np.allclose(path_speed(d, t), speed, rtol=1e-4)
    assert np.allclose(yaw, rate * t)
    assert d.lap_time == pytest.approx(math.tau / abs(rate))


def test_the_spin_turns_at_its_rate_in_place() -> None:
    d = Drive("spin", speed=3.0, turn_rate=-1.5)  # the speed plays no part
    t = np.linspace(0, 10, 101)
    x, y, yaw = d.poses(t)
    assert not x.any() and not y.any()
    assert np.allclose(yaw, -1.5 * t)


def test_the_loop_drives_at_its_speed_along_its_heading_inside_the_room() -> None:
    d = Drive("loop", speed=0.7)
    t = np.linspace(0.0, d.lap_time, 20001)
    x, y, yaw = d.poses(t)
    assert np.allclose(path_speed(d, t), 0.7, rtol=1e-4)
    # the heading is the direction of travel: the pieces join without a kink
    heading = np.arctan2(np.diff(y), np.diff(x))
    mid = (yaw[:-1] + yaw[1:]) / 2
    assert np.abs(np.angle(np.exp(1j * (heading - mid)))).max() < 1e-3
    assert d.length == pytest.approx(6.0 + 2 * math.pi * LOOP_RADIUS)
    # clear of every static surface of the default room by more than the robot's 0.3 m
    w = default_world()
    walls = np.array([[*a, *b] for wall in w.walls for a, b in wall.segments()])
    gaps = [segment_distance(x, y, s) for s in walls]
    gaps += [np.hypot(x - c.center[0], y - c.center[1]) - c.radius for c in w.circles]
    for b in w.boxes:
        cs = b.corners()
        gaps += [segment_distance(x, y, np.array([*cs[i], *cs[(i + 1) % 4]])) for i in range(4)]
    assert min(float(g.min()) for g in gaps) > 0.3


def segment_distance(x: F64, y: F64, s: F64) -> F64:
    x0, y0, x1, y1 = s
    dx, dy = x1 - x0, y1 - y0
    u = np.clip(((x - x0) * dx + (y - y0) * dy) / (dx * dx + dy * dy), 0, 1)
    out: F64 = np.hypot(x - x0 - u * dx, y - y0 - u * dy)
    return out


@pytest.mark.parametrize(
    ("pattern", "speed", "rate", "why"),
    [
        ("walk", 0.5, 1.0, "use spin, circle, loop"),
        ("circle", 0.0, 1.0, "speed must be positive"),
        ("loop", -1.0, 1.0, "speed must be positive"),
        ("spin", 0.5, 0.0, "turn rate must not be 0"),
        ("circle", math.nan, 1.0, "finite"),
    ],
)
def test_a_drive_that_cannot_be_driven_is_refused(
    pattern: str, speed: float, rate: float, why: str
) -> None:
    with pytest.raises(ValueError, match=why):
        Drive(pattern, speed=speed, turn_rate=rate)


def test_an_exact_odometer_reads_the_true_pose_and_twist() -> None:
    d = Drive("loop", speed=0.5)
    odo = Odometer(d)
    for t in np.linspace(0, 30, 301):
        r = odo.read(float(t))
        p = d.pose(float(t))
        assert (r.pose.x, r.pose.y, r.pose.yaw) == pytest.approx((p.x, p.y, p.yaw), abs=1e-12)
        assert r.vx == 0.5
        assert r.wz in (0.0, -0.5)  # straight, or a turn of radius 1 m
    with pytest.raises(ValueError, match="before the previous reading"):
        odo.read(1.0)


def test_odometry_noise_has_the_sigma_asked_for_and_does_not_accumulate() -> None:
    d = Drive("circle", speed=0.5, turn_rate=0.5)
    odo = Odometer(d, noise=0.02, seed=3)
    t = np.arange(2000) * 0.02
    err = []
    for ti in t:
        r, p = odo.read(float(ti)), d.pose(float(ti))
        err.append((r.pose.x - p.x, r.pose.y - p.y, math.remainder(r.pose.yaw - p.yaw, math.tau)))
    e = np.array(err)
    assert np.allclose(e.std(axis=0), 0.02, rtol=0.1)
    assert np.abs(e.mean(axis=0)).max() < 0.003
    late, early = np.abs(e[-500:]).mean(), np.abs(e[:500]).mean()
    assert late == pytest.approx(early, rel=0.15)  # white noise: no growth over 40 s


def test_odometry_drift_turns_the_heading_and_dead_reckons_the_position_along_it() -> None:
    drift = 0.01  # rad/s
    spin = Odometer(Drive("spin", turn_rate=1.0), drift=drift)
    for t in (1.0, 10.0, 20.0):
        r = spin.read(t)
        assert math.remainder(r.pose.yaw - t * 1.0, math.tau) == pytest.approx(drift * t)
        assert (r.pose.x, r.pose.y) == (0.0, 0.0)  # turning in place: no distance to misplace
        assert r.wz == pytest.approx(1.0 + drift)
    # a straight line: the position swings off by the heading error integrated along the way
    line = Drive("loop", speed=0.5)  # its first 0.5 m (1 s) are straight along +x
    odo = Odometer(line, drift=drift)
    for t in np.linspace(0, 1.0, 51):
        r = odo.read(float(t))
    assert r.pose.yaw == pytest.approx(drift * 1.0)
    # y(t) = ∫ v sin(drift·s) ds = v (1 − cos(drift·t)) / drift
    assert r.pose.y == pytest.approx(0.5 * (1 - math.cos(drift)) / drift, rel=1e-4)
    assert r.pose.x == pytest.approx(0.5 * math.sin(drift) / drift, rel=1e-6)
    # the error grows with time on a circle
    circle = Drive("circle", speed=0.5, turn_rate=0.5)
    odo = Odometer(circle, drift=drift)
    errors = []
    for t in np.linspace(0, 60, 601):
        r, p = odo.read(float(t)), circle.pose(float(t))
        errors.append(math.hypot(r.pose.x - p.x, r.pose.y - p.y))
    assert errors[100] < errors[300] < errors[600]
    assert errors[600] > 0.1


@pytest.mark.parametrize(("noise", "drift"), [(-0.1, 0.0), (math.inf, 0.0), (0.0, math.nan)])
def test_an_odometer_refuses_bad_noise_and_drift(noise: float, drift: float) -> None:
    with pytest.raises(ValueError, match="odometry"):
        Odometer(Drive("spin"), noise=noise, drift=drift)


@pytest.mark.parametrize(
    ("argv", "reason"),
    [
        (["--drive", "walk"], "use spin, circle, loop"),
        (["--drive", "circle", "--speed", "0"], "speed must be positive"),
        (["--drive", "spin", "--turn-rate", "0"], "non-zero turn rate"),
        (["--speed", "9"], "not a number in 0..5 m/s"),
        (["--odom"], "--odom needs --drive"),
        (["--drive", "spin", "--odom-drift", "0.1"], "--odom-drift needs --odom"),
        (["--drive", "spin", "--odom", "--odom-rate", "0"], "not a number in 1..1000 Hz"),
        (["--drive", "spin", "--drive-start", "soon"], "ns (a UNIX time)"),
        (["--replay", "x.bin", "--drive", "loop"], "--drive cannot be combined with --replay"),
    ],
)
def test_bad_drive_flags_exit_2_with_one_line(
    argv: list[str], reason: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from scanner_service.emulator.__main__ import main

    try:
        code = main(["--no-multicast-scouting", *argv])
    except SystemExit as e:  # argparse's own errors
        code = int(e.code or 0)
    out, err = capsys.readouterr()
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and reason in err and err.startswith("localmap-emulator: error:")
