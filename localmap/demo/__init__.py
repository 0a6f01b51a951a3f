"""The first-run demo: the emulator, the real scanner service on its pty, and live scan figures.

Everything runs on loopback with multicast scouting off, so nothing reaches a LAN.
"""

from __future__ import annotations

import json
import math
import signal
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from common.keys import Keys
from common.messages import MessageError, Scan, decode_scan
from common.supervise import Child, ChildFailed


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _Figures:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.last: Scan | None = None
        self.count = 0
        self.gaps = 0
        self.times: list[float] = []
        self.age_ms = 0.0

    def on_sample(self, sample: zenoh.Sample) -> None:
        received_ns = time.time_ns()
        try:
            scan = decode_scan(sample.payload.to_bytes())
        except MessageError:
            return
        with self.lock:
            if self.last is not None and scan.seq != self.last.seq + 1:
                self.gaps += 1
            self.last = scan
            self.age_ms = (received_ns - scan.stamp_ns) / 1e6
            self.count += 1
            self.times = [*self.times[-20:], time.monotonic()]

    def line(self) -> str:
        with self.lock:
            s, times = self.last, list(self.times)
            count, gaps, age_ms = self.count, self.gaps, self.age_ms
        if s is None:
            return "waiting for scans ..."
        rate = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 else 0.0
        r = s.ranges
        echo = np.isfinite(r)
        near = "-"
        if echo.any():
            i = int(np.argmin(np.where(echo, r, np.inf)))
            near = f"{r[i]:.2f} m at {math.degrees(float(s.angles[i])):+.0f}°"
        return (
            f"scan {s.seq:6d} | {rate:4.1f} Hz | {r.size} beams, {int(echo.sum())} echoes, "
            f"{int(np.isinf(r).sum())} no echo | nearest {near} "
            f"| first beam to here {age_ms:5.1f} ms | received {count}, gaps {gaps}"
        )


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def run_demo(duration: float | None = None) -> int:
    """Run until Ctrl-C or SIGTERM (or ``duration`` seconds); returns the exit code."""
    signal.signal(signal.SIGTERM, _interrupt)
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    keys = Keys()
    with tempfile.TemporaryDirectory(prefix="localmap-demo-") as tmp:
        link = Path(tmp) / "hokuyo"
        emulator = Child("emulator", ["-m", "scanner_service.emulator", "--link", str(link)])
        scanner = Child(
            "scanner",
            [
                "-m",
                "scanner_service",
                "--port",
                str(link),
                "-l",
                endpoint,
                "--no-multicast-scouting",
                "--status-every",
                "5",
            ],
        )
        children = [emulator, scanner]
        try:
            emulator.start()
            emulator.wait_ready(r"emulator ready")
            scanner.start()
            scanner.wait_ready(r"scanner ready")
            conf = zenoh.Config()
            conf.insert_json5("mode", json.dumps("peer"))
            conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
            conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
            conf.insert_json5("scouting/multicast/enabled", "false")
            figures = _Figures()
            with zenoh.open(conf) as session:
                session.declare_subscriber(keys.scan, figures.on_sample)
                print(f"localmap demo: emulated URG-04LX on {link}, Zenoh on {endpoint}")
                print("Ctrl-C to stop")
                start = time.monotonic()
                while duration is None or time.monotonic() - start < duration:
                    time.sleep(1.0)
                    for c in children:
                        if c.exited():
                            print(f"demo: {c.name} stopped ({c.why()})", file=sys.stderr)
                            return 1
                    print(figures.line(), flush=True)
        except ChildFailed as e:
            print(f"demo: {e}", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            print("\nstopping ...", file=sys.stderr)
        finally:
            for c in reversed(children):
                c.stop()
    return 0
