"""Shared fixtures: a Python Zenoh router on a free loopback port, and service subprocesses
that are waited for by their ready line and always stopped."""

from __future__ import annotations

import contextlib
import json
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest
import zenoh

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "tests" / "data" / "scip"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def client_config(endpoint: str) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


class Router:
    def __init__(self, port: int | None = None) -> None:
        self.port = port or free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps("router"))
        conf.insert_json5("listen/endpoints", json.dumps([self.endpoint]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("scouting/gossip/enabled", "false")
        self.session = zenoh.open(conf)

    @property
    def client_args(self) -> list[str]:
        """The shared Zenoh flags that make a service a client of this router."""
        return ["-m", "client", "-e", self.endpoint, "--no-multicast-scouting"]

    def client(self) -> zenoh.Session:
        return zenoh.open(client_config(self.endpoint))

    def close(self) -> None:
        self.session.close()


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


class Service:
    """A service subprocess whose output lines are collected on a thread."""

    def __init__(self, args: Sequence[str], env: dict[str, str] | None = None) -> None:
        self.args = list(args)
        self.lines: list[str] = []
        self._q: queue.Queue[str | None] = queue.Queue()
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.proc = subprocess.Popen(
            [sys.executable, *self.args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=ROOT,
            env=full_env,
            start_new_session=True,
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))
            self._q.put(line.rstrip("\n"))
        self._q.put(None)

    def wait_for(self, pattern: str, timeout: float = 20.0) -> re.Match[str]:
        """Block until an output line matches ``pattern`` (searched), or fail with the output."""
        rx = re.compile(pattern)
        for line in self.lines:
            if (m := rx.search(line)) is not None:
                return m
        import time

        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            try:
                line = self._q.get(timeout=left)
            except queue.Empty:
                break
            if line is None:
                break
            if (m := rx.search(line)) is not None:
                return m
        out = "\n".join(self.lines[-40:])
        pytest.fail(f"no line matching {pattern!r} from {self.args}; output:\n{out}")

    def stop(self, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        self._reader.join(timeout=5)
        return int(self.proc.returncode)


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
