"""The first-run demo: the emulator with its built-in world, the real scanner service on the
emulator's pty, the mapper and the web viewer, as four processes wired over Zenoh. With
``scanners=2``, two emulators in the same world (front at x = +0.2 m, rear at x = −0.2 m facing
back), two named scanner services and the mapper fusing them: six processes.

Nothing leaves the machine: this process holds a Zenoh router on ``127.0.0.1:7447`` (a free
port if that one is taken, with the flags the other tools then need printed) with multicast
scouting off; every service is a peer of it, as with no flags at all, listening on a loopback
port of its own (the router's gossip tells them of each other, so scans and grids go directly
between them), and the viewer serves its page on 127.0.0.1 only. Ctrl-C or SIGTERM stops every
child (SIGINT to its process group, SIGKILL after a grace period); if a child dies on its own,
the demo names it, says why, stops the rest and exits 1.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import sys
import tempfile
import threading
import time
import webbrowser
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from common.door import MAX_GRID_BYTES, MAX_SCAN_BYTES
from common.keys import Keys
from common.messages import MessageError, Scan, decode_grid, decode_scan
from common.pose import Pose
from common.pubsub import RateMeter
from common.router import DEFAULT_PORT, LOOPBACK, LoopbackRouter, free_port, port_free
from localmap.demo.supervise import Child, ChildFailed
from localmap.tool import VIEWER_PORT
from mapper_service.fusion import ScannerMount
from scanner_service.emulator.models import DEFAULT_MODEL, MODELS, Model

DEFAULT_HTTP_PORT = VIEWER_PORT
FIGURES_EVERY = 5.0  # s between the demo's own figure lines
CONSOLE_BROWSERS = {"www-browser", "links", "elinks", "lynx", "w3m"}
# The two-scanner robot: in the world the robot's base is at the origin facing +x.
DEMO_SCANNERS = (ScannerMount("front", Pose(0.2)), ScannerMount("rear", Pose(-0.2, 0.0, math.pi)))
# The mapper as a planner would run it: mixed pixels filtered, and a costmap for the viewer's
# costmap toggle (nav2's inflation: a 0.3 m radius, 0.15 m inscribed).
DEMO_MAPPER = ["--shadow-filter", "--inflation-radius", "0.3", "--inscribed-radius", "0.15"]
DEMO_SERIALS = ("H1000001", "H1000002")  # each emulated URG's own serial (the emulator's --serial)
DRIVE_MEMORY_S = 5.0  # with --drive, the mapper remembers the blind sector this long (--memory)
DRIVE_START_S = 2.0  # with --drive, the robot sets off this long after the demo starts


@dataclass(frozen=True, slots=True)
class Driving:
    """The demo's robot on the move: every emulator drives ``pattern`` from one start (so the
    front and rear scanners move as one body); the first publishes the odometry."""

    pattern: str
    start_ns: int

    def emulator_args(self, zflags: list[str], *, odometry: bool) -> list[str]:
        args = ["--drive", self.pattern, "--drive-start", str(self.start_ns)]
        return [*args, "--odom", *zflags] if odometry else args


class _Figures:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.last: Scan | None = None
        self.count = 0
        self.gaps = 0
        self.rate = RateMeter(21)
        self.age_ms = 0.0
        self.grids = 0
        self.grid_seq = -1
        self.stale = False

    def on_sample(self, sample: zenoh.Sample) -> None:
        received_ns = time.time_ns()
        if len(sample.payload) > MAX_SCAN_BYTES:  # the console's figures: unread, as garbage
            return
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
            self.rate.tick()

    def on_grid(self, sample: zenoh.Sample) -> None:
        if len(sample.payload) > MAX_GRID_BYTES:
            return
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
            s, rate = self.last, self.rate.rate()
            count, gaps, age_ms = self.count, self.gaps, self.age_ms
            grids, stale = self.grids, self.stale
        if s is None:
            return "waiting for scans ..."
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


def model_lines() -> list[str]:
    """What ``localmap demo --model`` lists: each model, how it connects, what it scans."""
    out = []
    for m in MODELS.values():
        s = m.sweep
        fov = (s.amax - s.amin) * 360 / s.ares
        link = "Ethernet" if m.port.startswith("socket://") else "USB"
        out.append(
            f"{m.name:<14} {link:<8} --port {m.port:<28} {s.amax - s.amin + 1} steps over "
            f"{fov:.0f}°, rated {m.rated_m:g} m (PP: DMAX {s.dmax_mm / 1000:g} m), "
            f"{1 / m.period:g} Hz"
        )
    return out


def _where(tmp: Path, name: str, model: Model) -> tuple[list[str], str]:
    """The emulator's flags for ``model`` and the port the scanner opens: a pty behind a link
    for a USB model, a free loopback TCP port for an Ethernet one (as the real ones connect)."""
    flags = ["--model", model.name]
    if model.port.startswith("socket://"):
        port = free_port()
        return [*flags, "--tcp", f"{LOOPBACK}:{port}"], f"socket://{LOOPBACK}:{port}"
    link = tmp / name
    return [*flags, "--link", str(link)], str(link)


def _children(
    tmp: Path,
    zflags: list[str],
    http_port: int,
    scanners: int = 1,
    drive: Driving | None = None,
    *,
    model: Model = MODELS[DEFAULT_MODEL],
) -> list[Child]:
    """The demo's processes: emulator(s) first, then scanner(s), the mapper, the viewer."""
    viewer = [
        "-m",
        "localmap.viewer",
        *zflags,
        "--bind",
        LOOPBACK,
        "--http-port",
        f"{http_port}",
    ]
    scanner = ["-m", "scanner_service", *zflags]
    if "ME" not in model.lacks:  # a model with intensities streams them: the viewer's toggle
        scanner.append("--intensity")
    mapper = ["-m", "mapper_service", *zflags, *DEMO_MAPPER]
    if drive is not None:
        mapper += ["--memory", f"{DRIVE_MEMORY_S:g}"]

    def moving(first: bool) -> list[str]:
        return [] if drive is None else drive.emulator_args(zflags, odometry=first)

    if scanners == 1:
        where, port = _where(tmp, "hokuyo", model)
        emulator = ["-m", "scanner_service.emulator", *where, *moving(True)]
        return [
            Child("emulator", emulator, echo=True),
            Child("scanner", [*scanner, "--port", port], echo=True),
            Child("mapper", mapper, echo=True),
            Child("viewer", viewer, echo=True),
        ]
    emulators, services, fused = [], [], []
    for i, (m, serial) in enumerate(zip(DEMO_SCANNERS[:scanners], DEMO_SERIALS, strict=False)):
        where, port = _where(tmp, m.name, model)
        pose = f"{m.pose.x!r},{m.pose.y!r},{math.degrees(m.pose.yaw)!r}"
        emulator = ["-m", "scanner_service.emulator", *where, f"--pose={pose}"]
        emulator += ["--serial", serial]  # two devices, two serials (VV), as on a real robot
        emulator += moving(i == 0)
        emulators.append(Child(f"emulator_{m.name}", emulator, echo=True))
        services.append(
            Child(f"scanner_{m.name}", [*scanner, "--port", port, "--name", m.name], echo=True)
        )
        fused += ["--scanner", f"{m.name}={m.pose.x!r},{m.pose.y!r},{m.pose.yaw!r}"]
    return [
        *emulators,
        *services,
        Child("mapper", [*mapper, *fused], echo=True),
        Child("viewer", viewer, echo=True),
    ]


def _router() -> tuple[LoopbackRouter, str]:
    """The demo's router: on Zenoh's own port when it is free, so every tool finds it with no
    flags; else on a free port, with the flags the tools then need."""
    if port_free(DEFAULT_PORT):
        with contextlib.suppress(zenoh.ZError):
            return LoopbackRouter(DEFAULT_PORT).open(), ""
    router = LoopbackRouter().open()
    flags = " ".join(router.peer_args)
    note = (
        f"  port {DEFAULT_PORT} is taken, so the other localmap tools need: {flags}\n"
        f"  e.g. localmap status {flags}\n"
    )
    return router, note


def run_demo(
    stop: threading.Event,
    duration: float | None = None,
    *,
    http_port: int = DEFAULT_HTTP_PORT,
    browser: bool = True,
    scanners: int = 1,
    drive: str | None = None,
    model: str = DEFAULT_MODEL,
) -> int:
    """Run until ``stop`` (SIGINT/SIGTERM) or ``duration`` seconds; returns the exit code.
    ``scanners``: 1, or 2 (front and rear, fused). ``drive``: a drive pattern of the emulator
    (``--drive``), with odometry and the mapper's memory. ``model``: the Hokuyo emulated (on a
    pty for a USB model, on loopback TCP for an Ethernet one)."""
    if scanners not in (1, 2):
        msg = f"{scanners} scanners: the demo runs 1 or 2"
        raise ValueError(msg)
    driving = None
    if drive is not None:
        driving = Driving(drive, time.time_ns() + int(DRIVE_START_S * 1e9))
    keys = Keys()
    children: list[Child] = []
    code = 0
    router: LoopbackRouter | None = None
    with tempfile.TemporaryDirectory(prefix="localmap-demo-") as tmp:
        try:
            router, note = _router()
            figures = _Figures()
            first = keys.scan_of(DEMO_SCANNERS[0].name) if scanners > 1 else keys.scan
            router.session.declare_subscriber(first, figures.on_sample)
            router.session.declare_subscriber(keys.grid, figures.on_grid)
            hokuyo = MODELS[model]
            zflags = router.peer_args
            children = _children(Path(tmp), zflags, http_port, scanners, driving, model=hokuyo)
            emulators, scanner_services = children[:scanners], children[scanners : 2 * scanners]
            mapper, viewer = children[-2:]
            for e in emulators:
                e.start()
            for e in emulators:
                e.wait_for(r"emulator ready", stop=stop)
            for c in children[scanners:]:
                c.start()
            pids = " ".join(f"{c.name}={c.pid}" for c in children)
            print(f"demo: processes {pids}", flush=True)
            url = viewer.wait_for(r"viewer ready: (http://\S+)", stop=stop).group(1)
            mapper.wait_for(r"mapper ready", stop=stop)
            for c in scanner_services:
                c.wait_for(r"scanner ready", stop=stop)
            links = " and ".join(c.args[c.args.index("--port") + 1] for c in scanner_services)
            what = hokuyo.name if scanners == 1 else f"{hokuyo.name}s (front, rear)"
            moves = "" if drive is None else f"  the robot drives: {drive}, with odometry; "
            moves += "" if drive is None else f"the mapper remembers {DRIVE_MEMORY_S:g} s\n"
            print(
                f"\nlocalmap demo: the live map is at {url}\n"
                f"  emulated {what} on {links}, Zenoh router on {router.endpoint}\n"
                f"{moves}"
                f"{note}"
                "  Ctrl-C to stop\n",
                flush=True,
            )
            if browser:
                open_browser(url)
            start = last = time.monotonic()
            while duration is None or time.monotonic() - start < duration:
                if stop.wait(0.2):
                    print("\ndemo: stopping ...", file=sys.stderr)
                    break
                for c in children:
                    if c.exited():
                        print(f"demo: {c.name} stopped unexpectedly ({c.why()})", file=sys.stderr)
                        code = 1
                        return code
                if time.monotonic() - last >= FIGURES_EVERY:
                    last = time.monotonic()
                    print(figures.line(), flush=True)
        except ChildFailed as e:
            if not stop.is_set():
                print(f"demo: {e}", file=sys.stderr)
                code = 1
        except zenoh.ZError as e:
            print(f"demo: cannot start the Zenoh router: {e}", file=sys.stderr)
            code = 1
        finally:
            # Cleaning up is not interruptible: every child is always stopped.
            previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
            try:
                for c in reversed(children):
                    c.stop()
                if router is not None:
                    router.close()
            finally:
                signal.signal(signal.SIGINT, previous)
            if code == 0:
                print("demo: stopped", file=sys.stderr)
    return code
