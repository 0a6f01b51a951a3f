"""What the mapper lets in, as a user runs it (a real mapper subprocess, a loopback router):
one scanner's flood cannot push out another's scans nor make the map stale, and is throttled;
scans whose seq or stamp no consumer takes are refused; more scanners than a grid can name are
refused at start. Every wait is on a sample or a line."""

from __future__ import annotations

import dataclasses
import functools
import itertools
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from common.door import MAX_SCAN_BYTES
from common.keys import Keys
from common.messages import MAX_SOURCES, Grid, Scan, Status, decode_grid, decode_status, encode_scan
from common.status import MapperStatus
from tests.support.rig import make_scan
from tests.support.samples import Samples, decoded
from tests.support.services import start_mapper
from tests.support.sync import matched_publisher

_prefixes = itertools.count()


def _keys() -> Keys:
    return Keys(f"door{next(_prefixes)}x{time.monotonic_ns() % 100000}")


def _one_beam(seq: int) -> bytes:
    one = np.zeros(1, np.float32)
    scan = make_scan(seq, np.full(1, 2.0, np.float32), angles=one, angle_min=0.0, angle_max=0.0)
    return encode_scan(scan)


def _mapper(
    spawn: Any, router: Any, session: zenoh.Session, *flags: str
) -> tuple[Keys, Samples[Grid], Samples[Status]]:
    """A mapper with ``flags`` (its status five times a second), and its grids and status."""
    keys = _keys()
    grids = Samples(session, keys.grid, decoded(decode_grid))
    status = Samples(session, keys.status("mapper"), decoded(decode_status))
    prefix = ("--prefix", keys.prefix, "--status-every", "0.2")
    start_mapper(spawn, *router.client_args, *prefix, *flags)
    return keys, grids, status


def test_a_flood_on_front_leaves_rear_in_every_grid(
    spawn: Any, router: Any, zsession: zenoh.Session
) -> None:
    keys, grids, status = _mapper(
        spawn,
        router,
        zsession,
        "--no-ros2",
        # the stock timeout: five of rear's periods, a sixth of the flood below
        "--stale-timeout",
        "0.5",
        "--scanner",
        "front=0.2,0,0",
        "--scanner",
        "rear=-0.2,0,3.14",
    )
    enc = zenoh.Encoding(Scan.ENCODING)
    front = matched_publisher(zsession, keys.scan_of("front"), enc)
    rear = matched_publisher(zsession, keys.scan_of("rear"), enc)
    rear.put(encode_scan(make_scan(1)))
    front.put(_one_beam(1))
    grids.wait(lambda g: g.sources == {"front": "fresh", "rear": "fresh"})
    # A mapper in its steady state, as the flood found it: both scanners' tables built (until
    # then their scans are traced, tens of ms each when a flood takes turns at the GIL).
    status.wait(lambda s: s.fields["tables_built"] == 2)
    mark = grids.mark()
    front.put(_one_beam(2))  # (either may have gone missing meanwhile: both back)
    rear.put(encode_scan(make_scan(2)))
    grids.wait(lambda g: g.sources == {"front": "fresh", "rear": "fresh"}, after=mark)
    both = grids.mark()
    done = threading.Event()

    rear_sent = [1, 2]

    def rear_at_10_hz() -> None:  # the real rear scanner, meanwhile
        for seq in itertools.count(3):
            rear.put(encode_scan(make_scan(seq)))
            rear_sent.append(seq)
            if done.wait(0.1):
                return

    t = threading.Thread(target=rear_at_10_hz, daemon=True)
    t.start()
    try:
        # Valid 1-beam scans, as fast as this process sends, for six stale timeouts.
        until = time.monotonic() + 3.0
        seq = 3
        while time.monotonic() < until:
            front.put(_one_beam(seq))
            seq += 1
        last = seq
        front.put(_one_beam(last))  # throttled or not, a rear scan still comes after it
    finally:
        done.set()
        t.join()
    final = make_scan(rear_sent[-1] + 1)
    rear.put(encode_scan(final))
    rear_sent.append(final.seq)
    grids.wait(lambda g: g.scan_seq == final.seq, after=both)
    flooded = grids.values(both)
    assert flooded and not any(g.stale for g in flooded)
    assert all(g.sources == {"front": "fresh", "rear": "fresh"} for g in flooded)
    s = status.wait(lambda s: s.fields["rejected"].get("too_fast", 0) > 0).fields
    assert s["errors"] == 0
    # Every payload is accounted for: mapped, replaced by a newer one, or refused.
    s = status.wait(
        lambda s: (
            s.fields["received"]
            == s.fields["scans_in"] + s.fields["dropped"] + s.fields["rejected_total"]
        ),
        after=status.mark(),
    ).fields
    assert s["grids_out"] < s["received"] - s["rejected"]["too_fast"] + 2
    # The loss ledger, per scanner: every seq front sent (1 .. last) came or is a gap (lost on
    # the way: the flood's publisher drops rather than blocks), and each that came was mapped
    # or counted under its cause; rear, at 10 Hz beside it, lost nothing.
    now = MapperStatus.parse(status.values()[-1])  # one status: its counts and its ledger
    streams = now.streams
    flood, calm = streams["scan/front"], streams["scan/rear"]
    assert flood.received + flood.gaps == last, flood
    assert flood.lost["throttled"] == now.rejected["too_fast"]
    assert flood.lost.get("replaced", 0) + calm.lost.get("replaced", 0) == now.dropped
    assert flood.received + calm.received == now.received
    assert (calm.received, calm.gaps, calm.last_seq) == (len(rear_sent), 0, final.seq), calm
    assert streams["grid"].published == now.grids_out


def _rejected(s: Status, n: int) -> bool:
    return bool(s.fields["rejected"].get("int_range") == n)


def test_seq_and_stamps_beyond_int64_are_refused(
    spawn: Any, router: Any, zsession: zenoh.Session
) -> None:
    keys, grids, status = _mapper(spawn, router, zsession, "--stale-timeout", "30")
    pub = matched_publisher(zsession, keys.scan, zenoh.Encoding(Scan.ENCODING))
    bad = [
        dataclasses.replace(make_scan(1), stamp_ns=2**64 - 1),
        dataclasses.replace(make_scan(2), stamp_ns=-(2**63)),
        dataclasses.replace(make_scan(3), seq=2**64 - 1),
    ]
    for n, scan in enumerate(bad, start=1):  # one at a time: none replaces another unmapped
        pub.put(encode_scan(scan))
        status.wait(functools.partial(_rejected, n=n))
    good = make_scan(4)
    pub.put(encode_scan(good))
    grid = grids.wait(lambda g: not g.stale)
    assert grid.scan_seq == 4 and grid.stamp_ns == good.stamp_ns
    s = status.wait(lambda s: s.fields["scans_in"] == 1).fields
    assert s["rejected"] == {"int_range": 3}
    assert [g.scan_seq for g in grids.values()] == [4]


def test_a_payload_larger_than_any_scan_is_refused_unread(
    spawn: Any, router: Any, zsession: zenoh.Session
) -> None:
    """One byte over MAX_SCAN_BYTES on the scan key: refused in Zenoh's thread by its size
    (``too_large``; decoded, it would be ``not_msgpack``), never copied into the mailbox, in
    the ledger; the next scan is mapped."""
    keys, grids, status = _mapper(spawn, router, zsession, "--stale-timeout", "30")
    pub = matched_publisher(zsession, keys.scan, zenoh.Encoding(Scan.ENCODING), block=True)
    pub.put(b"\xc1" * (MAX_SCAN_BYTES + 1))
    s = status.wait(lambda s: s.fields["rejected"].get("too_large") == 1)
    pub.put(encode_scan(make_scan(5)))
    grid = grids.wait(lambda g: not g.stale)
    assert grid.scan_seq == 5
    s = status.wait(lambda s: s.fields["scans_in"] == 1)
    now = MapperStatus.parse(s)
    assert now.rejected == {"too_large": 1} and now.received == 2 and now.errors == 0
    scans = now.streams["scan"]
    assert scans.received == 2 and scans.lost == {"too_large": 1}, scans


def test_more_scanners_than_a_grid_names_exit_2(spawn: Any, tmp_path: Path) -> None:
    toml = tmp_path / "many.toml"
    toml.write_text("".join(f"[mapper.scanners.s{i}]\nx = 0.0\n\n" for i in range(MAX_SOURCES + 1)))
    p = spawn(["-m", "mapper_service", "--no-multicast-scouting", "--settings", str(toml)])
    assert p.proc is not None and p.proc.wait(20) == 2
    p.stop()
    assert len(p.lines) == 1, p.lines
    assert f"{MAX_SOURCES + 1} scanners" in p.lines[0] and "at most 64" in p.lines[0]
