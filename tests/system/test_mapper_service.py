"""The mapper service over Zenoh: a real subprocess, a Python router on loopback, and a test
session that publishes scans and watches grids and status. Every wait is on an event (a sample,
a log line, a matching subscriber), never a fixed sleep."""

from __future__ import annotations

import signal
from collections.abc import Callable, Iterator
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh

from common.messages import (
    MAX_BEAMS,
    Grid,
    Status,
    decode_grid,
    encode_scan,
)
from mapper_service.grid import GridSpec, build_grid
from tests.support.rig import ANGLES, Rig, make_scan


@pytest.fixture
def rig(spawn: Any, router: Any, zsession: zenoh.Session) -> Iterator[Callable[..., Rig]]:
    def make(*args: str) -> Rig:
        return Rig(spawn, router, zsession, *args)

    yield make


def test_maps_a_scan_and_answers_a_late_joiner(rig: Callable[..., Rig], router: Any) -> None:
    r = rig("--stale-timeout", "30")
    scan = make_scan(7)
    grid = r.send_scan(scan)
    expected = build_grid(scan.ranges, scan.angles, 0.02, 5.6, GridSpec())
    np.testing.assert_array_equal(grid.data, expected)
    assert (grid.width, grid.height, grid.resolution) == (300, 300, 0.04)
    assert grid.position == (-6.0, -6.0, 0.0) and grid.orientation == (0.0, 0.0, 0.0, 1.0)
    assert grid.stamp_ns == scan.stamp_ns and grid.frame_id == "laser" and not grid.stale
    assert (grid.values.free, grid.values.occupied, grid.values.unknown) == (0, 100, 50)
    # A late joiner: a new session's get returns the latest grid at once.
    with router.client() as late:
        replies = list(late.get(r.keys.grid, timeout=5.0))
    assert len(replies) == 1 and replies[0].ok is not None
    sample = replies[0].ok
    assert str(sample.encoding) == Grid.ENCODING
    got = decode_grid(sample.payload.to_bytes())
    assert got.seq == grid.seq and got.scan_seq == 7
    np.testing.assert_array_equal(got.data, expected)
    assert r.proc.stop() == 0  # SIGINT: clean exit


def _bad_payloads() -> list[tuple[str, bytes]]:
    good = msgpack.unpackb(encode_scan(make_scan(0)), raw=False)

    def variant(**changes: Any) -> bytes:
        m = {**good, **changes}
        for k, v in changes.items():
            if v is None:
                del m[k]
        out = msgpack.packb(m, use_bin_type=True)
        assert isinstance(out, bytes)
        return out

    nan_angles = ANGLES.copy()
    nan_angles[3] = np.nan
    many = np.zeros(MAX_BEAMS + 1, np.float32).tobytes()
    return [
        ("not_msgpack", b"\xc1 definitely not msgpack"),
        ("schema", variant(schema="localmap.Grid")),
        ("version", variant(version=2)),
        ("missing_field", variant(range_max=None)),
        ("field_type", variant(seq="seven")),
        ("array_size", variant(ranges=good["ranges"][:-4])),  # ranges and angles differ
        ("array_size", variant(ranges=good["ranges"] + b"\x00\x00")),  # not whole float32s
        ("non_finite_angles", variant(angles=nan_angles.tobytes())),
        ("too_many_beams", variant(ranges=many, angles=many, raw=b"")),
    ]


def _rejected_at_least(kind: str, n: int) -> Callable[[Status], bool]:
    return lambda s: bool(s.fields["rejected"].get(kind, 0) >= n)


def test_bad_input_is_rejected_counted_and_the_next_scan_mapped(rig: Callable[..., Rig]) -> None:
    r = rig("--stale-timeout", "30")
    r.send_scan(make_scan(1))
    counts: dict[str, int] = {}
    good = [1]
    for i, (kind, payload) in enumerate(_bad_payloads(), start=2):
        counts[kind] = counts.get(kind, 0) + 1
        r.send(payload)
        # Wait until the mapper has taken and rejected it: the first of a kind is logged at
        # once; a repeat is only counted (the log is rate-limited), so wait for the status.
        if counts[kind] == 1:
            r.proc.wait_for(rf"rejected scan \(kind={kind}\)")
        else:
            r.wait_status(_rejected_at_least(kind, counts[kind]))
        assert r.send_scan(make_scan(i)).scan_seq == i  # the next good scan is still mapped
        good.append(i)
    status = r.wait_status(lambda s: s.fields["scans_in"] == len(good))
    assert status.fields["rejected"] == counts
    assert status.fields["rejected_total"] == 9
    assert status.fields["grids_out"] == len(good)  # no grid for any bad payload
    assert [g.scan_seq for g in r.grids.values() if not g.stale] == good
    for kind in counts:  # logged once per kind
        assert sum(f"(kind={kind})" in line for line in r.proc.lines) == 1


def test_angles_come_from_the_message(rig: Callable[..., Rig]) -> None:
    r = rig("--stale-timeout", "30")
    # metadata that disagrees with the angles: the angles win
    odd = np.linspace(-1.0, 0.5, 100).astype(np.float32) ** 3
    ranges = np.full(100, 2.0, np.float32)
    scan = make_scan(5, ranges, angles=odd, angle_min=-3.0, angle_max=3.0, angle_increment=0.5)
    grid = r.send_scan(scan)
    np.testing.assert_array_equal(grid.data, build_grid(ranges, odd, 0.02, 5.6, GridSpec()))


def test_stale_after_timeout_then_resumes(rig: Callable[..., Rig]) -> None:
    r = rig("--stale-timeout", "0.3")
    first = r.send_scan(make_scan(1))
    stale = r.grids.next(lambda g: g.stale)
    assert stale.scan_seq == 1 and bool(np.all(stale.data == 50)) and stale.seq == first.seq + 1
    status = r.wait_status(lambda s: s.state == "stale")
    assert status.fields["stale"] is True and "no valid scan" in status.fields["stale_reason"]
    grid = r.send_scan(make_scan(2))  # resumes
    assert not grid.stale and grid.seq == stale.seq + 1
    # one stale grid only, though waiting for the status took longer than the timeout
    after_first = [g for g in r.grids.values() if g.seq > first.seq and g.seq < grid.seq]
    assert [g.stale for g in after_first] == [True]
    r.proc.wait_for(r"resumed: mapping scans again")  # (rate-limited: maybe already after start-up)


def test_stale_when_the_scanner_token_goes(rig: Callable[..., Rig], router: Any) -> None:
    r = rig("--stale-timeout", "60")
    with router.client() as scanner:
        token = scanner.liveliness().declare_token(r.keys.alive("scanner"))
        r.wait_status(lambda s: s.fields["scanner_alive"] is True)
        r.send_scan(make_scan(1))
        token.undeclare()
        stale = r.grids.next(lambda g: g.stale)
    assert bool(np.all(stale.data == 50))
    status = r.wait_status(lambda s: s.state == "stale")
    assert "liveliness" in status.fields["stale_reason"]
    assert status.fields["scanner_alive"] is False
    # A scan after the token went (one sent just before it, overtaken by the token's deletion)
    # leaves the map stale; with the token back, the next scan is mapped.
    with router.client() as scanner:
        late = r.grids.mark()
        r.send(encode_scan(make_scan(2)))
        r.wait_status(lambda s: s.fields["rejected"].get("scanner_gone") == 1)
        assert not r.grids.values(after=late)  # nothing published: the map stays stale
        back = scanner.liveliness().declare_token(r.keys.alive("scanner"))
        r.wait_status(lambda s: s.fields["scanner_alive"] is True)
        assert not r.send_scan(make_scan(3)).stale
        back.undeclare()


def test_drop_policy_maps_the_newest(rig: Callable[..., Rig]) -> None:
    # A big fine grid makes each scan slow to map, so a burst of scans must overflow the slot
    # (a burst no device sends: no rate ceiling, which would refuse most of it).
    r = rig(
        "--width", "1000", "--height", "1000", "--resolution", "0.01", "--stale-timeout", "30",
        "--max-scan-rate", "0",
    )  # fmt: skip
    rng = np.random.default_rng(0)
    n = 200
    payloads = [
        encode_scan(make_scan(i, rng.uniform(0.3, 5.0, ANGLES.size).astype(np.float32)))
        for i in range(n)
    ]
    block = r.session.declare_publisher(
        r.keys.scan, congestion_control=zenoh.CongestionControl.BLOCK
    )
    for p in payloads:
        block.put(p)
    # every scan was either mapped or dropped (replaced by a newer one); none waits in a queue
    status = r.wait_status(
        lambda s: s.fields["received"] == n and s.fields["scans_in"] + s.fields["dropped"] == n,
        timeout=30,
    )
    assert status.fields["dropped"] > 0 and status.fields["scans_in"] < n
    # the newest scan was mapped: the latest grid (asked for, so none is lost on the way) is it
    replies = list(r.session.get(r.keys.grid, timeout=5.0))
    assert len(replies) == 1 and replies[0].ok is not None
    latest = decode_grid(replies[0].ok.payload.to_bytes())
    assert latest.scan_seq == n - 1 and not latest.stale
    # grids came out newest-first, never an older scan after a newer one (Zenoh's congestion
    # control may thin the 1 MB grids on their way to this subscriber, so count loosely)
    mapped = [g.scan_seq for g in r.grids.values() if not g.stale]
    assert mapped == sorted(mapped) and len(mapped) <= status.fields["scans_in"]


def test_status_fields(rig: Callable[..., Rig]) -> None:
    r = rig(
        "--stale-timeout", "30", "--values", "ros", "--mount-x", "0.25", "--upside-down",
        "--mount-z", "0.3",
    )  # fmt: skip
    grid = r.send_scan(make_scan(3, np.full(ANGLES.size, np.inf, np.float32)))
    assert grid.values.unknown == -1 and int(grid.data.min()) == -1
    s = r.wait_status(lambda s: s.fields["scans_in"] >= 1)
    assert s.role == "mapper" and s.state == "mapping"
    for name in ("received", "grids_out", "dropped", "rejected", "build_ms_p50", "build_ms_p99"):
        assert name in s.fields
    assert s.fields["build_ms_p50"] > 0
    mount = {"x": 0.25, "y": 0.0, "yaw": 0.0, "upside_down": True, "z": 0.3}  # z: --mount-z
    assert s.fields["mount"] == mount
    assert r.proc.stop(signal.SIGTERM) == 0


@pytest.mark.parametrize(
    "args",
    [
        ["--resolution", "-1"],
        ["--width", "many"],
        ["--connect", "nonsense"],
        ["--prefix", "/bad"],
        ["--mount-x", "100"],
        ["--values", "rainbow"],
        ["--footprint", "1,2,3"],
        ["--footprint", "0,0;1,1;1,0;0,1"],  # a polygon whose edges cross
        ["--footprint", "0,0;1,1"],  # two vertices
        ["--inflation-radius", "-1"],
        ["--shadow-angle", "95"],
    ],
)
def test_bad_command_line_exits_2_with_one_line(spawn: Any, args: list[str]) -> None:
    proc = spawn(["-m", "mapper_service", "--no-multicast-scouting", *args])
    code = proc.proc.wait(20)
    proc.stop()
    assert code == 2
    assert len(proc.lines) == 1 and proc.lines[0].startswith("localmap-mapper: error:")
