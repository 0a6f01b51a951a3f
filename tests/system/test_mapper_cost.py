"""The mapper's cost bound: a flood of valid but expensive scans never starves the usual ones.
Beams beyond ``--max-beams`` are refused; a scan that would need tracing is mapped only when no
scan with a cached table went through within the stale timeout; tables stay under a byte
budget."""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh

from common.ledger import SeqLedger
from common.messages import Grid, Scan, encode_scan
from common.status import MapperStatus
from tests.support.rig import ANGLES, Rig, make_scan

# The figure is 20 s; the suite runs a shorter flood (LOCALMAP_FLOOD_S to change it).
FLOOD_S = float(os.environ.get("LOCALMAP_FLOOD_S", "6"))
WIDE = np.linspace(-math.pi, math.pi, 65_536, endpoint=False).astype(np.float32)


@pytest.fixture
def mapper(spawn: Any, router: Any, zsession: zenoh.Session) -> Callable[..., Rig]:
    """``mapper(*flags)``: a mapper subprocess with the test's publisher and watchers."""
    return lambda *args: Rig(spawn, router, zsession, *args)


def _expensive(seq: int, angles: np.ndarray = WIDE) -> bytes:
    """A valid scan of many beams, each a hit 5 m away: seconds to trace, never cached."""
    return encode_scan(make_scan(seq, np.full(angles.size, 5.0, np.float32), angles=angles))


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return math.nan


class Arrivals:
    """When each scan's grid arrived (non-stale grids), the stale grids' count, and the grids
    that never came (gaps in their seq: lost on the way)."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.at: dict[int, float] = {}
        self.stale: list[float] = []
        self.ledger = SeqLedger()
        self._sub = session.declare_subscriber(key, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        now = time.perf_counter()
        m = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
        self.ledger.received("grid", int(m["seq"]))
        if m["stale"]:
            self.stale.append(now)
        else:
            self.at.setdefault(int(m["scan_seq"]), now)

    def close(self) -> None:
        self._sub.undeclare()


def _paced(period: float, seconds: float, send: Callable[[int], None]) -> threading.Thread:
    def run() -> None:
        t0 = time.perf_counter()
        i = 0
        while (due := t0 + i * period) < t0 + seconds:
            while (left := due - time.perf_counter()) > 0:
                time.sleep(min(left, 0.005))
            send(i)
            i += 1

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def _random_angles(i: int) -> bytes:
    angles = np.sort(np.random.default_rng(i).uniform(-3.0, 3.0, 6000)).astype(np.float32)
    return _expensive(i, angles)


# name: (the hostile payload for the i-th send, its period)
FLOODS: dict[str, tuple[Callable[[int], bytes], float]] = {
    "65536 beams at 2 Hz": (_expensive, 0.5),
    "random angles, 6000 beams, at 20 Hz": (_random_angles, 0.05),
}


@pytest.mark.parametrize("flood_name", FLOODS)
def test_expensive_scans_do_not_starve_the_usual_10_hz_ones(
    mapper: Callable[..., Rig], zsession: zenoh.Session, flood_name: str
) -> None:
    make_bad, period = FLOODS[flood_name]
    # (the gate's rule is the same at any stale timeout; at 1 s, a loaded machine that holds
    # the mapper back for half a second does not yet read as a starved map)
    r = mapper("--max-beams", "65536", "--stale-timeout", "1")
    r.send_scan(make_scan(1))  # the usual source: traced once while its table is built
    r.wait_status(lambda s: s.fields["tables_built"] == 1)  # then cached
    arrivals = Arrivals(zsession, r.keys.grid)
    flood: Any = zsession.declare_publisher(r.keys.scan, encoding=zenoh.Encoding(Scan.ENCODING))
    sent: dict[int, float] = {}
    lock = threading.Lock()
    good_payloads = {i: encode_scan(make_scan(10_000 + i)) for i in range(int(FLOOD_S * 10) + 1)}
    bad = [make_bad(i) for i in range(min(int(FLOOD_S / period) + 1, 200))]

    def good(i: int) -> None:
        with lock:
            sent[10_000 + i] = time.perf_counter()
        r.send(good_payloads[i])

    rss: list[float] = []

    def hostile(i: int) -> None:
        flood.put(bad[i % len(bad)])
        if i % 10 == 0:
            rss.append(_rss_mb(r.proc.pid))

    # The flood meets a mapper in its steady state: the usual scans already going through
    # (after the wait above, the last cached scan may be older than the stale timeout, and a
    # costly scan would then be mapped, rightly, before the first good one came).
    threads = [_paced(0.1, FLOOD_S, good)]
    r.grids.next(lambda g: g.scan_seq >= 10_000, timeout=10)  # (the first may be replaced)
    flood_from = time.perf_counter()
    threads.append(_paced(period, FLOOD_S, hostile))
    for t in threads:
        t.join(FLOOD_S + 30)
    flood_over = time.perf_counter()
    # Once one more usual scan sent after the flood is through, every scan before it has been
    # mapped or replaced (the last usual one too may be replaced by a costly one after it).
    r.send_scan(make_scan(20_000))
    arrivals.close()
    mapped = [s for s in sent if s in arrivals.at]
    status = r.wait_status(lambda s: s.fields["rejected"].get("too_costly", 0) >= 2)
    missing = sorted(set(sent) - set(mapped))
    # Every usual scan was mapped, or is counted: replaced by a newer one in the mailbox (the
    # newest wins when this machine holds the mapper back: a costly scan mapped before its
    # refusal took 0.6 s once here), or its grid lost on the way (a gap in the grids' seq).
    # Starving would leave most of them out uncounted, and the grid stale.
    scans = MapperStatus.parse(status).streams["scan"]
    lost_grids = arrivals.ledger.get("grid").gaps
    assert len(missing) <= scans.lost.get("replaced", 0) + lost_grids, (
        missing,
        scans,
        lost_grids,
        status.fields,
    )
    # Starving shows as missing or stale grids, asserted here; how long a good scan waits
    # behind a costly one is a speed, measured by bench/bench_grid.py, not asserted.
    assert not [t for t in arrivals.stale if flood_from < t < flood_over]
    assert status.fields["errors"] == 0
    rss.append(_rss_mb(r.proc.pid))
    assert max(rss) < 200, f"mapper resident memory {max(rss):.0f} MB"
    assert r.proc.stop() == 0


def test_beams_beyond_the_default_cap_are_refused(mapper: Callable[..., Rig]) -> None:
    r = mapper("--stale-timeout", "30")
    over = np.linspace(-math.pi, math.pi, 8193, endpoint=False).astype(np.float32)
    r.send(encode_scan(make_scan(1, np.full(over.size, 2.0, np.float32), angles=over)))
    r.wait_status(lambda s: s.fields["rejected"].get("too_many_beams", 0) == 1)
    scan = make_scan(2, np.full(8192, 2.0, np.float32), angles=WIDE[::8])  # at the cap: mapped
    assert r.send_scan(scan).scan_seq == 2
    assert r.proc.stop() == 0


def test_a_scanner_that_changes_its_angles_is_mapped_after_the_stale_timeout(
    mapper: Callable[..., Rig],
) -> None:
    r = mapper("--stale-timeout", "0.5")
    for seq in range(1, 4):
        r.send_scan(make_scan(seq))
    flipped = -ANGLES[::-1].copy()  # another angle set: its table is not cached yet
    first = seq = 10
    deadline = time.monotonic() + 5
    mapped: Grid | None = None
    went_stale = False
    while mapped is None:  # at 20 Hz: refused at first, mapped after the stale timeout
        assert time.monotonic() < deadline, "the new angle set was never mapped"
        seq += 1
        r.send(encode_scan(make_scan(seq, angles=flipped)))
        if (g := r.grids.poll(timeout=0.05)) is not None:
            went_stale |= g.stale
            mapped = g if g.scan_seq > first and not g.stale else None
    r.wait_status(lambda s: s.fields["rejected"].get("too_costly", 0) >= 1)
    # The stale grid first: the new angles' scans are judged at their arrival, so a mapper that
    # wakes late does not let through a scan that came within the timeout.
    assert went_stale, "the new angles were mapped before the stale grid"
    r.proc.wait_for(r"stale: no valid scan for 0.5 s \(\d+ refused as too costly\)")
    assert r.proc.stop() == 0
