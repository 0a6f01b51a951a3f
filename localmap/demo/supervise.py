"""Child processes, the one way the demo, the tests and the benchmarks run them: each in its own
process group, its output collected on a thread, awaited by a line it prints, and always
stopped (SIGINT, then SIGKILL), so Ctrl-C never leaves orphans behind."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

KEEP_LINES = 20_000  # output lines kept per child (a soak's worth of status lines)
REAP_WAIT_S = 2.0  # after its output ends, how long a child may take to be reaped


class ChildFailed(RuntimeError):
    """A child exited or never printed what it was awaited for."""


class Child:
    """``python ARGS…`` as a supervised child; ``prefix`` (e.g. ``ip netns exec NS``) runs it
    somewhere else. Cheap to construct; :meth:`start` runs it."""

    def __init__(
        self,
        name: str,
        args: Sequence[str],
        *,
        echo: bool = False,
        env: Mapping[str, str] | None = None,
        cwd: str | Path | None = None,
        prefix: Sequence[str] = (),
    ) -> None:
        self.name = name
        self.args = [*prefix, sys.executable, *args]
        self.echo = echo
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.cwd = cwd
        self.proc: subprocess.Popen[str] | None = None
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._ended = False
        self._reader: threading.Thread | None = None

    def start(self) -> Child:
        self.proc = subprocess.Popen(
            self.args,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=self.env,
            cwd=self.cwd,
            start_new_session=True,
        )
        self._reader = threading.Thread(target=self._pump, name=f"{self.name}-out", daemon=True)
        self._reader.start()
        return self

    def _pump(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for raw in self.proc.stdout:
            line = raw.rstrip("\n")
            with self._cond:
                self.lines.append(line)
                if len(self.lines) > KEEP_LINES:
                    del self.lines[: KEEP_LINES // 10]
                self._cond.notify_all()
            if self.echo:
                sys.stderr.write(f"[{self.name}] {line}\n")
        # Output ends a moment before the process can be reaped: wait for it, so why() never
        # reports a child that has gone as "exit code None".
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(REAP_WAIT_S)
        with self._cond:
            self._ended = True
            self._cond.notify_all()

    @property
    def pid(self) -> int:
        assert self.proc is not None, "not started"
        return self.proc.pid

    @property
    def tail(self) -> list[str]:
        with self._cond:
            return self.lines[-20:]

    def wait_for(
        self,
        pattern: str,
        timeout: float = 30.0,
        *,
        since: int = 0,
        stop: threading.Event | None = None,
    ) -> re.Match[str]:
        """The first output line from index ``since`` on that matches ``pattern`` (searched),
        waiting up to ``timeout`` s for it; :class:`ChildFailed` if it exits or time runs out.
        ``stop`` being set also ends the wait (as ChildFailed)."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        i = since
        with self._cond:
            while True:
                while i < len(self.lines):
                    if (m := rx.search(self.lines[i])) is not None:
                        return m
                    i += 1
                if self._ended:
                    raise ChildFailed(f"{self.name} exited: {self.why()}")
                if stop is not None and stop.is_set():
                    raise ChildFailed(f"{self.name}: stopped while waiting for {pattern!r}")
                left = deadline - time.monotonic()
                if left <= 0:
                    msg = f"{self.name}: no line matching {pattern!r} after {timeout:.0f} s"
                    raise ChildFailed(msg)
                self._cond.wait(min(left, 0.1) if stop is not None else left)

    def output(self, last: int = 40) -> str:
        with self._cond:
            return "\n".join(self.lines[-last:])

    def why(self) -> str:
        """How the child ended, in words: its exit code or the signal, and its last line."""
        code = self.proc.poll() if self.proc is not None else None
        if code is None:
            how = "still running"
        elif code < 0:
            try:
                how = f"killed by {signal.Signals(-code).name}"
            except ValueError:
                how = f"killed by signal {-code}"
        else:
            how = f"exit code {code}"
        last = self.lines[-1] if self.lines else "no output"
        return f"{how}; last output: {last}"

    def exited(self) -> bool:
        return self.proc is not None and self.proc.poll() is not None

    def wait(self, timeout: float) -> int:
        """Wait for the child to exit on its own; its exit code (TimeoutExpired if it lingers)."""
        assert self.proc is not None, "not started"
        return self.proc.wait(timeout)

    def stop(self, sig: int = signal.SIGINT, timeout: float = 5.0) -> int | None:
        """Signal the child's process group, wait, SIGKILL if it lingers; its exit code."""
        p = self.proc
        if p is None:
            return None
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, sig)
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout)
        if self._reader is not None:
            self._reader.join(timeout=timeout)
        return p.returncode

    def __enter__(self) -> Child:
        return self.start() if self.proc is None else self

    def __exit__(self, *exc: object) -> None:
        self.stop()
