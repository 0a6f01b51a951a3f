"""``localmap demo``: four processes that come up, serve a map, and always go away together."""

from __future__ import annotations

import os
import signal
import socket
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import Service
from tests.support.demo import Demo

ROLES = {"emulator", "scanner", "mapper", "viewer"}


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _assert_all_gone(demo: Demo) -> None:
    left = {name: pid for name, pid in demo.pids.items() if _alive(pid)}
    assert not left, f"processes left behind: {left}"
    assert not demo.link.exists() and not demo.link.parent.exists(), "pty link left behind"
    with socket.socket() as s, pytest.raises(ConnectionRefusedError):
        s.connect(("127.0.0.1", demo.port()))


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_demo_serves_a_map_and_stops_cleanly(spawn: type[Service], sig: int) -> None:
    demo = Demo(spawn)
    assert set(demo.pids) == ROLES
    info = demo.wait_info(lambda i: i["grid"] is not None and i["figures"]["scan_rate_hz"] > 0)
    assert (info["grid"]["width"], info["grid"]["height"]) == (300, 300)
    demo.wait_info(
        lambda i: all(i["services"].get(r, {}).get("alive") for r in ROLES - {"emulator"})
    )
    assert demo.proc.stop(sig) == 0
    assert "demo: stopped" in demo.proc.lines
    _assert_all_gone(demo)


def test_a_dead_child_stops_the_demo_and_is_named(spawn: type[Service]) -> None:
    demo = Demo(spawn)
    os.kill(demo.pids["mapper"], signal.SIGKILL)
    assert demo.proc.wait(20) == 1
    demo.proc.stop()
    said = [ln for ln in demo.proc.lines if "stopped unexpectedly" in ln]
    assert said and said[0].startswith("demo: mapper stopped unexpectedly (killed by SIGKILL")
    _assert_all_gone(demo)


def test_bad_port_is_refused(spawn: type[Service]) -> None:
    p = spawn(["-m", "localmap", "demo", "--http-port", "70000"])
    assert p.wait(20) == 2
    p.stop()
    assert any("is not a TCP port" in ln for ln in p.lines)


def test_two_scanners_are_two_emulated_devices_with_their_own_serials(tmp_path: Path) -> None:
    from localmap.demo import DEMO_SCANNERS, _children

    children = _children(tmp_path, ["-m", "client"], 0, scanners=2)
    emulators = [c for c in children if c.name.startswith("emulator_")]
    assert [c.name for c in emulators] == [f"emulator_{m.name}" for m in DEMO_SCANNERS]
    serials = [c.args[c.args.index("--serial") + 1] for c in emulators]
    assert len(set(serials)) == 2, serials
    one = _children(tmp_path, ["-m", "client"], 0)
    assert "--serial" not in one[0].args  # one scanner: the emulator's own default, as before


def test_a_model_with_intensities_streams_them_in_the_demo(tmp_path: Path) -> None:
    from localmap.demo import _children
    from scanner_service.emulator.models import MODELS

    def scanner_args(name: str) -> list[str]:
        children = _children(tmp_path, ["-m", "client"], 0, model=MODELS[name])
        return next(c.args for c in children if c.name == "scanner")

    assert "--intensity" in scanner_args("UST-10LX")  # the viewer's intensity toggle works
    assert "--intensity" not in scanner_args("URG-04LX-UG01")  # which has none to stream


def test_driving_the_demo_moves_every_emulator_as_one_robot_with_odometry(tmp_path: Path) -> None:
    from localmap.demo import DRIVE_MEMORY_S, Driving, _children

    drive = Driving("circle", 1_800_000_000_000_000_000)
    children = _children(tmp_path, ["-m", "client"], 0, scanners=2, drive=drive)
    front, rear = (c.args for c in children if c.name.startswith("emulator_"))
    for args in (front, rear):  # one pattern, one start: the two scanners move as one body
        assert args[args.index("--drive") + 1] == "circle"
        assert args[args.index("--drive-start") + 1] == str(drive.start_ns)
    assert "--odom" in front and "--odom" not in rear  # one odometry for one robot
    assert front[front.index("--odom") + 1 :][:2] == ["-m", "client"]  # its Zenoh flags
    (mapper,) = (c.args for c in children if c.name == "mapper")
    assert mapper[mapper.index("--memory") + 1] == f"{DRIVE_MEMORY_S:g}"
    still = _children(tmp_path, ["-m", "client"], 0)
    assert not any("--drive" in c.args or "--memory" in c.args for c in still)


def test_demo_drive_maps_a_moving_robot_with_memory(spawn: type[Service]) -> None:
    demo = Demo(spawn, "--drive", "spin")
    assert "the robot drives: spin, with odometry" in "\n".join(demo.proc.lines)

    def deskewing(info: dict[str, Any]) -> bool:
        figures = info["services"].get("mapper", {}).get("figures", {})
        moving = int(figures.get("deskewed", "0")) > 0 and int(figures.get("odom", "0")) > 0
        return moving and info["grid"] is not None  # and the page has a map to show

    demo.wait_info(deskewing, timeout=60)
    assert demo.proc.stop(signal.SIGINT) == 0
    _assert_all_gone(demo)


def test_demo_model_lists_the_models_and_how_each_connects(spawn: type[Service]) -> None:
    from scanner_service.emulator.models import MODELS

    p = spawn(["-m", "localmap", "demo", "--model"])
    assert p.wait(20) == 0
    p.stop()
    rows = {ln.split()[0]: ln for ln in p.lines if ln.split()}
    assert set(rows) == set(MODELS)
    assert "--port socket://192.168.0.10:10940" in rows["UST-10LX"]
    assert "--port /dev/ttyACM0" in rows["URG-04LX-UG01"]


def test_demo_runs_the_whole_stack_on_an_ethernet_model(spawn: type[Service]) -> None:
    demo = Demo(spawn, "--model", "UST-10LX")
    assert demo.model == "UST-10LX" and demo.port_url.startswith("socket://127.0.0.1:")
    info = demo.wait_info(lambda i: i["grid"] is not None and i["figures"]["scan_rate_hz"] > 0)
    assert (info["grid"]["width"], info["grid"]["height"]) == (300, 300)
    demo.proc.wait_for(r"\[scanner\] .*streaming from socket://127\.0\.0\.1:\d+: UST-10LX")
    assert demo.proc.stop(signal.SIGINT) == 0
    left = {name: pid for name, pid in demo.pids.items() if _alive(pid)}
    assert not left, f"processes left behind: {left}"
