"""The first-run demo: the emulator with its built-in world, the real scanner service on the
emulator's pty, the mapper and the web viewer, as four processes wired over Zenoh.

Nothing leaves the machine: this process holds a Zenoh router on ``127.0.0.1:<free port>``
with multicast and gossip scouting off, every service is a client of it (clients listen on
nothing), and the viewer serves its page on 127.0.0.1 only. Ctrl-C or SIGTERM stops every
child (SIGINT to its process group, SIGKILL after a grace period); if a child dies on its own,
the demo names it, says why, stops the rest and exits 1.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import sys
import tempfile
import threading
import time
import webbrowser
from pathlib import Path
from types import FrameType

import numpy as np
import zenoh

from common.keys import Keys
from common.messages import MessageError, Scan, decode_grid, decode_scan
from common.supervise import Child, ChildFailed

DEFAULT_HTTP_PORT = 8765
FIGURES_EVERY = 5.0  # s between the demo's own figure lines
CONSOLE_BROWSERS = {"www-browser", "links", "elinks", "lynx", "w3m"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _router(endpoint: str) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("router"))
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    return zenoh.open(conf)


class _Figures:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.last: Scan | None = None
        self.count = 0
        self.gaps = 0
        self.times: list[float] = []
        self.age_ms = 0.0
        self.grids = 0
        self.grid_seq = -1
        self.stale = False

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

    def on_grid(self, sample: zenoh.Sample) -> None:
        try:
            grid = decode_grid(sample.payload.to_bytes())
        except MessageError:
            return
        with self.lock:
            self.grids += 1
            self.grid_seq = grid.seq
            self.stale = grid.stale

    def line(self) -> str:
        with self.lock:
            s, times = self.last, list(self.times)
            count, gaps, age_ms = self.count, self.gaps, self.age_ms
            grids, stale = self.grids, self.stale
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
            f"scan {s.seq:6d} | {rate:4.1f} Hz | {int(echo.sum())}/{r.size} echoes "
            f"| nearest {near} | first beam to here {age_ms:5.1f} ms | gaps {gaps}/{count} "
            f"| maps {grids}{' (STALE)' if stale else ''}"
        )


class _Signals:
    """SIGINT/SIGTERM interrupt the demo (KeyboardInterrupt), except while it is cleaning up:
    then they are noted and ignored, so the children are always stopped."""

    def __init__(self) -> None:
        self.cleaning = False
        self.received: int | None = None

    def install(self) -> None:
        signal.signal(signal.SIGINT, self._handler)
        signal.signal(signal.SIGTERM, self._handler)

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        self.received = signum
        if not self.cleaning:
            raise KeyboardInterrupt


def why(child: Child) -> str:
    """How a child ended, in words: its exit code or the signal, and its last output line."""
    p = child.proc
    code = p.poll() if p is not None else None
    if code is None:
        how = "still running"
    elif code < 0:
        try:
            how = f"killed by {signal.Signals(-code).name}"
        except ValueError:
            how = f"killed by signal {-code}"
    else:
        how = f"exit code {code}"
    last = child.tail[-1] if child.tail else "no output"
    return f"{how}; last output: {last}"


def open_browser(url: str) -> None:
    """Ask for a browser tab in the background; never fails, never takes over the terminal."""
    linux = sys.platform.startswith("linux")
    if linux and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        print("demo: no graphical display, so no browser opened: open the URL above yourself")
        return

    def go() -> None:
        try:
            browser = webbrowser.get()
            if getattr(browser, "name", "") in CONSOLE_BROWSERS:
                return
            if browser.open(url, new=2):
                return
        except Exception:  # webbrowser.Error, or a broken browser entry
            pass
        print("demo: could not start a browser: open the URL above yourself", file=sys.stderr)

    threading.Thread(target=go, name="browser", daemon=True).start()


def _children(link: Path, endpoint: str, http_port: int) -> list[Child]:
    zflags = ["-m", "client", "-e", endpoint, "--no-multicast-scouting"]
    return [
        Child("emulator", ["-m", "scanner_service.emulator", "--link", str(link)]),
        Child(
            "scanner",
            ["-m", "scanner_service", "--port", str(link), *zflags, "--status-every", "10"],
        ),
        Child("mapper", ["-m", "mapper_service", *zflags]),
        Child(
            "viewer",
            [
                "-m",
                "localmap.viewer",
                *zflags,
                "--bind",
                "127.0.0.1",
                "--http-port",
                f"{http_port}",
            ],
        ),
    ]


def run_demo(
    duration: float | None = None,
    *,
    http_port: int = DEFAULT_HTTP_PORT,
    browser: bool = True,
) -> int:
    """Run until Ctrl-C or SIGTERM (or ``duration`` seconds); returns the exit code."""
    signals = _Signals()
    signals.install()
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    keys = Keys()
    children: list[Child] = []
    code = 0
    router: zenoh.Session | None = None
    with tempfile.TemporaryDirectory(prefix="localmap-demo-") as tmp:
        try:
            router = _router(endpoint)
            figures = _Figures()
            router.declare_subscriber(keys.scan, figures.on_sample)
            router.declare_subscriber(keys.grid, figures.on_grid)
            children = _children(Path(tmp) / "hokuyo", endpoint, http_port)
            emulator, scanner, mapper, viewer = children
            emulator.start()
            emulator.wait_ready(r"emulator ready")
            for c in (scanner, mapper, viewer):
                c.start()
            pids = " ".join(f"{c.name}={c.proc.pid}" for c in children if c.proc)
            print(f"demo: processes {pids}", flush=True)
            url = viewer.wait_ready(r"viewer ready: (http://\S+)").group(1)
            mapper.wait_ready(r"mapper ready")
            scanner.wait_ready(r"scanner ready")
            print(
                f"\nlocalmap demo: the live map is at {url}\n"
                f"  emulated URG-04LX on {emulator.args[-1]}, Zenoh router on {endpoint}\n"
                "  Ctrl-C to stop\n",
                flush=True,
            )
            if browser:
                open_browser(url)
            start = last = time.monotonic()
            while duration is None or time.monotonic() - start < duration:
                time.sleep(0.2)
                for c in children:
                    if c.exited():
                        print(f"demo: {c.name} stopped unexpectedly ({why(c)})", file=sys.stderr)
                        code = 1
                        return code
                if time.monotonic() - last >= FIGURES_EVERY:
                    last = time.monotonic()
                    print(figures.line(), flush=True)
        except ChildFailed as e:
            print(f"demo: {e}", file=sys.stderr)
            code = 1
        except zenoh.ZError as e:
            print(f"demo: cannot start the Zenoh router on {endpoint}: {e}", file=sys.stderr)
            code = 1
        except KeyboardInterrupt:
            print("\ndemo: stopping ...", file=sys.stderr)
        finally:
            signals.cleaning = True
            for c in reversed(children):
                c.stop()
            if router is not None:
                router.close()
            if code == 0:
                print("demo: stopped", file=sys.stderr)
    return code
