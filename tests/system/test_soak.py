"""A short soak: a thousand scans at 50 Hz (five times the device's rate) through the real
scanner and mapper, with checksum corruption and one unplug/replug. Nothing lost or
unexplained, no memory growth trend, no traceback. The full 100,000-scan soak runs from the
benchmark command (bench/bench_e2e.py)."""

from __future__ import annotations

from pathlib import Path

from tests.support.soak import run_soak


def test_short_soak_accounts_for_every_scan(tmp_path: Path) -> None:
    # (at 100 Hz, a machine shared with parallel tests starved the scanner into overflows)
    r = run_soak(tmp_path, 1000, period=0.02, corrupt_rate=0.01, unplug_every=8.0)
    assert r.errors_in_logs == []
    s = r.scanner
    # What a starved reader costs, as the driver counts it: a stall loses the reply it was
    # reading (a timeout), the whole scans its restart drained unread (discarded) and those of
    # the old stream that came after the drain, skipped while the new one started (stale).
    stalled = s.timeouts + s.discarded + s.stale_replies
    report = {
        "mid": (len(r.lost_mid_session), r.lost_mid_session[:2], r.lost_mid_session[-2:]),
        "tails": r.lost_in_tails,
        "spoilt": (r.spoilt_written, r.spoilt_in_tails),
        "sent/published/received": (r.clean_sent, r.published, r.received),
        "unplugs": r.unplugs,
        "driver": {k: v for k, v in s.counters().items() if v},
        "reconnects/disconnects": (s.reconnects, s.disconnects),
        "last_error": s.last_error,
    }
    assert r.unplugs >= 1
    # the stream came back after every unplug, and after a stall only once it had been counted
    assert r.unplugs <= s.reconnects <= r.unplugs + s.timeouts, report
    assert r.corrupted_sent > 0
    # every spoilt reply the device wrote and the driver read was counted as spoilt: only those
    # still in the pty at an unplug (counted here by where they were) or lost to a counted
    # stall were not read
    spoilt = s.checksum_errors + s.framing_errors + s.data_errors
    assert spoilt > 0
    assert abs(spoilt - (r.spoilt_written - r.spoilt_in_tails)) <= stalled, report
    assert r.clean_sent > 900
    # Every clean scan the device wrote reached this subscriber, or is counted under its cause:
    # in the pty when its cable was pulled (a session's tail, however late the reader was),
    # published and lost on the way here (the scanner's count against this subscriber's), or
    # lost to a stall the driver counted. Nothing else.
    assert r.received <= r.published <= r.clean_sent
    assert r.clean_sent == r.received + r.lost_in_tails + len(r.lost_mid_session)
    transit = r.published - r.received
    assert len(r.lost_mid_session) <= transit + stalled, report
    # the mapper mapped or counted every scan it received (one may sit in its mailbox when
    # the status snapshot is taken)
    m = r.mapper
    assert 0 <= m.received - (m.scans_in + m.dropped + m.rejected_total) <= 1
    # no memory growth trend after warm-up (generous: allocator noise is a few hundred kB)
    for name in ("scanner", "mapper"):
        assert r.growth_mb(name) < 3.0, (name, r.rss[name][-5:])
