"""Several scanners, one map, as a user runs them: named scanner services on two emulators, the
mapper fusing them, through a loopback router. Every wait is on a sample or a line."""

from __future__ import annotations

import dataclasses
import itertools
import math
import queue
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from common.keys import Keys, member, role_of
from common.messages import Grid, Scan, decode_grid, decode_scan, decode_status
from common.pose import Pose
from common.status import ScannerStatus, receive_status
from mapper_service.fusion import Fusion, ScannerMount
from mapper_service.grid import GridSpec
from scanner_service.emulator import DeviceConfig, Emulator, Faults
from scanner_service.emulator.world import default_world
from tests.conftest import Router, Service
from tests.support.samples import Samples, decoded, raw
from tests.support.services import start_scanner

_prefixes = itertools.count()
FRONT = ScannerMount("front", Pose(0.2))
REAR = ScannerMount("rear", Pose(-0.2, 0.0, math.pi))
STALE_S = 0.5


def _keys() -> Keys:
    return Keys(f"multi{next(_prefixes)}x{time.monotonic_ns() % 100000}")


def _emulator(tmp_path: Path, mount: ScannerMount) -> Emulator:
    world = dataclasses.replace(default_world(), pose=mount.pose)
    config = DeviceConfig(world=world, period=0.1, noise=False)
    return Emulator(config, link=tmp_path / mount.name, faults=Faults(seed=1))


@pytest.fixture
def emulators(tmp_path: Path) -> Iterator[dict[str, Emulator]]:
    emus = {m.name: _emulator(tmp_path, m) for m in (FRONT, REAR)}
    for e in emus.values():
        e.start()
    try:
        yield emus
    finally:
        for e in emus.values():
            e.stop()


def _scanner(spawn: type[Service], router: Router, keys: Keys, name: str, link: Path) -> Service:
    named = ("--name", name, "--prefix", keys.prefix, "--no-ros2")
    return start_scanner(spawn, link, *named, *router.client_args)


# --- the scanner's keys ---------------------------------------------------------------------


def test_a_named_scanner_publishes_under_its_name(
    emulators: dict[str, Emulator], router: Router, zsession: zenoh.Session, spawn: type[Service]
) -> None:
    keys = _keys()
    named = Samples(zsession, keys.scan_of("front"), decoded(decode_scan))
    unnamed = Samples(zsession, keys.scan, decoded(decode_scan))
    statuses = Samples(zsession, keys.status_all, raw)
    tokens: queue.Queue[str] = queue.Queue()
    zsession.liveliness().declare_subscriber(
        keys.alive_all, lambda s: tokens.put(str(s.key_expr)), history=True
    )
    ros = Samples(zsession, "scan/front", raw)
    svc = spawn(
        [
            "-m",
            "scanner_service",
            "--port",
            str(emulators["front"].link),
            "--name",
            "front",
            "--prefix",
            keys.prefix,
            *router.client_args,
        ]
    )
    line = svc.wait_for(r"scanner ready: publishing (\S+) and (\S+) ")
    assert line.groups() == (f"{keys.prefix}/scan/front", "scan/front")
    scan = named.wait()
    assert scan.frame_id == "front_laser" and scan.ranges.size == 682
    assert tokens.get(timeout=10) == keys.alive("scanner.front")
    assert keys.status(member("scanner", "front")) == f"{keys.prefix}/status/scanner.front"
    first = statuses.wait_arrival()
    key, payload = first.key, first.value
    assert key == keys.status("scanner.front") and role_of(key) == "scanner"
    status, typed = receive_status(key, payload)
    assert status.role == "scanner.front"
    assert isinstance(typed, ScannerStatus) and typed.name == "front"
    ros.wait()  # the LaserScan copy on its own bridge key
    assert unnamed.values() == []  # nothing on the unnamed key
    with pytest.raises(Exception, match="claims role"):  # nor may it speak for another
        receive_status(keys.status("scanner.rear"), payload)


def test_a_bad_scanner_name_exits_2_with_one_line(spawn: type[Service]) -> None:
    p = spawn(["-m", "scanner_service", "--port", "/dev/null", "--name", "front/left"])
    assert p.proc is not None and p.proc.wait(20) == 2
    p.stop()
    assert len(p.lines) == 1 and "scanner name 'front/left'" in p.lines[0]


# --- the mapper's --scanner -----------------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--scanner", "front"], "expected NAME=X,Y,YAW"),
        (["--scanner", "front=0.2,0"], "expected NAME=X,Y,YAW"),
        (["--scanner", "front=0.2,0,north"], "north is not a finite number"),
        (["--scanner", "front=0.2,0,0,sideways"], "only be 'upside-down'"),
        (["--scanner", "front.left=0,0,0"], "scanner name 'front.left'"),
        (["--scanner", "front=9,0,0"], "not inside"),
        (["--scanner", "a=0,0,0", "--scanner", "a=0.1,0,0"], "'a' is given twice"),
        (["--scanner", "a=0,0,0", "--mount-x", "0.2"], "with --scanner, give each"),
    ],
)
def test_bad_scanner_options_exit_2_with_one_line(
    spawn: type[Service], args: list[str], says: str
) -> None:
    p = spawn(["-m", "mapper_service", "--no-multicast-scouting", *args])
    assert p.proc is not None and p.proc.wait(20) == 2
    p.stop()
    assert len(p.lines) == 1, p.lines
    assert p.lines[0].startswith("localmap-mapper: error:") and says in p.lines[0]


# --- two scanners, one map --------------------------------------------------------------------


class Robot:
    """Two emulators with named scanner services, and the mapper fusing them."""

    def __init__(
        self,
        emulators: dict[str, Emulator],
        router: Router,
        session: zenoh.Session,
        spawn: type[Service],
        stale: float = STALE_S,
    ) -> None:
        self.keys = keys = _keys()
        self.emulators = emulators
        self.grids = Samples(session, keys.grid, decoded(decode_grid))
        self.scans = Samples(session, f"{keys.scan}/*", decoded(decode_scan))
        self.statuses = Samples(session, keys.status("mapper"), decoded(decode_status))
        self.mapper = spawn(
            [
                "-m",
                "mapper_service",
                "--prefix",
                keys.prefix,
                "--scanner",
                "front=0.2,0,0",
                "--scanner",
                f"rear=-0.2,0,{math.pi!r}",
                "--stale-timeout",
                f"{stale}",
                "--no-ros2",
                *router.client_args,
            ]
        )
        ready = self.mapper.wait_for(r"mapper ready: (.*) -> ").group(1)
        assert ready == f"{keys.scan}/front, {keys.scan}/rear"
        self.services = {
            name: _scanner(spawn, router, keys, name, e.link)  # type: ignore[arg-type]
            for name, e in emulators.items()
        }

    def scans_of(self, name: str) -> list[Scan]:
        return [
            a.value
            for a in self.scans.arrivals()
            if a.key == self.keys.scan_of(name) and isinstance(a.value, Scan)
        ]

    def check_fused(self, grid: Grid) -> None:
        """The grid is exactly the fusion of the fresh scanners' scans that made it: the scan
        with its stamp, and one of the other fresh scanners' recent scans."""
        fresh = [m for m in (FRONT, REAR) if grid.sources.get(m.name) == "fresh"]
        # (the scan may reach us after its grid: the two come by different paths)
        self.scans.lookup(lambda s: isinstance(s, Scan) and s.stamp_ns == grid.stamp_ns, 10.0)
        by = {m.name: self.scans_of(m.name)[-30:] for m in fresh}
        maker = [m for m in fresh if any(s.stamp_ns == grid.stamp_ns for s in by[m.name])]
        assert maker, "no scan with the grid's stamp"
        others = [m for m in fresh if m is not maker[0]]
        first = next(s for s in by[maker[0].name] if s.stamp_ns == grid.stamp_ns)
        candidates = itertools.product(*(by[m.name] for m in others))
        fusion = Fusion(GridSpec(), fresh)
        for combo in candidates:
            fusion.update(maker[0].name, first)
            for m, s in zip(others, combo, strict=True):
                fusion.update(m.name, s)
            if np.array_equal(fusion.grid(), grid.data):
                return
        pytest.fail(f"grid {grid.seq} is not the fusion of {[m.name for m in fresh]}'s scans")


def test_one_unplugged_drops_out_and_comes_back(
    emulators: dict[str, Emulator], router: Router, zsession: zenoh.Session, spawn: type[Service]
) -> None:
    robot = Robot(emulators, router, zsession, spawn)
    both = {"front": "fresh", "rear": "fresh"}
    grid: Grid = robot.grids.wait(lambda g: g.sources == both, timeout=30)
    robot.check_fused(grid)
    assert not grid.stale and grid.frame_id == "base_link"

    mark = robot.grids.mark()
    unplugged = time.monotonic()
    emulators["rear"].unplug()
    alone: Grid = robot.grids.wait(
        lambda g: g.sources == {"front": "fresh", "rear": "missing"}, after=mark
    )
    took = time.monotonic() - unplugged
    assert took < STALE_S + 1.0, f"the rear dropped out after {took:.2f} s"
    assert not alone.stale
    robot.check_fused(alone)  # the front's scan alone
    later = robot.grids.wait(lambda g: g.sources.get("front") == "fresh", after=robot.grids.mark())
    assert later.sources["rear"] == "missing"  # and it stays out while unplugged

    mark = robot.grids.mark()
    emulators["rear"].replug()
    back: Grid = robot.grids.wait(lambda g: g.sources == both, after=mark, timeout=30)
    robot.check_fused(back)

    # Both gone: one stale grid naming both missing; then both back.
    mark = robot.grids.mark()
    for e in emulators.values():
        e.unplug()
    stale: Grid = robot.grids.wait(lambda g: g.stale, after=mark)
    assert stale.sources == {"front": "missing", "rear": "missing"}
    assert (stale.data == 50).all()
    mark = robot.grids.mark()
    for e in emulators.values():
        e.replug()
    robot.grids.wait(lambda g: g.sources == both and not g.stale, after=mark, timeout=30)
    status = robot.statuses.wait(lambda st: st.fields.get("sources") == both)
    assert status.fields["mounts"] == {
        "front": {"x": 0.2, "y": 0.0, "yaw": 0.0, "upside_down": False, "z": 0.0},
        "rear": {"x": -0.2, "y": 0.0, "yaw": math.pi, "upside_down": False, "z": 0.0},
    }


# --- the demo ---------------------------------------------------------------------------------


def test_demo_with_two_scanners_comes_up_and_stops(spawn: type[Service]) -> None:
    import json
    import os
    import re
    import signal
    import urllib.request

    proc = spawn(["-m", "localmap", "demo", "--scanners", "2", "--http-port", "0", "--no-browser"])
    found = proc.wait_for(r"demo: processes (.*)").group(1)
    pids = {k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", found)}
    assert set(pids) == {
        "emulator_front",
        "emulator_rear",
        "scanner_front",
        "scanner_rear",
        "mapper",
        "viewer",
    }
    url = proc.wait_for(r"live map is at (http://\S+)", timeout=60).group(1)

    def info() -> dict[str, Any]:
        with urllib.request.urlopen(url + "info.json", timeout=5) as r:
            got: dict[str, Any] = json.loads(r.read())
        return got

    deadline = time.monotonic() + 30
    got = info()
    while not (
        [m["name"] for m in got["scanners"]] == ["front", "rear"]
        and all(m["fresh"] for m in got["scanners"])
        and all(got["services"].get(f"scanner.{n}", {}).get("alive") for n in ("front", "rear"))
    ):
        assert time.monotonic() < deadline, f"the viewer never saw both scanners: {got}"
        time.sleep(0.1)  # polling the page, as a browser does
        got = info()
    rear = got["scanners"][1]
    assert (rear["x"], rear["yaw"]) == (-0.2, pytest.approx(math.pi))
    assert "scanner" not in got["services"]  # no phantom unnamed scanner ...
    assert not any("no scanner" in b["text"] for b in got["banners"])  # ... nor its banner
    assert got["grid"] is not None and got["grid"]["frame_id"] == "base_link"
    assert proc.stop(signal.SIGINT) == 0
    for name, pid in pids.items():
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
            pytest.fail(f"{name} left behind")


# --- ROS 2: one frame per scanner ---------------------------------------------------------------


def test_the_static_transform_has_one_frame_per_scanner() -> None:
    from mapper_service.config import MapperSettings
    from mapper_service.tf import mount_transform
    from tests.support.messages import rotate

    flipped = ScannerMount("rear", Pose(-0.2, 0.1, math.pi, upside_down=True), frame_id="r")
    settings = MapperSettings(scanners=(FRONT, flipped), mount_z=0.1)
    msg = mount_transform(settings, stamp_ns=5)
    assert msg is not None
    frames = [(t.header.frame_id, t.child_frame_id) for t in msg.transforms]
    assert frames == [("base_link", "front_laser"), ("base_link", "r")]
    # each frame puts a scanner-frame point where that scanner's own grid spec maps it
    for t, m in zip(msg.transforms, (FRONT, flipped), strict=True):
        spec = source_spec_of(m)
        a, r = 0.7, 1.3
        (b,) = spec.beam_angles(np.array([a]))
        p = rotate(t.transform.rotation, np.array([r * math.cos(a), r * math.sin(a), 0.0]))
        tr = t.transform.translation
        want = [m.pose.x + r * math.cos(b), m.pose.y + r * math.sin(b), 0.1]
        np.testing.assert_allclose(p + np.array([tr.x, tr.y, tr.z]), want, atol=1e-12)
    assert mount_transform(dataclasses.replace(settings, ros2=False)) is None


def source_spec_of(m: ScannerMount) -> GridSpec:
    from mapper_service.fusion import source_spec

    return source_spec(GridSpec(), m)


def test_a_scanner_whose_token_goes_drops_out_at_once(
    emulators: dict[str, Emulator], router: Router, zsession: zenoh.Session, spawn: type[Service]
) -> None:
    robot = Robot(emulators, router, zsession, spawn, stale=60.0)  # no timeout can do it
    both = {"front": "fresh", "rear": "fresh"}
    robot.grids.wait(lambda g: g.sources == both, timeout=30)
    mark, status_mark = robot.grids.mark(), robot.statuses.mark()
    assert robot.services["rear"].stop() == 0  # the rear's board goes: its token with it
    alone: Grid = robot.grids.wait(
        lambda g: g.sources == {"front": "fresh", "rear": "missing"}, after=mark
    )
    robot.check_fused(alone)
    status = robot.statuses.wait(
        lambda st: st.fields.get("sources", {}).get("rear") == "missing", after=status_mark
    )
    assert status.fields["scanner_alive"] is False and status.state == "mapping"
