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
    # Exact accounting needs a scanner that kept up. If the machine starved it, the device
    # discarded unread output (overflows) or the driver restarted a stalled stream, dropping
    # what it had not read (timeouts): those scans are gone uncounted, so the counts below
    # become bounds.
    exact = not r.overflows and not r.scanner.timeouts
    starved = (r.overflows, r.scanner.timeouts, r.scanner)
    assert r.unplugs >= 1
    # the stream came back after every unplug (and after a stall long enough to count as one)
    assert r.scanner.reconnects >= r.unplugs, starved
    if exact:
        assert r.scanner.reconnects == r.unplugs
    assert r.corrupted_sent > 0
    # every corrupt scan dropped
    assert 0 < r.scanner.checksum_errors <= r.corrupted_sent, starved
    if exact:
        assert r.scanner.checksum_errors == r.corrupted_sent
    # every clean scan the device sent was published: the scans still in the pty when the
    # cable is pulled are the only allowed loss (one on a quiet machine, a few behind a reader
    # woken late on a loaded one), so each plug session loses at most its tail: no scan is
    # missing that a later one of its session overtook
    assert r.clean_sent > 900
    lost = r.clean_sent - r.published
    assert lost >= 0
    if exact:
        # (a scan missing mid-session here may have been published and not reached this
        # subscriber: at most as many as the scanner published beyond what it received)
        mid = len(r.lost_mid_session)
        assert mid <= r.published - r.received, (r.lost_mid_session, lost, r.scanner)
    assert r.received <= r.published
    # the mapper mapped or counted every scan it received (one may sit in its mailbox when
    # the status snapshot is taken)
    m = r.mapper
    assert 0 <= m.received - (m.scans_in + m.dropped + m.rejected_total) <= 1
    # no memory growth trend after warm-up (generous: allocator noise is a few hundred kB)
    for name in ("scanner", "mapper"):
        assert r.growth_mb(name) < 3.0, (name, r.rss[name][-5:])
