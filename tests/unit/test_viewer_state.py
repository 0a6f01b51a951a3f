"""The viewer's figures and banners (fake clocks), and its latest-only fan-out."""

from __future__ import annotations

import asyncio
import dataclasses
import json

import numpy as np
import pytest

from common.keys import MAX_SCANNERS
from common.messages import Grid, Status
from common.status import StatusError
from localmap.viewer.hub import Hub
from localmap.viewer.state import ViewerModel
from tests.support.messages import _scan


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _grid(seq: int, *, stale: bool = False, stamp_ns: int = 0, scan_seq: int = 0) -> Grid:
    return Grid(
        seq=seq,
        stamp_ns=stamp_ns,
        frame_id="laser",
        resolution=0.04,
        width=2,
        height=2,
        position=(0.0, 0.0, 0.0),
        data=np.zeros(4, np.int8),
        scan_seq=scan_seq,
        stale=stale,
    )


def _status(role: str, state: str = "ok", **fields: object) -> Status:
    return Status(role=role, stamp_ns=0, state=state, fields=dict(fields))


def _texts(state: ViewerModel) -> list[str]:
    return [b["text"] for b in state.banners()]


def test_quiet_when_everything_is_fine() -> None:
    clock = Clock()
    s = ViewerModel(clock=clock, wall_ns=lambda: 0)
    for role in ("scanner", "mapper"):
        s.on_alive(role, True)
    s.on_status(_status("scanner", "streaming", rate_hz=10.0))
    s.on_status(_status("mapper", "mapping", stale=False))
    s.on_grid(_grid(1))
    clock.t += 5
    s.on_status(_status("scanner", "streaming"))
    s.on_status(_status("mapper", "mapping"))
    s.on_grid(_grid(2))
    assert s.banners() == []


def test_missing_services_and_map_are_reported_after_the_grace_period() -> None:
    clock = Clock()
    s = ViewerModel(clock=clock, grace=3.0)
    assert s.banners() == []  # still starting
    clock.t += 3.5
    assert _texts(s) == [
        "no scanner found on the network",
        "no mapper found on the network",
        "waiting for a first map",
    ]


def test_stale_map_and_lost_liveliness_are_errors() -> None:
    clock = Clock()
    s = ViewerModel(clock=clock, wall_ns=lambda: 0)
    s.on_alive("scanner", True)
    s.on_alive("mapper", True)
    s.on_status(_status("mapper", "stale", stale=True, stale_reason="no valid scan for 0.5 s"))
    s.on_grid(_grid(3, stale=True))
    clock.t += 1
    s.on_alive("scanner", False)
    clock.t += 2
    banners = s.banners()
    assert [b["level"] for b in banners] == ["error", "error"]
    assert banners[0]["text"] == "scanner is gone: liveliness lost 2 s ago"
    assert banners[1]["text"] == "map is stale: no valid scan for 0.5 s"
    s.on_alive("scanner", True)  # back
    assert "scanner is gone" not in " ".join(_texts(s))


def test_no_new_map_and_silent_status() -> None:
    clock = Clock()
    s = ViewerModel(clock=clock, wall_ns=lambda: 0, no_map_after=2.0)
    s.on_alive("scanner", True)
    s.on_alive("mapper", True)
    s.on_status(_status("scanner", "reconnecting", last_error="device unplugged"))
    s.on_status(_status("mapper", "mapping"))
    s.on_grid(_grid(1))
    clock.t += 4
    texts = _texts(s)
    assert "no new map for 4 s" in texts
    assert "mapper: status 4 s old" in texts
    assert "scanner: status 4 s old" in texts
    s.on_status(_status("scanner", "reconnecting", last_error="device unplugged"))
    assert "scanner: reconnecting: device unplugged" in _texts(s)


def test_info_figures() -> None:
    clock = Clock()
    wall = [10_000_000_000]
    s = ViewerModel(clock=clock, wall_ns=lambda: wall[0])
    s.on_status(
        _status("scanner", "streaming", dropped=2, checksum_errors=1, reconnects=3, rate_hz=9.5)
    )
    s.on_status(_status("mapper", "mapping", dropped=0, rejected_total=4, build_ms_p50=0.8))
    for i in range(11):
        stamp = wall[0] - 50_000_000  # the grid carries its scan's seq and stamp
        s.on_scan(dataclasses.replace(_scan(), seq=i, stamp_ns=stamp))
        clock.t += 0.025
        s.on_grid(_grid(i, stamp_ns=stamp, scan_seq=i))
        clock.t += 0.075
    info = s.info(clients=2)
    json.dumps(info, allow_nan=False)  # the page gets it as JSON
    f = info["figures"]
    assert f["scan_rate_hz"] == 10.0
    assert f["map_rate_hz"] == 10.0
    assert f["scan_to_map_ms"] == 25.0
    assert f["age_ms"] == 50.0
    assert (f["scanner_dropped"], f["checksum_errors"], f["reconnects"]) == (2, 1, 3)
    assert (f["mapper_dropped"], f["rejected"], f["build_ms_p50"]) == (0, 4, 0.8)
    assert info["grid"]["seq"] == 10
    assert info["clients"] == 2
    assert set(info["services"]) == {"scanner", "mapper"}


def test_mount_from_the_mappers_status() -> None:
    s = ViewerModel()
    assert (s.mount().x, s.mount().yaw) == (0.0, 0.0)
    with pytest.raises(StatusError):  # a status that does not fit the mapper's is refused whole
        s.on_status(_status("mapper", "mapping", mount={"x": 0.5, "y": "bad", "yaw": 1.0}))
    assert (s.mount().x, s.mount().yaw) == (0.0, 0.0)
    s.on_status(_status("mapper", "mapping", mount={"x": 0.5, "yaw": 1.0, "upside_down": True}))
    m = s.mount()
    assert (m.x, m.y, m.yaw, m.upside_down) == (0.5, 0.0, 1.0, True)


def test_hub_gives_a_slow_client_the_latest_frame_only() -> None:
    async def scenario() -> None:
        hub = Hub(asyncio.get_running_loop())
        hub.publish("grid", b"g0")
        c = hub.join()  # primed with what is already there
        for i in range(1, 6):
            hub.publish("grid", f"g{i}".encode())
            hub.publish("scan", f"s{i}".encode())
        hub.publish("info", "{}")
        assert await c.take() == [b"g5", b"s5", "{}"]
        assert c.skipped == 9  # g0..g4 and s1..s4 were replaced before being read
        hub.publish_threadsafe("grid", b"g6")
        assert await asyncio.wait_for(c.take(), 1.0) == [b"g6"]
        hub.leave(c)
        assert hub.clients == set()
        assert hub.latest("grid") == b"g6"
        assert hub.totals() == (0, 9)

    asyncio.run(scenario())


def test_several_scanners_rates_mounts_and_the_cap() -> None:
    clock = Clock()
    s = ViewerModel(clock=clock, wall_ns=lambda: 0)
    mounts = {
        "front": {"x": 0.2, "y": 0.0, "yaw": 0.0},
        "rear": {"x": -0.2, "y": 0.1, "yaw": 3.0, "upside_down": True},
    }
    s.on_status(_status("mapper", "mapping", mount={"x": 0.5}, mounts=mounts))
    front, rear = s.mount("front"), s.mount("rear")
    assert (front.x, front.y, front.yaw, front.upside_down) == (0.2, 0.0, 0.0, False)
    assert (rear.x, rear.y, rear.yaw, rear.upside_down) == (-0.2, 0.1, 3.0, True)
    assert s.mount("side").x == s.mount().x == 0.5  # not fused: the single mount
    s.on_status(_status("scanner.front", "streaming", dropped=1, checksum_errors=2))
    s.on_status(_status("scanner.rear", "streaming", dropped=3, reconnects=1))
    for i in range(11):  # front at 10 Hz, rear at 5 Hz; each scan's grid 20 ms later
        scan = dataclasses.replace(_scan(), seq=i, stamp_ns=1000 + i)
        s.on_scan(scan, "front")
        if i % 2 == 0:  # the same seq from another scanner is another scan
            s.on_scan(dataclasses.replace(scan, stamp_ns=5000 + i), "rear")
        clock.t += 0.02
        s.on_grid(_grid(i, stamp_ns=1000 + i, scan_seq=i))
        clock.t += 0.08
    f = s.info()["figures"]
    assert f["scan_rates_hz"] == {"front": 10.0, "rear": 5.0}
    assert f["scan_rate_hz"] == 15.0  # the total, as the page says
    assert f["scan_to_map_ms"] == 20.0  # matched by (seq, stamp), not by another scan's seq
    assert (f["scanner_dropped"], f["checksum_errors"], f["reconnects"]) == (4, 2, 1)
    # Names the mapper fuses are always taken; at most MAX_SCANNERS others.
    others = [f"x{i}" for i in range(MAX_SCANNERS)]
    for name in others:
        assert s.admit_scanner(name)
        s.on_scan(_scan(), name)
    assert not s.admit_scanner("one-too-many")
    assert s.admit_scanner("x0") and s.admit_scanner("rear") and s.admit_scanner("")
