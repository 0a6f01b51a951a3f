"""The mapper's door, pure: one mailbox per scanner, the rate ceiling, the stamps refused, and
the status's sliding window of timings."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from mapper_service.admission import MAX_AHEAD_NS, refusal
from mapper_service.mailbox import BURST, Mailbox
from mapper_service.timings import Timings
from tests.support.rig import make_scan


class Clock:
    def __init__(self) -> None:
        self.ns = 0

    def __call__(self) -> int:
        return self.ns


def test_a_flood_on_one_scanner_leaves_the_others_scans() -> None:
    clock = Clock()
    mail = Mailbox(("front", "rear"), slots=2, max_rate=0, clock=clock)
    mail.put("rear", b"rear 1")
    for i in range(1000):
        clock.ns += 1
        mail.put("front", b"front %d" % i)
    assert mail.dropped == 998  # front's own older scans, not rear's
    # Oldest arrival first: rear's scan, then front's two newest.
    got = [mail.take(0)[0] for _ in range(3)]
    assert [t.payload for t in got if t] == [b"rear 1", b"front 998", b"front 999"]
    assert mail.take(0) == (None, set())


def test_a_scanner_above_the_ceiling_is_throttled_and_counted() -> None:
    clock = Clock()
    mail = Mailbox(("front", "rear"), slots=2, max_rate=100, clock=clock)
    kept = sum(mail.put("front", b"x") for _ in range(500))  # 500 at one instant
    assert kept == BURST and mail.throttled == 500 - BURST
    assert mail.put("rear", b"r")  # the other scanner's allowance is its own
    clock.ns += 50_000_000  # 50 ms at 100 Hz: five more
    assert sum(mail.put("front", b"x") for _ in range(20)) == 5
    # At the device's own rate nothing is throttled.
    throttled = mail.throttled
    for _ in range(100):
        clock.ns += 100_000_000
        assert mail.put("front", b"x")
    assert mail.throttled == throttled
    assert mail.received == 500 + 1 + 20 + 100


def test_the_default_ceiling_leaves_room_for_two_fused_40_hz_scanners() -> None:
    """Two UST-10LX at 40 Hz each (80 scans a second into one mapper) pass the default ceiling
    untouched: each scanner has its own allowance, and a TCP reader woken late that hands over
    a few scans at once is inside the burst. Only a scanner beyond the ceiling on its own is
    throttled (a ceiling shared by the scanners would throttle these at 120 Hz together with
    a third)."""
    clock = Clock()
    mail = Mailbox(("front", "rear"), clock=clock)  # the defaults: --max-scan-rate 120
    rng = np.random.default_rng(0)
    period_ns = 25_000_000
    arrivals = []
    for name, offset in (("front", 0), ("rear", period_ns // 2)):
        at = offset + np.arange(40 * 60) * period_ns + rng.integers(0, 3_000_000, 40 * 60)
        for k in range(399, at.size - 4, 400):  # now and then the reader stalls, then catches up
            at[k : k + 4] = at[k + 3]
        arrivals += [(int(t), name) for t in at]
    for t, name in sorted(arrivals):  # a minute at 40 Hz each
        clock.ns = t
        assert mail.put(name, b"scan")
        mail.take(0)
    assert mail.throttled == 0 and mail.dropped == 0
    # the same ceiling still stops one scanner sending at three times the rate
    for _ in range(3 * 120):
        clock.ns += 1_000_000_000 // 360
        mail.put("rear", b"flood")
    assert mail.throttled > 0


def test_a_token_that_goes_is_reported_once() -> None:
    mail = Mailbox(("front", "rear"))
    assert mail.tokens() == [None, None]
    mail.token("rear", True)
    mail.token("rear", False)
    assert mail.take(0) == (None, {"rear"})
    assert mail.take(0) == (None, set())
    assert mail.alive("rear") is False and mail.alive("front") is None


@pytest.mark.parametrize(
    ("fields", "kind"),
    [
        ({"stamp_ns": 2**64 - 1}, "int_range"),
        ({"stamp_ns": -(2**63)}, "int_range"),
        ({"stamp_ns": -1}, "int_range"),
        ({"seq": 2**64 - 1}, "int_range"),
        ({"seq": 2**63}, "int_range"),
        ({"seq": -1}, "int_range"),
        ({"stamp_ns": 2**63 - 1}, "stamp_ahead"),
    ],
)
def test_stamps_and_seqs_no_consumer_takes_are_refused(fields: dict[str, Any], kind: str) -> None:
    now = 1_800_000_000 * 10**9
    got = refusal(dataclasses.replace(make_scan(1), **fields), now)
    assert got is not None and got[0] == kind


def test_ordinary_and_past_stamps_pass() -> None:
    now = 1_800_000_000 * 10**9
    assert refusal(make_scan(1, stamp_ns=now), now) is None
    old = dataclasses.replace(make_scan(0), stamp_ns=1)  # a recording replayed: in the past
    assert refusal(old, now) is None
    assert refusal(make_scan(2**63 - 1, stamp_ns=now + MAX_AHEAD_NS), now) is None


def test_timings_are_the_last_window_only() -> None:
    t = Timings(window=100)
    assert t.percentile_ms(99) is None
    for _ in range(5):
        t.add(90_000_000)  # the first scans: traced, 90 ms
    assert t.percentile_ms(99) == pytest.approx(90.0)
    for _ in range(100):
        t.add(2_000_000)
    assert len(t) == 100 and t.percentile_ms(99) == pytest.approx(2.0)
    assert t.percentile_ms(50) == pytest.approx(float(np.median([2.0] * 100)))


def test_the_ledger_accounts_for_every_scan_that_came() -> None:
    """Every arrival is in the ledger of its scanner's stream: kept (by its seq, no gap for
    those that came), replaced by a newer one, throttled unread (no gap either), or reported
    lost by the mapper; the seq numbers that never came are the gaps."""
    from common.messages import encode_scan

    clock = Clock()
    mail = Mailbox(("front", "rear"), slots=2, max_rate=10.0, clock=clock)
    sent = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 15]  # 14 never came
    for seq in sent:  # all at once: past the burst, throttled
        mail.put("front", encode_scan(make_scan(seq)))
    clock.ns += 1_000_000_000  # a second later: ten scans' worth of allowance back
    mail.put("front", encode_scan(make_scan(16)))
    taken = [mail.take(0)[0] for _ in range(2)]
    assert all(t is not None for t in taken)
    mail.lost("front", "stale_scan")  # the mapper refused one it took
    streams = mail.streams()
    front = streams["scan/front"]
    assert set(streams) == {"scan/front"}  # rear sent nothing
    assert front.received == len(sent) + 1 == mail.received
    assert front.gaps == 1  # 14
    assert front.lost == {
        "throttled": mail.throttled,
        "replaced": mail.dropped,
        "stale_scan": 1,
    }
    assert mail.throttled == len(sent) - BURST and mail.dropped == BURST + 1 - 2
    # every arrival is one of: taken (mapped or reported), replaced, throttled
    assert front.received == len(taken) + front.lost["replaced"] + front.lost["throttled"]
