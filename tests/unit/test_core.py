"""The mapper's policies on a clock the test drives: :class:`~mapper_service.core.MapperCore`
gets each event with its time and says what to publish, so every expectation is exact (no
process, no sleep, no load). The door's own policies (the rate ceiling, the mailbox's newest
payloads winning) are the mailbox's: tests/unit/test_mailbox.py."""

from __future__ import annotations

import dataclasses
import math
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import pytest

from common.messages import COSTMAP_VALUES, Grid, Scan, encode_scan
from common.odometry import Odometry
from common.pose import Pose
from mapper_service.config import MapperSettings
from mapper_service.core import STAGES, MapperCore, Step
from mapper_service.costmap import Inflater, Inflation, costmap_grid
from mapper_service.fusion import ScannerMount
from mapper_service.grid import GridSpec
from mapper_service.layers import Mapped, Output, layers_of
from mapper_service.mailbox import Mailbox
from tests.support.rig import make_scan

S = 10**9
WALL = 1_700_000_000 * S  # the UNIX time at the core's start
SPEC = GridSpec(width=120, height=120)
TWO = (ScannerMount("front", Pose(0.2, 0.0, 0.0)), ScannerMount("rear", Pose(-0.2, 0.0, math.pi)))


class Stopwatch:
    """The core's stopwatch: still unless the test moves it."""

    def __init__(self) -> None:
        self.ns = 0

    def __call__(self) -> int:
        return self.ns


class Run:
    """One core, started at 0; times in seconds since then."""

    def __init__(self, spec: GridSpec = SPEC, **settings: Any) -> None:
        self.watch = Stopwatch()
        self.core = MapperCore(
            MapperSettings(spec=spec, **settings),
            stopwatch=self.watch,
        )
        self.core.start(0)

    def scan(
        self, at: float, seq: int, source: str = "", taken: float | None = None, **kw: Any
    ) -> Step:
        """A scan stamped and arrived ``at``, taken then (or at ``taken``)."""
        ns = round(at * S)
        scan = make_scan(seq, stamp_ns=WALL + ns, **kw)
        return self.payload(encode_scan(scan), at, source, taken)

    def payload(
        self, payload: bytes, at: float, source: str = "", taken: float | None = None
    ) -> Step:
        ns, now = round(at * S), round((at if taken is None else taken) * S)
        return self.core.scan(payload, source, arrived_ns=ns, now_ns=now, wall_ns=WALL + now)

    def tick(self, at: float) -> Step:
        ns = round(at * S)
        return self.core.tick(now_ns=ns, wall_ns=WALL + ns)

    def token(self, at: float, source: str, present: bool) -> Step:
        ns = round(at * S)
        return self.core.token(source, present, now_ns=ns, wall_ns=WALL + ns)

    def status(self, key: str) -> Any:
        return self.core.status_fields()[key]


def keys(step: Step) -> list[str]:
    return [n.key for n in step.notes]


def stale(step: Step) -> list[bool]:
    return [p.grid.stale for p in step.grids]


def test_the_stages_are_named_once_in_order() -> None:
    assert STAGES == ("admit", "filter", "place", "fuse", "layers", "outputs")


# --- the stale timeout --------------------------------------------------------------------


def test_a_silent_scanner_goes_stale_once_at_the_timeout_and_resumes_with_its_next_scan() -> None:
    run = Run()
    first = run.scan(0.1, 1)
    assert stale(first) == [False] and first.mapped and first.grids[0].grid.seq == 0
    assert run.core.wait_s(round(0.1 * S)) == pytest.approx(0.5)
    assert run.tick(0.6 - 1e-9).grids == []  # a nanosecond early: nothing
    went = run.tick(0.6)
    assert stale(went) == [True] and keys(went) == ["stale"]
    grid = went.grids[0].grid
    assert grid.stamp_ns == WALL + round(0.6 * S) and grid.scan_seq == 1 and grid.seq == 1
    assert set(grid.data.tolist()) == {SPEC.values.unknown}
    assert run.status("stale_reason") == "no valid scan for 0.5 s"
    assert run.core.wait_s(round(0.6 * S)) is None  # stale: nothing left to time
    assert run.tick(9.0).grids == []  # one stale grid per spell
    back = run.scan(9.1, 2)
    assert stale(back) == [False] and keys(back) == ["resumed"]
    assert run.status("stale") is False and run.status("scans_in") == 2


def test_a_scan_taken_late_is_judged_at_its_arrival() -> None:
    run = Run()
    run.scan(0.0, 1)
    # Arrived within the timeout, taken long after (a loaded machine): never stale.
    assert stale(run.scan(0.4, 2, taken=2.0)) == [False]
    # Arrived after the timeout: the stale grid first, then the scan's.
    late = run.scan(2.0 + 0.5, 3, taken=2.6)
    assert stale(late) == [True, False] and keys(late) == ["stale", "resumed"]


def test_start_up_counts_as_a_valid_scan() -> None:
    run = Run()
    assert run.tick(0.49).grids == []
    assert stale(run.tick(0.5)) == [True]


# --- liveliness tokens --------------------------------------------------------------------


def test_the_unnamed_scanner_gone_is_stale_at_once_and_stays_out_until_its_token_is_back() -> None:
    run = Run()
    assert run.token(0.0, "", True).grids == []
    run.scan(0.1, 1)
    went = run.token(0.2, "", False)
    assert stale(went) == [True]
    assert run.status("stale_reason") == "the scanner's liveliness token went away"
    early = run.scan(0.25, 2)  # sent before the token went, arrived after: refused
    assert early.grids == [] and keys(early) == ["scanner_gone"]
    assert run.status("rejected") == {"scanner_gone": 1}
    assert run.token(0.3, "", True).grids == []
    assert stale(run.scan(0.35, 3)) == [False]


def test_a_named_scanner_gone_leaves_the_others_grid_at_once() -> None:
    run = Run(scanners=TWO)
    run.scan(0.0, 1, "front")
    both = run.scan(0.05, 2, "rear")
    assert both.grids[0].grid.sources == {"front": "fresh", "rear": "fresh"}
    went = run.token(0.1, "rear", False)
    assert stale(went) == [False] and keys(went) == ["missing:rear"]
    grid = went.grids[0].grid
    assert grid.sources == {"front": "fresh", "rear": "missing"}
    assert grid.scan_seq == 1 and grid.stamp_ns == WALL  # front's newest scan, again
    assert run.scan(0.15, 3, "rear").grids == []  # its token is gone
    assert run.token(0.2, "rear", True).grids == []
    back = run.scan(0.25, 4, "rear")
    assert keys(back) == ["back:rear"]
    assert back.grids[0].grid.sources == {"front": "fresh", "rear": "fresh"}


# --- fusion of scanners at different rates ----------------------------------------------


def test_scanners_at_different_rates_each_make_a_grid_and_a_silent_one_drops_out() -> None:
    run = Run(scanners=TWO)
    scans: list[Step] = []
    ticks: dict[float, Step] = {}
    seq = 0
    for k in range(20):  # front at 10 Hz for 2 s; rear at 10/3 Hz for its first second
        t = k * 0.1
        seq += 1
        scans.append(run.scan(t, seq, "front"))
        if k % 3 == 0 and t < 1.0:
            seq += 1
            scans.append(run.scan(t + 0.01, seq, "rear"))
        ticks[round(t + 0.05, 2)] = run.tick(t + 0.05)
    assert all(len(s.grids) == 1 for s in scans)  # one grid per scan, at once
    # rear's last scan at 0.91: it drops out at the first tick 0.5 s later, with one grid of
    # front's newest scan; never stale
    dropped = {t: s for t, s in ticks.items() if s.grids}
    assert list(dropped) == [1.45] and keys(dropped[1.45]) == ["missing:rear"]
    grid = dropped[1.45].grids[0].grid
    assert grid.scan_seq == 19 and grid.sources == {"front": "fresh", "rear": "missing"}
    out = [p.grid for s in scans for p in s.grids]
    assert not any(g.stale for g in out)
    fused = [g.sources["rear"] for g in out[1:]]  # (the first, front's, is before rear's)
    assert fused == ["fresh"] * 18 + ["missing"] * 5
    assert run.core.sources() == {"front": "fresh", "rear": "missing"}


def test_no_scanner_fresh_is_stale_with_each_ones_reason() -> None:
    run = Run(scanners=TWO)
    run.scan(0.0, 1, "front")
    run.scan(0.1, 2, "rear")
    assert keys(run.tick(0.5)) == ["missing:front"]
    went = run.tick(0.6)
    assert stale(went) == [False, True] or stale(went) == [True]
    assert run.status("stale_reason") == (
        "no scanner fresh (front: no valid scan for 0.5 s; rear: no valid scan for 0.5 s)"
    )


def test_a_token_going_once_stale_renames_the_unnamed_scanners_reason_only() -> None:
    """The unnamed scanner has no name to give: its own reason is the stale reason, and a token
    going later replaces it; the named scanners' reason stays the spell's. Logged once."""
    lone = Run()
    lone.scan(0.0, 1)
    assert keys(lone.tick(0.5)) == ["stale"]
    went = lone.token(0.7, "", False)
    assert went.grids == [] and went.notes == []
    assert lone.status("stale_reason") == "the scanner's liveliness token went away"
    two = Run(scanners=TWO)
    two.scan(0.0, 1, "front")
    two.scan(0.0, 2, "rear")
    assert "stale" in keys(two.tick(0.5))
    spell = two.status("stale_reason")
    went = two.token(0.7, "rear", False)
    assert went.grids == [] and went.notes == [] and two.status("stale_reason") == spell


# --- the door: decoding, integers, beams, cost -------------------------------------------


def test_a_malformed_payload_is_counted_by_kind_and_changes_nothing() -> None:
    run = Run()
    step = run.payload(b"\xc1 not a scan", 0.1)
    assert step.grids == [] and not step.mapped and len(step.notes) == 1
    assert sum(run.status("rejected").values()) == 1
    assert step.lost == [("", "not_msgpack")]  # for the ledger, under its scanner and kind
    assert stale(run.tick(0.5)) == [True]  # a bad payload is no valid scan


def test_too_many_beams_are_refused() -> None:
    run = Run(max_beams=100)
    step = run.scan(0.0, 1)
    assert step.grids == [] and keys(step) == ["too_many_beams"]


def test_a_costly_scan_waits_while_cheap_ones_keep_coming() -> None:
    run = Run()
    run.scan(0.0, 1)  # the first scan: its table is built
    run.scan(0.3, 2)  # cheap
    costly = run.scan(0.4, 3, range_max=5.0)  # new limits: a table of its own
    assert costly.grids == [] and keys(costly) == ["too_costly"]
    assert costly.lost == [("", "too_costly")]
    # 0.5 s after the last cheap scan: stale first (naming the refusal), then mapped
    late = run.scan(0.8, 4, range_max=5.0)
    assert stale(late) == [True, False]
    assert run.status("rejected") == {"too_costly": 1}
    assert stale(run.scan(0.81, 5, range_max=5.0)) == [False]  # cheap now


def test_the_stale_reason_counts_the_scans_refused_as_too_costly() -> None:
    run = Run()
    run.scan(0.0, 1)
    run.scan(0.2, 2, range_max=5.0)
    run.scan(0.3, 3, range_max=4.0)
    run.tick(0.5)
    assert run.status("stale_reason") == "no valid scan for 0.5 s (2 refused as too costly)"


def test_each_named_scanner_is_judged_on_its_own_scans_cost() -> None:
    run = Run(scanners=TWO)
    run.scan(0.0, 1, "front")
    rear = run.scan(0.1, 2, "rear")
    assert rear.mapped and rear.lost == []  # its first scan is not refused for front's


def test_a_scan_slow_to_map_counts_as_valid_from_when_it_was_mapped() -> None:
    run = Run()
    reads = iter([0, 0, 3 * S // 10])  # taken, the kernel's start, its end: 0.3 s
    run.core._stopwatch = lambda: next(reads)
    run.scan(0.0, 1)
    assert run.status("build_ms_p50") == 300.0
    assert run.tick(0.79).grids == []  # valid from 0.3 s on: fresh until 0.8
    assert stale(run.tick(0.8)) == [True]


# --- odometry -----------------------------------------------------------------------------


def odometry(at: float, x: float = 0.0) -> Odometry:
    return Odometry(stamp_ns=WALL + round(at * S), x=x, y=0.0, yaw=0.0)


def still(run: Run, t0: float, t1: float) -> None:
    for t in np.arange(t0, t1, 0.02):
        assert run.core.odometry(odometry(float(t)), wall_ns=WALL + round(float(t) * S)).notes == []


def test_without_odometry_a_grid_has_no_pose() -> None:
    run = Run()
    grid = run.scan(0.0, 1).grids[0]
    assert grid.grid.odom is None and grid.age is None
    assert run.status("deskew_skipped") == {"no_odometry": 1}


def test_odometry_covering_a_scan_places_it_and_late_odometry_does_not() -> None:
    run = Run()
    still(run, 0.0, 0.3)
    placed = run.scan(0.2, 1).grids[0].grid
    assert placed.odom is not None and placed.odom.pose == Pose(0.0, 0.0, 0.0)
    assert run.status("deskewed") == 1 and run.status("odom_in") == 15
    # A scan long after the newest sample (the odometry stopped): mapped, not placed.
    late = run.scan(2.0, 2).grids[0].grid
    assert late.odom is None and run.status("deskew_skipped") == {"stale_odometry": 1}


def test_odometry_refused_is_counted_by_kind_and_logged() -> None:
    run = Run()
    future = run.core.odometry(odometry(2.0), wall_ns=WALL)
    assert keys(future) == ["odom:odom_future"]
    assert keys(run.core.odometry_payload(b"\xc1", wall_ns=WALL))[0].startswith("odom:")
    assert keys(run.core.odometry_refused("not_cdr", "short")) == ["odom:not_cdr"]
    rejected = run.status("odom_rejected")
    assert isinstance(rejected, dict) and rejected["odom_future"] == 1 and len(rejected) == 3
    assert run.status("odom_rejected_total") == 3 and run.status("odom_in") == 0


# --- memory -------------------------------------------------------------------------------


def ring(r: float) -> Scan:
    return make_scan(0, ranges=np.full(682, r, dtype=np.float32))


def test_memory_keeps_what_a_scan_cannot_see_and_forgets_it_after_its_seconds() -> None:
    run = Run(memory=0.3)
    still(run, 0.0, 1.2)
    seen = ring(1.0)
    blind = dataclasses.replace(seen, ranges=np.full(682, np.nan, dtype=np.float32))
    occupied = SPEC.values.occupied

    def at(t: float, seq: int, scan: Scan) -> Step:
        return run.payload(
            encode_scan(dataclasses.replace(scan, seq=seq, stamp_ns=WALL + round(t * S))), t
        )

    first = at(0.1, 1, seen).grids[0]
    walls = int(np.count_nonzero(first.grid.data == occupied))
    assert walls > 0 and first.age is not None and first.age.seq == first.grid.seq
    kept = at(0.3, 2, blind).grids[0]  # sees nothing: the ring is remembered
    assert int(np.count_nonzero(kept.grid.data == occupied)) == walls
    assert kept.age is not None and int(kept.age.remembered().sum()) > 0
    assert run.status("memory_cells") > 0
    gone = at(0.45, 3, blind).grids[0]  # 0.35 s after it was seen: forgotten
    assert int(np.count_nonzero(gone.grid.data == occupied)) == 0
    assert gone.age is not None and int(gone.age.remembered().sum()) == 0


def test_a_moving_scan_before_the_correction_is_ready_is_counted_and_teaches_nothing() -> None:
    """With a builder, the correction's fan table is built beside the scans: one taken moving
    meanwhile is mapped as if still (counted ``uncorrected``), filled from memory by its pose,
    and adds nothing to the memory (its cells may be misplaced); the next one, the table
    ready, is corrected and remembered."""
    from mapper_service.deskew import build_fan

    gate = threading.Event()

    def make_fan(spec: GridSpec, depth: float) -> Any:
        assert gate.wait(30)
        return build_fan(spec, depth)

    builder = ThreadPoolExecutor(1)
    run = Run()
    run.core = MapperCore(
        MapperSettings(spec=SPEC, memory=1.0),
        stopwatch=run.watch,
        builder=builder,
        make_fan=make_fan,
    )
    run.core.start(0)
    try:
        for t in np.arange(0.0, 1.0, 0.02):  # spinning at 1 rad/s
            ns = WALL + round(float(t) * S)
            odom = Odometry(stamp_ns=ns, x=0.0, y=0.0, yaw=float(t), wz=1.0)
            assert run.core.odometry(odom, wall_ns=ns).notes == []

        def at(t: float, seq: int) -> Step:
            scan = dataclasses.replace(
                ring(1.0),
                seq=seq,
                stamp_ns=WALL + round(t * S),
                time_increment=0.1 / 1024,  # (a UG01's: each beam by its own time)
                scan_time=0.1,
            )
            return run.payload(encode_scan(scan), t)

        first = at(0.2, 1).grids[0].grid
        assert first.odom is not None  # placed, by its pose
        assert run.status("uncorrected") == 1 and run.status("memory_points") == 0
        gate.set()
        builder.submit(lambda: None).result(30)  # (after the build)
        at(0.4, 2)
        assert run.status("uncorrected") == 1 and run.status("memory_points") > 0
        assert run.status("memory_kernel") == "compiled"  # (built here: test_memory_kernel)
    finally:
        gate.set()
        builder.shutdown(wait=True)


# --- the mailbox in front of the core -------------------------------------------------------


def test_the_newest_payloads_replace_the_oldest_before_the_core_sees_them() -> None:
    clock = Stopwatch()
    mail = Mailbox(("",), slots=2, max_rate=0, clock=clock)
    run = Run()
    for seq in range(1, 6):  # five scans while the core is busy
        clock.ns += S // 10
        mail.put("", encode_scan(make_scan(seq)))
    assert mail.dropped == 3
    seqs = []
    while (taken := mail.take(0)[0]) is not None:
        step = run.core.scan(
            taken.payload, "", arrived_ns=taken.arrived_ns, now_ns=clock.ns, wall_ns=WALL
        )
        seqs += [p.grid.scan_seq for p in step.grids]
    assert seqs == [4, 5]


# --- the layers -----------------------------------------------------------------------------


class Marker:
    """A layer of the test's: marks one cell occupied, counts the scans it saw."""

    name = "marker"
    feeds: tuple[Output, ...] = ("grid",)

    def __init__(self) -> None:
        self.seen = 0

    def update(self, mapped: Mapped) -> None:
        mapped.data = mapped.data.copy()
        mapped.data[0] = SPEC.values.occupied
        self.seen += 1

    def make(self, grid: Grid) -> None:
        return None

    def status(self) -> dict[str, Any]:
        return {"memory_points": self.seen}  # (a MapperStatus field, for the test)


def test_a_layer_runs_over_the_fused_grid_and_reports_its_status() -> None:
    run = Run()
    ranges = make_scan(1).ranges
    plain = run.scan(0.0, 1, ranges=ranges).grids[0].grid.data
    marker = Marker()
    run.core.layers = (marker,)
    marked = run.scan(0.1, 2, ranges=ranges).grids[0].grid.data
    assert plain[0] != SPEC.values.occupied and marked[0] == SPEC.values.occupied
    assert (plain[1:] == marked[1:]).all()  # the same scan's cells otherwise
    assert marker.seen == 1 and run.status("memory_points") == 1


def test_the_layers_settings_ask_for_say_what_they_feed() -> None:
    watch = Stopwatch()
    assert layers_of(MapperSettings(spec=SPEC), watch) == ()
    (memory,) = layers_of(MapperSettings(spec=SPEC, memory=1.0), watch)
    assert memory.name == "memory" and memory.feeds == ("grid", "age")
    spec = dataclasses.replace(SPEC, footprint=BOX)
    every = layers_of(MapperSettings(spec=spec, memory=1.0, inflation=INFLATION), watch)
    assert [(la.name, la.feeds) for la in every] == [
        ("footprint", ("grid",)),
        ("memory", ("grid", "age")),
        ("costmap", ("costmap",)),
    ]


BOX = (-0.3, -0.2, 0.3, 0.2)  # a robot's body around the scanner (m)
INFLATION = Inflation(inflation_radius=0.3, inscribed_radius=0.1)


def test_the_footprint_layer_declares_what_the_kernel_does() -> None:
    """Its cells unknown and the readings ending on the robot dropped, by the kernel: the grid
    with the layer is the grid of the spec's footprint, and the layer itself changes nothing."""
    spec = dataclasses.replace(SPEC, footprint=BOX)
    run = Run(spec)
    (footprint,) = run.core.layers
    ranges = make_scan(1).ranges.copy()
    ranges[::7] = 0.15  # these end on the robot
    out = run.scan(0.0, 1, ranges=ranges).grids[0].grid
    grid = out.data
    inside = spec.footprint_mask()
    assert (grid[inside] == spec.values.unknown).all()
    plain = Run().scan(0.0, 1, ranges=ranges).grids[0].grid.data
    assert (plain[inside] != spec.values.unknown).any()  # without it, the robot is mapped
    assert footprint.name == "footprint" and footprint.status() == {}
    mapped = Mapped(grid.copy(), 0, None, spec, None)  # type: ignore[arg-type]
    footprint.update(mapped)
    assert (mapped.data == grid).all() and footprint.make(out) is None


def test_the_costmap_is_made_after_its_grid_only_when_an_output_asks_and_once() -> None:
    run = Run(inflation=INFLATION)
    assert [la.name for la in run.core.layers] == ["costmap"]
    first, second = (run.scan(0.1 * i, i).grids[0] for i in (1, 2))
    # the core hands each grid over with its costmap not made: nobody has asked yet
    assert run.status("costmaps_made") == 0 and run.status("costmap_ms_p50") is None
    assert first.costmap is not None and second.costmap is not None
    # an output with a listener asks, after the grid went out: made once per grid
    made = second.costmap()
    assert second.costmap() is made and run.status("costmaps_made") == 1
    assert made.seq == second.grid.seq and made.scan_seq == second.grid.scan_seq
    assert made.values == COSTMAP_VALUES
    expected = costmap_grid(
        second.grid, Inflater(INFLATION, SPEC.width, SPEC.height, SPEC.resolution)
    )
    assert (made.data == expected.data).all()
    assert (made.data == 100).any() and (made.data == 99).any()  # lethal and inscribed
    # the first grid's costmap was never asked for (no listener then): never made
    assert run.status("costmaps_made") == 1
    # the stale grid has its costmap too, made only when asked
    (stale_grid,) = run.tick(0.2 + run.core.settings.stale_timeout).grids
    assert stale_grid.grid.stale and stale_grid.costmap is not None
    assert run.status("costmaps_made") == 1
    assert (stale_grid.costmap().data == -1).all() and run.status("costmaps_made") == 2


def test_without_the_costmap_layer_a_grid_has_no_costmap_to_make() -> None:
    assert Run().scan(0.0, 1).grids[0].costmap is None
