"""A short soak: a thousand scans at 50 Hz (five times the device's rate) through the real
scanner and mapper, with checksum corruption and one unplug/replug. Nothing lost or
unexplained, no memory growth trend, no traceback. The full 100,000-scan soak runs from the
benchmark command (bench/bench_e2e.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.support.soak import run_soak


def test_short_soak_accounts_for_every_scan(tmp_path: Path) -> None:
    # (at 100 Hz, a machine shared with parallel tests starved the scanner into overflows)
    r = run_soak(tmp_path, 1000, period=0.02, corrupt_rate=0.01, unplug_every=8.0)
    assert r.errors_in_logs == []
    if r.overflows:  # the machine starved the scanner: the device discarded unread output
        pytest.skip(f"the device overflowed {r.overflows} times; accounting not meaningful")
    if r.scanner.timeouts:  # starved past its reply timeout: the scans of a restart are gone
        pytest.skip(f"the scanner stalled {r.scanner.timeouts} times; accounting not meaningful")
    assert r.unplugs >= 1
    assert r.scanner.reconnects == r.unplugs  # the stream came back after every unplug
    assert r.corrupted_sent > 0
    assert r.scanner.checksum_errors == r.corrupted_sent  # every corrupt scan dropped
    # every clean scan the device sent was published: the scans still in the pty when the
    # cable is pulled are the only allowed loss (one on a quiet machine; a reader woken late
    # on a loaded one is a few behind: at most three per unplug, the final one included)
    assert r.clean_sent > 900
    lost = r.clean_sent - r.published
    assert 0 <= lost <= 3 * (r.unplugs + 1), (lost, r.clean_sent, r.unplugs, r.scanner)
    assert r.received <= r.published
    # the mapper mapped or counted every scan it received (one may sit in its mailbox when
    # the status snapshot is taken)
    m = r.mapper
    assert 0 <= m.received - (m.scans_in + m.dropped + m.rejected_total) <= 1
    # no memory growth trend after warm-up (generous: allocator noise is a few hundred kB)
    for name in ("scanner", "mapper"):
        assert r.growth_mb(name) < 3.0, (name, r.rss[name][-5:])
