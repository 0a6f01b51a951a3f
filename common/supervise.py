"""Child processes for the demo: started in their own process group, awaited by a ready line,
and always stopped (SIGINT, then SIGKILL), so Ctrl-C never leaves orphans behind."""

from __future__ import annotations

import contextlib
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence


class ChildFailed(RuntimeError):
    """A child exited or never became ready."""


class Child:
    def __init__(self, name: str, args: Sequence[str], *, echo: bool = True) -> None:
        self.name = name
        self.args = [sys.executable, *args]
        self.echo = echo
        self.proc: subprocess.Popen[str] | None = None
        self.tail: list[str] = []
        self._lines: queue.Queue[str | None] = queue.Queue()

    def start(self) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen(
            self.args,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
            start_new_session=True,
        )
        threading.Thread(target=self._pump, name=f"{self.name}-out", daemon=True).start()

    def _pump(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for raw in self.proc.stdout:
            line = raw.rstrip("\n")
            self.tail = [*self.tail[-19:], line]
            self._lines.put(line)
            if self.echo:
                sys.stderr.write(f"[{self.name}] {line}\n")
        self._lines.put(None)

    def wait_ready(self, pattern: str, timeout: float = 30.0) -> re.Match[str]:
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self._lines.get(timeout=left)
            except queue.Empty:
                break
            if line is None:
                raise ChildFailed(f"{self.name} exited: {self.why()}")
            if (m := rx.search(line)) is not None:
                return m
        raise ChildFailed(f"{self.name} not ready after {timeout:.0f} s")

    def why(self) -> str:
        code = self.proc.poll() if self.proc else None
        last = self.tail[-1] if self.tail else "no output"
        return f"exit code {code}; last output: {last}"

    def exited(self) -> bool:
        return self.proc is not None and self.proc.poll() is not None

    def stop(self, timeout: float = 5.0) -> None:
        p = self.proc
        if p is None or p.poll() is not None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGINT)
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout)
