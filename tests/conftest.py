"""Shared fixtures: a Python Zenoh router on a free loopback port, and service subprocesses
that are waited for by their ready line and always stopped."""

from __future__ import annotations

import queue
import re
import signal
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
import zenoh
import zenoh.ext

from bench.netns import Boards, NetnsUnavailable
from common.router import LoopbackRouter, free_port
from localmap.demo.supervise import Child, ChildFailed
from scanner_service.emulator import DeviceConfig, Emulator
from scanner_service.scip import ScanReply
from scanner_service.scip.parser import parse_reply

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "tests" / "data" / "scip"

__all__ = ["FIXTURES", "ROOT", "Router", "Service", "free_port"]


class Router(LoopbackRouter):
    """The tests' router: a loopback router opened at construction."""

    def __init__(self, port: int | None = None) -> None:
        super().__init__(port)
        self.open()


def matched_publisher(
    session: zenoh.Session, key: str, encoding: zenoh.Encoding | None = None, wait: float = 10.0
) -> zenoh.Publisher:
    """A publisher on ``key`` that returns once a subscriber matches it: puts after that
    reach the subscriber (an event to synchronise on, not a delay)."""
    pub = session.declare_publisher(key, encoding=encoding or zenoh.Encoding.ZENOH_BYTES)
    matched = threading.Event()

    def on_matching(s: zenoh.MatchingStatus) -> None:
        if s.matching:
            matched.set()

    listener = pub.declare_matching_listener(on_matching)
    status: Any = pub.matching_status  # a MatchingStatus, whatever the stub says (a bool)
    if not status.matching:
        assert matched.wait(wait), f"no subscriber on {key} matched"
    listener.undeclare()
    return pub


def late_sample(
    session: zenoh.Session,
    key: str,
    timeout: float = 10.0,
    declare: Callable[..., Any] | None = None,
) -> zenoh.Sample:
    """The sample a TRANSIENT_LOCAL reader declared late gets from a latched publisher's cache
    (the bridge's AdvancedSubscriber, or ``declare(session, key, callback)`` for another)."""
    got: queue.Queue[zenoh.Sample] = queue.Queue()
    if declare is None:
        late = zenoh.ext.declare_advanced_subscriber(
            session,
            key,
            got.put,
            history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
        )
    else:
        late = declare(session, key, got.put)
    try:
        return got.get(timeout=timeout)
    finally:
        late.undeclare()


@pytest.fixture
def boards() -> Iterator[Boards]:
    """Two boards: network namespaces joined by a veth pair, always deleted (root only)."""
    try:
        b = Boards.make()
    except NetnsUnavailable as e:
        pytest.skip(str(e))
    try:
        yield b
    finally:
        left = b.delete()
        assert not left, f"namespaces left behind: {left}"


class CaptureWorld:
    """A range source that measures the real URG-04LX capture every scan (steps 44..725, code
    19 outside, as the emulator's own world does): live scans with a real device's values."""

    CAPTURE = FIXTURES / "urg04lx_aist_gd_0044_0725_01.bin"

    def __init__(self) -> None:
        reply = parse_reply(self.CAPTURE.read_bytes().removesuffix(b"\n\n"))
        assert isinstance(reply, ScanReply)
        self.values = np.full(769, 19, np.int64)
        self.values[44 : 44 + reply.values.size] = reply.values

    def measure(self, t0: float, period: float, rng: Any = None) -> npt.NDArray[np.int64]:
        return self.values.copy()


@pytest.fixture
def capture_emu(tmp_path: Path) -> Iterator[Emulator]:
    """The emulator at 20 Hz, measuring the real capture (:class:`CaptureWorld`)."""
    e = Emulator(DeviceConfig(world=CaptureWorld(), period=0.05), link=tmp_path / "hokuyo")
    e.start()
    try:
        yield e
    finally:
        e.stop()


@pytest.fixture
def router() -> Iterator[Router]:
    r = Router()
    try:
        yield r
    finally:
        r.close()


@pytest.fixture
def zsession(router: Router) -> Iterator[zenoh.Session]:
    s = router.client()
    try:
        yield s
    finally:
        s.close()


class Service(Child):
    """A service subprocess (``python ARGS…`` in the repository), started at once; a wait that
    fails shows its output."""

    def __init__(
        self,
        args: Sequence[str],
        env: dict[str, str] | None = None,
        *,
        prefix: Sequence[str] = (),
        name: str = "",
    ) -> None:
        super().__init__(name or " ".join(args[:2]), args, env=env, cwd=ROOT, prefix=prefix)
        self.start()

    def wait_for(self, pattern: str, timeout: float = 20.0, **kw: Any) -> re.Match[str]:
        """Block until an output line matches ``pattern`` (searched), or fail with the output."""
        try:
            return super().wait_for(pattern, timeout, **kw)
        except ChildFailed as e:
            pytest.fail(f"{e}; output:\n{self.output()}")

    def stop(self, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        code = super().stop(sig, timeout)
        assert code is not None
        return code


@pytest.fixture
def spawn() -> Iterator[type[Service]]:
    """Start services with ``spawn(["-m", "pkg", ...])``; all are stopped after the test."""
    started: list[Service] = []

    class _Tracked(Service):
        def __init__(self, args: Sequence[str], env: dict[str, str] | None = None) -> None:
            super().__init__(args, env)
            started.append(self)

    yield _Tracked
    for s in started:
        s.stop()
