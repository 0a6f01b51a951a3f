"""Tables built in a child process: the scans are traced while the child builds (the test holds
the child until it has traced them), the table comes back and is used, the same grid byte for
byte; a child that cannot start, or dies, is counted and the table is built here instead; a
child still building when the mapper stops is killed. No child outlives its test."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from mapper_service.grid import GridSpec, TraversalCache, build_grid
from mapper_service.table_worker import ChildTables
from tests.support.rig import ANGLES, make_scan

SPEC = GridSpec()


def _grid(seq: int, cache: TraversalCache | None, angles: np.ndarray = ANGLES) -> np.ndarray:
    s = make_scan(seq, angles=angles, ranges=make_scan(seq).ranges[: angles.size])
    return build_grid(s.ranges, s.angles, s.range_min, s.range_max, SPEC, cache=cache)


class Gate:
    """Holds each child, once started, until the test opens the gate."""

    def __init__(self) -> None:
        self.spawned = threading.Event()
        self.open = threading.Event()
        self.children: list[subprocess.Popen[bytes]] = []

    def __call__(self, child: subprocess.Popen[bytes]) -> None:
        self.children.append(child)
        self.spawned.set()
        assert self.open.wait(30)


def test_scans_are_traced_while_a_child_builds_then_its_table_is_used() -> None:
    gate = Gate()
    child = ChildTables(on_spawn=gate)
    builder = ThreadPoolExecutor(1)
    try:
        cache = TraversalCache(builder=builder, make=child)
        np.testing.assert_array_equal(_grid(1, cache), _grid(1, None))
        assert gate.spawned.wait(30)
        (proc,) = gate.children
        assert proc.pid != os.getpid() and proc.poll() is None  # the child builds it, alive
        assert child.building and cache.building
        for seq in (2, 3):  # answered meanwhile, traced, the same grid
            np.testing.assert_array_equal(_grid(seq, cache), _grid(seq, None))
        assert cache.traced == 3 and cache.built == 0
        gate.open.set()
    finally:
        gate.open.set()
        builder.shutdown(wait=True)  # the build done (or failed)
    assert proc.returncode == 0  # it exited by itself, and was reaped
    np.testing.assert_array_equal(_grid(4, cache), _grid(4, None))
    assert cache.built == 1 and cache.hits == 1 and cache.traced == 3 and len(cache) == 1
    assert (child.in_child, child.in_process, child.failed) == (1, 0, 0)
    assert not child.building


@pytest.mark.parametrize(
    "command",
    [
        ["/nonexistent/localmap-no-such-python"],  # cannot start
        [sys.executable, "-c", "import sys; sys.exit(3)"],  # dies without a table
        [sys.executable, "-c", "import sys; sys.stdout.write('not a table')"],  # garbage
    ],
    ids=["cannot-start", "dies", "garbage"],
)
def test_a_child_that_fails_is_counted_and_the_table_built_here(command: list[str]) -> None:
    child = ChildTables(command=command)
    builder = ThreadPoolExecutor(1)
    cache = TraversalCache(builder=builder, make=child)
    np.testing.assert_array_equal(_grid(1, cache), _grid(1, None))  # traced meanwhile
    builder.submit(lambda: None).result(30)  # (the build came before it)
    assert (child.failed, child.in_child, child.in_process) == (1, 0, 1) and child.failure
    np.testing.assert_array_equal(_grid(2, cache), _grid(2, None))
    assert cache.built == 1 and cache.hits == 1
    # and the next angle set's table is built here without trying a child again
    other = ANGLES[:300]
    _grid(3, cache, other)
    builder.shutdown(wait=True)
    np.testing.assert_array_equal(_grid(4, cache, other), _grid(4, None, other))
    assert (child.failed, child.in_process) == (1, 2) and cache.built == 2


def test_close_kills_a_child_still_building_and_starts_no_other() -> None:
    gate = Gate()
    child = ChildTables(on_spawn=gate)
    builder = ThreadPoolExecutor(1)
    cache = TraversalCache(builder=builder, make=child)
    _grid(1, cache)
    assert gate.spawned.wait(30)
    (proc,) = gate.children
    child.close()
    gate.open.set()
    builder.shutdown(wait=True)
    assert proc.returncode is not None and proc.returncode != 0  # killed, and reaped
    _grid(2, cache)  # the failed build: no table, the scans stay traced
    assert cache.built == 0 and child.in_process == 0 and len(cache) == 1
    assert not child.building


def test_the_child_builds_the_table_this_process_would() -> None:
    """A table from the child maps every kind of scan as the in-process table does."""
    builder = ThreadPoolExecutor(1)
    remote = TraversalCache(builder=builder, make=ChildTables())
    local = TraversalCache()
    _grid(1, remote)
    builder.shutdown(wait=True)
    rng = np.random.default_rng(7)
    for seq in range(5):
        s = make_scan(seq)
        r = s.ranges.copy()
        r[rng.random(r.size) < 0.2] = np.inf
        r[rng.random(r.size) < 0.05] = np.nan
        a, b = (build_grid(r, s.angles, 0.02, 5.6, SPEC, cache=c) for c in (remote, local))
        np.testing.assert_array_equal(a, b)
    assert remote.hits == 5 and remote.built == 1


def test_a_moving_scan_is_mapped_uncorrected_while_a_child_builds_its_fan_then_corrected() -> None:
    """The correction's fan table is built the same way: the scans taken moving meanwhile are
    mapped by the ordinary kernel (the grid of a robot standing still) and counted in
    ``waited``; then the fan from the child corrects them as an in-process fan does."""
    from bench.bench_deskew import motion
    from mapper_service.deskew import FanCache, build_deskewed
    from mapper_service.grid import ScanInput

    gate = Gate()
    child = ChildTables(on_spawn=gate)
    builder = ThreadPoolExecutor(1)
    spinning = motion(ANGLES.size, 0.0, 1.0)

    def scan(seq: int) -> ScanInput:
        s = make_scan(seq)
        return ScanInput(s.ranges, s.angles, s.range_min, s.range_max)

    try:
        fans = FanCache(builder=builder, make=child.fan)
        for seq in (1, 2):  # answered meanwhile: the plain kernel's grid
            got = build_deskewed(scan(seq), SPEC, motion=spinning, fans=fans)
            np.testing.assert_array_equal(got, _grid(seq, None))
        assert gate.spawned.wait(30)
        assert fans.waited == 2 and fans.misses == 1 and child.building
        gate.open.set()
    finally:
        gate.open.set()
        builder.shutdown(wait=True)
    here = FanCache()
    for seq in (3, 4):
        got = build_deskewed(scan(seq), SPEC, motion=spinning, fans=fans)
        want = build_deskewed(scan(seq), SPEC, motion=spinning, fans=here)
        np.testing.assert_array_equal(got, want)
        assert not np.array_equal(got, _grid(seq, None))  # corrected: not the still grid
    assert fans.waited == 2 and (child.in_child, child.failed) == (1, 0)


def test_a_robot_standing_still_with_odometry_has_its_fan_built_ahead() -> None:
    """A still scan with odometry flowing asks for the fan (the robot may move next): the
    first scan taken moving afterwards is corrected, none is mapped uncorrected."""
    from bench.bench_deskew import motion
    from mapper_service.deskew import FanCache, build_deskewed
    from mapper_service.grid import ScanInput

    s = make_scan(1)
    scan = ScanInput(s.ranges, s.angles, s.range_min, s.range_max)
    builder = ThreadPoolExecutor(1)
    fans = FanCache(builder=builder)
    still = motion(ANGLES.size, 0.0, 0.0)
    np.testing.assert_array_equal(
        build_deskewed(scan, SPEC, motion=still, fans=fans), _grid(1, None)
    )
    assert fans.misses == 1 and fans.waited == 0  # asked for, not waited for
    builder.shutdown(wait=True)
    spinning = motion(ANGLES.size, 0.0, 1.0)
    got = build_deskewed(scan, SPEC, motion=spinning, fans=fans)
    np.testing.assert_array_equal(got, build_deskewed(scan, SPEC, motion=spinning, fans=FanCache()))
    assert fans.waited == 0 and fans.misses == 1


def test_the_child_started_ahead_is_let_go_when_no_build_comes_and_the_next_builds_anyway() -> None:
    """A mapper whose scanner is not there yet does not hold the spare child's memory for
    long: after ``spare_s`` it is ended (not counted as a failure), and the first build
    starts a child of its own."""
    spawned: list[subprocess.Popen[bytes]] = []
    child = ChildTables(spare_s=0.05, on_spawn=spawned.append)
    child.start()
    spare = child._spare
    assert spare is not None
    assert spare.wait(30) == 0  # let go by the timer: it exits by itself, and is reaped
    assert child._spare is None
    builder = ThreadPoolExecutor(1)
    cache = TraversalCache(builder=builder, make=child)
    _grid(1, cache)
    builder.shutdown(wait=True)
    assert (child.in_child, child.failed) == (1, 0)
    assert len(spawned) == 1 and spawned[0] is not spare
    child.close()
