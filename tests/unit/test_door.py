"""common.door: every message's largest valid form passes its size limit, one byte more does
not, a door's rate ceiling lets a burst through and then its rate, and the consumers that use
it refuse an oversize payload without copying it out of Zenoh's buffer."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from common.door import (
    ENVELOPE,
    LATEST_BURST,
    MAX_ODOM_BYTES,
    MAX_SCAN_BYTES,
    STATUS_DOOR,
    Door,
    Limit,
    grid_age_bytes,
    grid_bytes,
    server_doors,
)
from common.grid_age import GridAge, encode_grid_age
from common.keys import Keys
from common.messages import (
    ECHOES,
    FRAME_ID_MAX,
    MAX_BEAMS,
    MAX_SOURCES,
    MAX_STATUS_BYTES,
    DeviceInfo,
    Scan,
    encode_grid,
    encode_scan,
)
from localmap.client import Subscription
from localmap.overview import Collector
from tests.support.messages import _grid


def test_the_largest_scan_fits_its_limit() -> None:
    n = MAX_BEAMS
    f4 = np.ones(n, np.float32)
    name = "x" * FRAME_ID_MAX
    scan = Scan(
        seq=2**63 - 1,
        stamp_ns=2**63 - 1,
        frame_id=name,
        angle_min=-3.0,
        angle_max=3.0,
        angle_increment=6.0 / n,
        range_min=0.02,
        range_max=60.0,
        ranges=f4,
        angles=f4,
        raw=np.ones(n, np.uint16),
        device=DeviceInfo(model=name, serial=name, firmware=name, protocol=name),
        intensities=f4,
        echo_ranges=np.ones(n * ECHOES, np.float32),
        echo_intensities=np.ones(n * ECHOES, np.float32),
        echo="strongest",
    )
    size = len(encode_scan(scan))
    assert size <= MAX_SCAN_BYTES < size + ENVELOPE


def test_the_largest_grids_and_age_layers_fit_theirs() -> None:
    side = 512
    name = "s" * (FRAME_ID_MAX - 3)
    sources = {f"{i:03d}{name}": "f" * FRAME_ID_MAX for i in range(MAX_SOURCES)}
    grid = _grid(side, side, seq=2**63 - 1, frame_id="m" * FRAME_ID_MAX, sources=sources)
    size = len(encode_grid(grid))
    assert side * side < size <= grid_bytes(side * side)
    age = GridAge(seq=1, stamp_ns=1, width=side, height=side, unit_s=0.1,
                  age=np.zeros(side * side, np.uint16))  # fmt: skip
    assert 2 * side * side < len(encode_grid_age(age)) <= grid_age_bytes(side * side)


def test_a_door_refuses_by_size_then_past_its_rate() -> None:
    now = [0.0]
    door = Door(Limit(100, max_rate=10.0, burst=3.0), clock=lambda: now[0])
    assert door.refusal(101) == "too_large"  # however slowly it comes
    assert [door.refusal(100) for _ in range(4)] == [None] * 3 + ["too_fast"]
    now[0] += 0.1  # one payload's worth at 10 a second
    assert [door.refusal(1) for _ in range(2)] == [None, "too_fast"]
    assert "101 bytes on k (at most 100)" in door.detail(101, "k")
    odom = Door(Limit(MAX_ODOM_BYTES), prefix="odom_")
    assert odom.refusal(MAX_ODOM_BYTES + 1) == "odom_too_large"
    assert all(odom.refusal(MAX_ODOM_BYTES) is None for _ in range(10_000))  # no ceiling


def test_the_servers_doors_hold_what_they_serve() -> None:
    doors = server_doors(2048 * 2048)
    assert doors["grid"].max_bytes == doors["costmap"].max_bytes == grid_bytes(2048 * 2048)
    assert doors["age"].max_bytes == grid_age_bytes(2048 * 2048)
    assert doors["scan"].max_bytes == MAX_SCAN_BYTES and doors["scan"].max_rate == 0
    assert doors["grid"].burst == LATEST_BURST and doors["status"] == STATUS_DOOR


@dataclass
class _Unread:
    """A payload that fails the test if anything but its length is asked for."""

    size: int

    def __len__(self) -> int:
        return self.size

    def to_bytes(self) -> bytes:
        pytest.fail("an oversize payload was copied")


@dataclass
class _Sample:
    payload: _Unread
    key_expr: str


def test_localmap_status_refuses_an_oversize_status_unread() -> None:
    keys = Keys("door")
    c = Collector(keys)
    c.on_status(_Sample(_Unread(MAX_STATUS_BYTES + 1), keys.status("mapper")))  # type: ignore[arg-type]
    assert c.rejected == 1 and not c.services


def test_a_client_subscription_counts_an_oversize_payload_in_its_ledger() -> None:
    sub: Subscription[object] = Subscription("p/grid", lambda b: b, max_bytes=10)
    sub.too_large(11, "p/grid")
    assert sub.malformed == {"too_large": 1} and sub.received == 1
    (ledger,) = sub.streams().values()
    assert ledger.received == 1 and ledger.lost == {"malformed": 1}


def test_localmap_record_refuses_an_oversize_scan_or_grid_unread() -> None:
    from localmap.record import Recorder

    keys = Keys("door")
    rec = Recorder(None, keys, None)  # type: ignore[arg-type]
    rec._callback("/scan")(_Sample(_Unread(MAX_SCAN_BYTES + 1), keys.scan))  # type: ignore[arg-type]
    grid = _Sample(_Unread(grid_bytes(16_000_000) + 1), keys.grid)
    rec._callback("/local_map")(grid)  # type: ignore[arg-type]
    assert rec.rejected == {"too_large": 2}
    streams = rec.streams()
    assert streams["scan"].lost == streams["grid"].lost == {"too_large": 1}
