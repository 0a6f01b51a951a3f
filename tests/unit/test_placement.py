"""Odometry as real robots send it (10 Hz or 5 Hz, at irregular intervals, late by tens of
milliseconds) through the mapper's core on a driven clock: how each grid is placed, judged
against the documented rule (docs/mapper.md, On a moving robot), computed here from the samples
the test delivered, never by the code under test."""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass

import numpy as np
import pytest

from common.messages import Scan, encode_scan
from common.odometry import Odometry
from mapper_service.config import MapperSettings
from mapper_service.core import MapperCore, Publish
from mapper_service.grid import GridSpec
from tests.support import moving_world as mw

SPEC = GridSpec()
WORLD = mw.room()
OCCUPIED = SPEC.values.occupied
SCAN_PERIOD = 0.1
DELIVERY = 0.1  # a scan arrives when its turn is over: 0.1 s after its first beam
BEAMS = 682

# The rule, as docs/mapper.md writes it (the test's own copy of the numbers).
KEEP_S = 2.0
INTERVALS = 1.5
CAP_S = 0.5
CARRY_M = 0.5
CARRY_RAD = math.pi / 4


@dataclass(frozen=True)
class Odometer:
    """A base's odometry: intervals mostly short, one in ten long (a sample late or lost),
    between ``lo`` and ``hi`` with both extremes among them; each sample delivered late by
    10 to 60 ms."""

    lo: float
    short: float  # short intervals are lo..short, long ones short..hi
    hi: float

    def samples(self, seed: int, t0: float, t1: float) -> list[tuple[float, float]]:
        """(stamp, arrival) in seconds."""
        rng = np.random.default_rng(seed)
        n = int((t1 - t0) / self.lo) + 2
        gaps = np.where(
            rng.random(n) < 0.9,
            rng.uniform(self.lo, self.short, n),
            rng.uniform(self.short, self.hi, n),
        )
        gaps[[5, 17]] = (self.lo, self.hi)  # the extremes, early on
        stamps = t0 + np.concatenate(([0.0], np.cumsum(gaps)))
        stamps = stamps[stamps <= t1]
        late = rng.uniform(0.010, 0.060, stamps.size)
        return list(zip(stamps.tolist(), (stamps + late).tolist(), strict=True))


TEN_HZ = Odometer(0.075, 0.105, 0.260)
FIVE_HZ = Odometer(0.150, 0.220, 0.400)


def horizon(
    delivered: list[Odometry], floor_s: float = SCAN_PERIOD, *, carry: bool = True
) -> float:
    """The documented horizon after the samples ``delivered`` (without the velocity's bound:
    not ``carry``)."""
    newest = delivered[-1].stamp_ns
    kept = [o.stamp_ns for o in delivered if o.stamp_ns >= newest - round(KEEP_S * 1e9)]
    longest = max((b - a for a, b in itertools.pairwise(kept)), default=0) * 1e-9
    h = min(CAP_S, max(floor_s, INTERVALS * longest))
    last = delivered[-1]
    assert last.vx is not None and last.vy is not None and last.wz is not None
    if carry and (speed := math.hypot(last.vx, last.vy)) > 0:
        h = min(h, CARRY_M / speed)
    if carry and abs(last.wz) > 0:
        h = min(h, CARRY_RAD / abs(last.wz))
    return h


def expected(delivered: list[Odometry], scan: Scan, *, carry: bool = True) -> str:
    """How the documented rule places ``scan``, given the samples delivered before it."""
    if not delivered:
        return "unplaced"
    newest = delivered[-1].stamp_ns
    if scan.stamp_ns < min(o.stamp_ns for o in delivered if o.stamp_ns >= newest - KEEP_S * 1e9):
        return "held"
    ahead = (scan.stamp_ns + (BEAMS - 1) * mw.STEP_S * 1e9 - newest) * 1e-9
    if ahead > horizon(delivered, carry=carry):
        return "held"
    return "extrapolated" if ahead > 0 else "interpolated"


@dataclass
class Drive:
    """What one run of the core gave: per scan its grid, how the core counted its placement,
    how the rule places it, and how the rule of one scan period would have."""

    grids: list[tuple[float, Publish]]
    counted: list[str]
    rule: list[str]
    old_rule: list[str]
    uncarried: list[str]  # the rule without the velocity's bound
    status: dict[str, object]


def drive(
    path: mw.Trajectory, odometer: Odometer, seed: int, seconds: float = 40.0, memory: float = 3.0
) -> Drive:
    """Scans at 10 Hz for ``seconds`` and the odometry, each event given to the core at its
    arrival."""
    core = MapperCore(MapperSettings(spec=SPEC, memory=memory), stopwatch=lambda: 0)
    core.start(0)
    events: list[tuple[float, int, float]] = [
        (a, 0, t) for t, a in odometer.samples(seed, -0.5, seconds)
    ]
    events += [(t + DELIVERY, 1, t) for t in np.arange(0.0137, seconds, SCAN_PERIOD).tolist()]
    events.sort()
    delivered: list[Odometry] = []
    out = Drive([], [], [], [], [], {})
    before = core.status_fields()["placement"]
    for seq, (arrival, kind, t) in enumerate(events):
        wall, mono = mw.stamp_of(arrival), round(arrival * 1e9)
        if kind == 0:
            odom = mw.odometry_at(path, t)
            assert core.odometry(odom, wall_ns=wall).notes == []
            delivered.append(odom)
            continue
        scan = mw.scan_at(WORLD, path, t, seq=seq)
        step = core.scan(encode_scan(scan), "", arrived_ns=mono, now_ns=mono, wall_ns=wall)
        (grid,) = step.grids
        now = core.status_fields()["placement"]
        (placed,) = [k for k in now if now[k] != before[k]]
        before = now
        out.grids.append((t, grid))
        out.counted.append(placed)
        out.rule.append(expected(delivered, scan))
        out.old_rule.append(_old_rule(delivered, scan))
        out.uncarried.append(expected(delivered, scan, carry=False))
    out.status = core.status_fields()
    return out


def _old_rule(delivered: list[Odometry], scan: Scan) -> str:
    """Before issue 33: at most one scan period past the newest sample."""
    last = scan.stamp_ns + (BEAMS - 1) * mw.STEP_S * 1e9
    return "held" if last - delivered[-1].stamp_ns > SCAN_PERIOD * 1e9 else "placed"


def remembered(grid: Publish) -> int:
    assert grid.age is not None  # every grid with a pose, held ones too, has its memory
    return int(grid.age.remembered().sum())


@pytest.mark.parametrize(
    ("name", "odometer", "seed"),
    [("10 Hz, 75-260 ms", TEN_HZ, 33), ("10 Hz, another seed", TEN_HZ, 7), ("5 Hz", FIVE_HZ, 5)],
)
def test_odometry_at_irregular_intervals_places_nearly_every_grid_by_the_rule(
    name: str, odometer: Odometer, seed: int
) -> None:
    stamps = np.array([t for t, _ in odometer.samples(seed, -0.5, 40.0)])
    gaps = np.diff(stamps)
    assert (gaps.min(), gaps.max()) == pytest.approx((odometer.lo, odometer.hi))
    rate = 1 / float(gaps.mean())
    assert rate == pytest.approx(10.0 if odometer is TEN_HZ else 5.0, rel=0.08), rate
    path = mw.spin(1.0)
    run = drive(path, odometer, seed)
    assert run.counted == run.rule  # every grid, exactly as the rule says
    n = len(run.rule)
    placed = sum(p in ("interpolated", "extrapolated") for p in run.rule)
    assert placed >= 0.98 * n, (name, placed, n)
    old = sum(p == "held" for p in run.old_rule)
    assert old > 0.02 * n, (name, old, n)  # (one scan period was not enough: the test can fail)
    assert run.status["placement"] == {
        "interpolated": run.rule.count("interpolated"),
        "extrapolated": run.rule.count("extrapolated"),
        "held": run.rule.count("held"),
        "unplaced": 0,
    }
    assert run.status["deskew_skipped"] == ({"stale_odometry": n - placed} if n > placed else {})
    for (t, grid), how in zip(run.grids, run.counted, strict=True):
        # placed grids carry their pose and line up with the room; held ones carry none
        assert (grid.grid.odom is not None) == (how != "held"), (t, how)
        if t > 2 * math.pi / 3 + 0.2:  # the blind sector was seen before: memory holds it
            assert remembered(grid) > 0, (t, how)
        if how != "held":
            pts = mw.cell_centres(grid.grid.data, OCCUPIED, SPEC.width, SPEC.resolution)
            assert mw.on_surfaces(WORLD, pts, path(t), 1.5 * SPEC.resolution) >= 0.98, (t, how)


def test_a_fast_turn_shortens_the_horizon_exactly_as_the_rule_says() -> None:
    """2.84 rad/s (a TurtleBot3 Burger's top turn rate): the newest twist turns the pose π/4 in
    0.277 s, shorter than 1.5 of the longest interval once that is past 0.184 s: with 5 Hz
    odometry that bound is the horizon, and the grids past it are held."""
    run = drive(mw.spin(2.84), FIVE_HZ, 5, seconds=20.0)
    assert run.counted == run.rule
    bound = [i for i, (a, b) in enumerate(zip(run.rule, run.uncarried, strict=True)) if a != b]
    assert bound and all(run.rule[i] == "held" for i in bound), bound


def _core(memory: float = 3.0) -> MapperCore:
    core = MapperCore(MapperSettings(spec=SPEC, memory=memory), stopwatch=lambda: 0)
    core.start(0)
    return core


def _map(core: MapperCore, s: Scan, arrival: float) -> Publish:
    mono, wall = round(arrival * 1e9), mw.stamp_of(arrival)
    (grid,) = core.scan(encode_scan(s), "", arrived_ns=mono, now_ns=mono, wall_ns=wall).grids
    return grid


def test_a_grid_beyond_the_horizon_is_held_at_the_last_pose_with_its_memory() -> None:
    """The odometry stops at 0.4 s (10 Hz until then: a horizon of 0.15 s): the scans past it
    are held. Their grids keep what memory holds, placed by the last pose (the robot stands
    still: exactly the grid of a mapper whose odometry goes on), carry no pose and are
    counted; they add nothing to memory."""
    path = mw.still()
    held, fed = _core(), _core()
    seen = mw.scan_at(WORLD, path, 0.0)
    blind_half = seen.ranges.copy()
    blind_half[BEAMS // 2 :] = np.nan  # (someone beside the scanner)
    ring = np.full(BEAMS, 1.0, dtype=np.float32)
    nothing = np.full(BEAMS, np.nan, dtype=np.float32)
    for t in np.arange(-1.0, -0.05, 0.1).tolist():
        for c in (held, fed):
            c.odometry(mw.odometry_at(path, t), wall_ns=mw.stamp_of(t + 0.02))
    grids: dict[float, tuple[Publish, Publish]] = {}
    for k in range(16):
        t = round(0.1 * k, 6)
        for c in (held, fed) if t <= 0.4 else (fed,):
            c.odometry(mw.odometry_at(path, t), wall_ns=mw.stamp_of(t + 0.005))
        stamp = round(t - 0.09, 6)  # its last beam 23.5 ms before the sample just sent
        ranges = (
            seen.ranges if t < 0.95 else blind_half if t < 1.15 else ring if t < 1.25 else nothing
        )
        scan = dataclasses.replace(seen, seq=k, stamp_ns=mw.stamp_of(stamp), ranges=ranges)
        grids[stamp] = (_map(held, scan, t + 0.01), _map(fed, scan, t + 0.01))
    placement = held.status_fields()["placement"]
    # -0.09 .. 0.31: interpolated; 0.41: extrapolated (its last beam 76.5 ms past 0.4 s);
    # 0.51 on: 166.5 ms and more, past the horizon
    assert placement == {"interpolated": 5, "extrapolated": 1, "held": 10, "unplaced": 0}
    assert held.status_fields()["deskew_skipped"] == {"stale_odometry": 10}
    assert held.status_fields()["odom_horizon_ms"] == pytest.approx(150.0)
    a, b = grids[1.01]  # blind in front: the front half comes from memory
    assert a.grid.odom is None and b.grid.odom is not None
    assert remembered(a) == remembered(b) > 0
    assert a.grid.data.tobytes() == b.grid.data.tobytes()
    # What a held grid saw is not remembered: after the ring at 1.11 s, a grid that sees
    # nothing holds the room's walls (seen while placed) and no ring; the fed one holds it.
    a, b = grids[1.31]
    near = []
    for g in (a, b):
        pts = mw.cell_centres(g.grid.data, OCCUPIED, SPEC.width, SPEC.resolution)
        near.append(int(np.count_nonzero(np.abs(np.hypot(pts[:, 0], pts[:, 1]) - 1.0) < 0.05)))
        assert remembered(g) > 0
    assert near[0] == 0 and near[1] > 100, near
    pts = mw.cell_centres(a.grid.data, OCCUPIED, SPEC.width, SPEC.resolution)
    assert mw.on_surfaces(WORLD, pts, path(1.31), 1.5 * SPEC.resolution) == 1.0


def test_before_any_odometry_a_grid_is_unplaced_and_before_the_oldest_sample_held() -> None:
    path = mw.spin(1.0)
    core = _core()
    first = _map(core, mw.scan_at(WORLD, path, 0.0, seq=1), DELIVERY)
    assert first.grid.odom is None and first.age is None
    core.odometry(
        mw.odometry_at(path, 0.05), wall_ns=mw.stamp_of(0.12)
    )  # after the next one's stamp
    second = _map(core, mw.scan_at(WORLD, path, 0.04, seq=2), 0.04 + DELIVERY)
    assert second.grid.odom is None and second.age is not None
    status = core.status_fields()
    assert status["placement"] == {"interpolated": 0, "extrapolated": 0, "held": 1, "unplaced": 1}
    assert status["deskew_skipped"] == {"no_odometry": 1, "before_odometry": 1}
