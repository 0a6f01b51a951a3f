"""The viewer's figures and banners (fake clocks), and its latest-only fan-out."""

from __future__ import annotations

import asyncio
import dataclasses
import json

import numpy as np
import pytest

from common.messages import Grid, Status
from common.status import StatusError
from localmap.viewer.hub import Hub
from localmap.viewer.state import ViewerState
from tests.test_viewer_frames import _scan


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


def _texts(state: ViewerState) -> list[str]:
    return [b["text"] for b in state.banners()]


def test_quiet_when_everything_is_fine() -> None:
    clock = Clock()
    s = ViewerState(clock=clock, wall_ns=lambda: 0)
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
    s = ViewerState(clock=clock, grace=3.0)
    assert s.banners() == []  # still starting
    clock.t += 3.5
    assert _texts(s) == [
        "no scanner found on the network",
        "no mapper found on the network",
        "waiting for a first map",
    ]


def test_stale_map_and_lost_liveliness_are_errors() -> None:
    clock = Clock()
    s = ViewerState(clock=clock, wall_ns=lambda: 0)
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
    s = ViewerState(clock=clock, wall_ns=lambda: 0, no_map_after=2.0)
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
    s = ViewerState(clock=clock, wall_ns=lambda: wall[0])
    s.on_status(
        _status("scanner", "streaming", dropped=2, checksum_errors=1, reconnects=3, rate_hz=9.5)
    )
    s.on_status(_status("mapper", "mapping", dropped=0, rejected_total=4, build_ms_p50=0.8))
    for i in range(11):
        s.on_scan(dataclasses.replace(_scan(), seq=i))
        clock.t += 0.025
        s.on_grid(_grid(i, stamp_ns=wall[0] - 50_000_000, scan_seq=i))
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
    s = ViewerState()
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
