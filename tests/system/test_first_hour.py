"""A new user's first hour: after ``localmap demo``, every tool finds it with no flags, and
nothing leaves loopback unless asked.

The end-to-end test runs in a network namespace that has only a loopback interface, made by
the test and always deleted: there, ``localmap demo`` holds the router on 127.0.0.1:7447, and
``localmap status``, ``snapshot`` and ``record`` run with no Zenoh flag at all. A thread
samples the namespace's sockets with ``ss`` the whole time.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import shutil
import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from common.router import DEFAULT_LISTEN, LoopbackRouter, free_port, router_config
from common.zenoh_setup import DEFAULT_ROUTER, ZenohOptions, zenoh_config
from tests.conftest import Router, Service

_names = itertools.count()
needs_netns = pytest.mark.skipif(
    not (
        hasattr(os, "geteuid") and os.geteuid() == 0 and shutil.which("ip") and shutil.which("ss")
    ),
    reason="network namespaces need root, ip and ss (iproute2)",
)


def _get(conf: object, key: str) -> object:
    return json.loads(conf.get_json(key))  # type: ignore[attr-defined]


def test_no_flags_means_a_peer_of_the_local_router_on_loopback_that_scouts_nothing() -> None:
    conf = zenoh_config(ZenohOptions(), env={})
    assert _get(conf, "mode") == "peer"
    assert _get(conf, "connect/endpoints") == [DEFAULT_ROUTER] == ["tcp/127.0.0.1:7447"]
    assert _get(conf, "listen/endpoints") == ["tcp/127.0.0.1:0"]  # nothing beyond loopback
    assert _get(conf, "scouting/multicast/enabled") is False
    assert _get(conf, "scouting/gossip/enabled") is True  # the router names the other peers
    assert _get(conf, "connect/exit_on_failure") is True  # no router: say so, try again


def test_a_peer_listens_on_loopback_only_unless_told() -> None:
    conf = zenoh_config(ZenohOptions(mode="peer"), env={})
    assert _get(conf, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert _get(conf, "scouting/multicast/enabled") is False
    told = zenoh_config(ZenohOptions(mode="peer", listen=("tcp/0.0.0.0:7447",)), env={})
    assert _get(told, "listen/endpoints") == ["tcp/0.0.0.0:7447"]
    asked = zenoh_config(ZenohOptions(mode="peer", multicast_scouting=True), env={})
    assert _get(asked, "scouting/multicast/enabled") is True


def test_the_router_listens_on_loopback_and_scouts_nothing() -> None:
    conf = router_config(ZenohOptions())
    assert _get(conf, "mode") == "router"
    assert _get(conf, "listen/endpoints") == [DEFAULT_LISTEN]
    assert _get(conf, "scouting/multicast/enabled") is False


def test_a_config_file_keeps_its_own_choices(tmp_path: Path) -> None:
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "peer", scouting: { multicast: { enabled: true } } }')
    conf = zenoh_config(ZenohOptions(config=str(f)), env={})
    assert _get(conf, "mode") == "peer"
    assert _get(conf, "scouting/multicast/enabled") is True


def test_a_service_waits_for_its_router_and_says_how_to_start_one(spawn: type[Service]) -> None:
    port = free_port()  # nothing listens there yet
    mapper = spawn(["-m", "mapper_service", "-m", "client", "-e", f"tcp/127.0.0.1:{port}"])
    line = mapper.wait_for(r"waiting for a Zenoh router at (\S+) \((.*)\)")
    assert line[1] == f"tcp/127.0.0.1:{port}" and "localmap router" in line[2]
    with LoopbackRouter(port):
        mapper.wait_for(r"mapper ready")
    assert mapper.stop() == 0


def test_record_that_captured_nothing_fails_and_says_where_it_looked(
    spawn: type[Service], router: Router, tmp_path: Path
) -> None:
    out = tmp_path / "s.mcap"
    args = ["--duration", "0.5", "--prefix", "nobody", *router.client_args]
    rec = spawn(["-m", "localmap", "record", str(out), *args])
    assert rec.wait(30) == 1
    rec.stop()
    last = rec.lines[-1]
    assert last.startswith("localmap record: error: recorded nothing"), rec.lines
    assert "nobody/scan" in last and router.endpoint in last and "'nobody'" in last


def test_replay_keeps_off_the_ros2_topics_unless_asked(spawn: type[Service]) -> None:
    p = spawn(["-m", "localmap", "replay", "--help"])
    assert p.wait(20) == 0
    text = " ".join(p.lines)
    assert "--ros2 " in text and "default: off" in text
    assert "default: )" not in text


@pytest.fixture
def lone_host() -> Iterator[str]:
    """A network namespace with nothing but loopback."""
    ns = f"lmfirst{os.getpid() % 100000}{next(_names)}"
    try:
        subprocess.run(["ip", "netns", "add", ns], check=True, capture_output=True, text=True)
    except subprocess.CalledProcessError as e:
        pytest.skip(f"cannot make a network namespace here: {e.stderr.strip()}")
    try:
        subprocess.run(["ip", "-n", ns, "link", "set", "lo", "up"], check=True)
        yield ns
    finally:
        subprocess.run(["ip", "netns", "del", ns], capture_output=True, check=False)


class SocketWatch:
    """Samples every socket in a namespace until stopped: UDP ones and TCP listeners."""

    def __init__(self, ns: str) -> None:
        self.ns = ns
        self.udp: set[str] = set()
        self.listeners: set[str] = set()
        self.samples = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _ss(self, *flags: str) -> list[str]:
        out = subprocess.run(
            ["ip", "netns", "exec", self.ns, "ss", "-H", "-n", *flags],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        return [ln for ln in out.splitlines() if ln.strip()]

    def _run(self) -> None:
        while not self._stop.is_set():
            self.udp.update(self._ss("-u", "-a"))
            self.listeners.update(ln.split()[3] for ln in self._ss("-t", "-l"))
            self.samples += 1
            self._stop.wait(0.05)

    def __enter__(self) -> SocketWatch:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)


def _tool(ns: str, *args: str) -> Service:
    return Service(["-m", "localmap", *args], prefix=["ip", "netns", "exec", ns], name=args[0])


@needs_netns
def test_the_tools_find_the_demo_with_no_flags_and_nothing_leaves_loopback(
    lone_host: str, tmp_path: Path
) -> None:
    ns = lone_host
    started: list[Service] = []
    try:
        with SocketWatch(ns) as watch:
            demo = _tool(ns, "demo", "--no-browser", "--http-port", "0")
            started.append(demo)
            demo.wait_for(r"live map is at (http://\S+)", timeout=60)
            assert any("Zenoh router on tcp/127.0.0.1:7447" in ln for ln in demo.lines)

            status = _tool(ns, "status")
            started.append(status)
            assert status.wait(30) == 0, status.output()
            rows = {ln.split()[0]: ln for ln in status.lines if ln[:1].isalpha()}
            assert "streaming" in rows["scanner"] and "mapping" in rows["mapper"], status.output()
            # the loss ledger of each stream, at each end: the scanner's scans out, the
            # mapper's in and its grids out, the viewer's in
            ledger = {tuple(ln.split()[:3]) for ln in status.lines if ln.startswith("  ")}
            assert {
                ("scan", "scanner", "published"),
                ("scan", "mapper", "received"),
                ("grid", "mapper", "published"),
                ("grid", "viewer", "received"),
            } <= ledger, status.output()

            png = tmp_path / "map.png"
            snap = _tool(ns, "snapshot", "--out", str(png))
            started.append(snap)
            assert snap.wait(30) == 0, snap.output()
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

            mcap = tmp_path / "s.mcap"
            rec = _tool(ns, "record", str(mcap), "--duration", "4")
            started.append(rec)
            assert rec.wait(60) == 0, rec.output()
            m = re.search(r"wrote \S+: (\d+) scans, (\d+) grids", rec.output())
            assert m is not None, rec.output()
            assert int(m[1]) > 10 and int(m[2]) > 10, m[0]
            assert demo.stop() == 0
    finally:
        for s in started:
            s.stop()
    assert watch.samples > 10, "the socket watch did not run"
    assert not watch.udp, f"UDP sockets opened (scouting?): {sorted(watch.udp)}"
    beyond = {a for a in watch.listeners if not a.startswith(("127.0.0.1:", "[::1]:"))}
    assert not beyond, f"listening beyond loopback: {sorted(beyond)}"
    assert "127.0.0.1:7447" in watch.listeners
