"""Starting the product for a test: a loopback router in this process (or a router process),
the services as subprocesses waited for by their ready line (and always stopped by the
``spawn`` fixture), the emulated Hokuyo measuring a real device's capture, and a mount."""

from __future__ import annotations

import math
import re
import signal
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
import pytest

from common.router import LoopbackRouter
from localmap.demo.supervise import Child, ChildFailed
from scanner_service.scip import ScanReply
from scanner_service.scip.parser import parse_reply

ROOT = Path(__file__).resolve().parents[2]
FIXTURES = ROOT / "tests" / "data" / "scip"


class Router(LoopbackRouter):
    """The tests' router: a loopback router opened at construction."""

    def __init__(self, port: int | None = None) -> None:
        super().__init__(port)
        self.open()

    @classmethod
    def opened(cls) -> Iterator[Router]:
        """A router for as long as the generator runs, closed after (a fixture's body)."""
        r = cls()
        try:
            yield r
        finally:
            r.close()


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


class Spawn(Protocol):
    """The ``spawn`` fixture: starts a :class:`Service` that is stopped after the test."""

    def __call__(self, args: Sequence[str], env: dict[str, str] | None = None) -> Service: ...


def start_scanner(
    spawn: Spawn, link: Path | str, *args: str, env: dict[str, str] | None = None
) -> Service:
    """``python -m scanner_service --port LINK ARGS…``, once it said it is ready."""
    svc = spawn(["-m", "scanner_service", "--port", str(link), *args], env)
    svc.wait_for(r"scanner ready")
    return svc


def start_mapper(spawn: Spawn, *args: str, env: dict[str, str] | None = None) -> Service:
    """``python -m mapper_service ARGS…``, once it said it is ready."""
    svc = spawn(["-m", "mapper_service", *args], env)
    svc.wait_for(r"mapper ready")
    return svc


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


# A router process: the given config file, listening on the given endpoint, multicast and
# gossip scouting off. It retries a port still being released by a killed predecessor.
ROUTER_SCRIPT = r"""
import json, os, signal, sys, threading, time
import zenoh

config, endpoint = sys.argv[1], sys.argv[2]
conf = zenoh.Config.from_file(config)
conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("scouting/gossip/enabled", "false")
for attempt in range(50):
    try:
        session = zenoh.open(conf)
        break
    except zenoh.ZError as e:
        if attempt == 49:
            sys.exit(f"router: {e}")
        time.sleep(0.1)
stop = threading.Event()
for sig in (signal.SIGINT, signal.SIGTERM):
    signal.signal(sig, lambda *_: stop.set())
print("router ready on", endpoint, flush=True)
stop.wait()
closer = threading.Thread(target=session.close, daemon=True)
closer.start()
closer.join(3)
os._exit(0)
"""


# The mount of a scanner on a robot, as mapper flags and as the pose the transform must carry.
MOUNT_ARGS = ["--frame-id", "base_link", "--mount-x", "0.2", "--mount-y", "-0.05"]
MOUNT_ARGS += ["--mount-z", "0.1", "--mount-yaw", "0.5", "--upside-down"]
MOUNT_POSE = (0.2, -0.05, 0.1, 0.5, math.pi)  # x, y, z, yaw, roll
