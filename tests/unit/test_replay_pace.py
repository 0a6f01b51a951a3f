"""A replay's pace (localmap.replay.Pace) on a clock the test drives: the recorded spacing at
``rate``, and a late message slips the clock instead of starting a burst that a mapper's
scan-rate ceiling would throttle (the last grid of a replay went missing that way). And the
replay's clock with odometry (Clock): the stamps moved by one offset, or scaled with the rate."""

from __future__ import annotations

import numpy as np
from pytest import approx

from common.odometry import Odometry
from localmap.replay import Clock, Pace
from tests.support.rig import make_scan

MS = 1_000_000  # ns


def test_on_time_messages_keep_the_recorded_spacing_at_the_rate() -> None:
    pace = Pace(2.0)
    assert pace.wait_s(1000 * MS, now=50.0) == 0.0  # the first goes at once
    assert pace.wait_s(1100 * MS, now=50.0) == approx(0.05)  # 100 ms recorded, 2x as fast
    assert pace.wait_s(1300 * MS, now=50.05) == approx(0.1)
    assert pace.behind_s == 0.0


def test_a_late_message_slips_the_clock_so_the_next_keep_their_spacing() -> None:
    pace = Pace(1.0)
    pace.wait_s(0, now=10.0)
    # Scans 100 ms apart; the reader was held up 350 ms before the second one.
    assert pace.wait_s(100 * MS, now=10.45) == 0.0  # late: sent at once
    assert pace.behind_s == approx(0.35)
    # The next ones keep 100 ms from it, where the old schedule had them all due at once.
    assert pace.wait_s(200 * MS, now=10.45) == approx(0.1)
    assert pace.wait_s(300 * MS, now=10.55) == approx(0.1)
    assert pace.behind_s == approx(0.35)


def test_span_counts_from_the_passs_first_message() -> None:
    pace = Pace(1.0)
    assert pace.span_s(5 * MS) == 0.0
    pace.wait_s(5 * MS, now=0.0)
    assert pace.span_s(2005 * MS) == approx(2.0)


# --- the replay's clock, with odometry (localmap.replay.Clock) ---------------------------------

S = 1_000_000_000  # ns
RECORDED = 1_700_000_000 * S  # years before now
NOW = 1_800_000_000 * S


def test_at_rate_1_every_stamp_moves_by_one_offset() -> None:
    clock = Clock(1.0)
    clock.start(RECORDED + 7, NOW)  # the first log_time, and when it went out
    assert clock.offset_ns == NOW - RECORDED - 7
    for stamp in (RECORDED - 3 * S, RECORDED + 1, RECORDED + 123_456_789):
        assert clock.stamp(stamp) - stamp == clock.offset_ns  # every interval as recorded
    scan = make_scan(0, stamp_ns=RECORDED + 5)
    moved = clock.scan(scan)
    assert moved.stamp_ns == RECORDED + 5 + clock.offset_ns
    assert (moved.time_increment, moved.scan_time) == (scan.time_increment, scan.scan_time)
    odom = Odometry(stamp_ns=RECORDED, x=1.0, y=2.0, yaw=0.5, vx=0.3, vy=None, wz=-0.2)
    assert clock.odometry(odom) == Odometry(
        stamp_ns=RECORDED + clock.offset_ns, x=1.0, y=2.0, yaw=0.5, vx=0.3, vy=None, wz=-0.2
    )


def test_at_another_rate_the_recordings_time_is_scaled() -> None:
    """Twice as fast: stamps half as far apart, a sweep in half the time, the twist doubled,
    the poses where they were (the same path at each recorded stamp, twice as fast)."""
    clock = Clock(2.0)
    clock.start(RECORDED, NOW)
    assert clock.stamp(RECORDED + 3 * S) == NOW + 3 * S // 2
    assert clock.stamp(RECORDED - S) == NOW - S // 2
    scan = make_scan(0, stamp_ns=RECORDED + S, time_increment=0.1 / 1024, scan_time=0.1)
    moved = clock.scan(scan)
    assert moved.stamp_ns == NOW + S // 2
    assert moved.time_increment == approx(0.05 / 1024)
    assert moved.scan_time == approx(0.05)
    np.testing.assert_array_equal(moved.ranges, scan.ranges)
    odom = clock.odometry(Odometry(stamp_ns=RECORDED, x=1.0, y=2.0, yaw=0.5, vx=0.3, wz=-0.2))
    assert (odom.stamp_ns, odom.x, odom.y, odom.yaw) == (NOW, 1.0, 2.0, 0.5)
    assert odom.vx == approx(0.6) and odom.vy is None and odom.wz == approx(-0.4)
