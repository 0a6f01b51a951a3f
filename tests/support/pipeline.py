"""The whole pipeline as separate processes, instrumented: emulator (in this process, tapped
for the moment each scan's last byte is written) → pty → scanner service → Zenoh → mapper
service → Zenoh → a subscriber here. Used by the end-to-end benchmark and the soak test.

``scanners=2``: a front and a rear emulator in the same world, two named scanner services
(``front``, ``rear``) and the mapper fusing them (``--scanner``); a grid's latency is timed from
the last byte of the scan that made it (the grid's stamp names it)."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import os
import statistics
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from common.keys import Keys
from common.messages import MessageError, decode_grid, decode_scan
from common.pose import Pose
from common.router import free_port
from common.status import MapperStatus, ScannerStatus, StatusError, receive_status
from common.zenoh_setup import ZenohOptions, open_session
from localmap.demo.supervise import Child
from scanner_service.emulator import DeviceConfig, Emulator, Faults
from scanner_service.emulator.world import default_world
from scanner_service.errors import ProtocolError
from scanner_service.scip import ReplyParser, ScanReply

ROOT = Path(__file__).resolve().parents[2]
TICK = os.sysconf("SC_CLK_TCK")
# scanners=2: (name, x, y, yaw) of each in the robot's frame, the robot at the world's origin
MOUNTS = (("front", 0.2, 0.0, 0.0), ("rear", -0.2, 0.0, math.pi))


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def percentile(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    ordered = sorted(values)
    k = min(len(ordered) - 1, max(0, round(q / 100 * (len(ordered) - 1))))
    return ordered[k]


@dataclass(frozen=True)
class Losses:
    """The scans the device wrote that never reached the test's subscriber, by where."""

    tail: int  # clean scans after their plug session's last received: in the pty at the unplug
    mid: list[tuple[int, int]]  # clean scans a later one of their session overtook
    spoilt_written: int  # replies written that no parser can read (corrupted, or cut)
    spoilt_in_tails: int  # of them, in a session's tail: never read by the driver


@dataclass
class Counts:
    scans: int = 0
    grids: int = 0
    stale_grids: int = 0
    latencies_ms: list[float] = field(default_factory=list)
    scan_stage_ms: list[float] = field(default_factory=list)
    grid_stage_ms: list[float] = field(default_factory=list)
    scanner: ScannerStatus | None = None  # the latest status of each service
    mapper: MapperStatus | None = None
    scanner_reports: int = 0  # how many scanner statuses have arrived
    mapper_reports: int = 0


def _child(name: str, args: list[str]) -> Child:
    return Child(name, args, cwd=ROOT).start()


class Pipeline:
    """``with Pipeline(period=0.1, router=True) as p: p.wait_scans(100)``."""

    def __init__(
        self,
        tmp: Path,
        *,
        period: float = 0.1,
        router: bool = True,
        faults: Faults | None = None,
        noise: bool = True,
        scanners: int = 1,
        direct: bool = False,
        service_flags: tuple[str, ...] = (),
        stock_router: bool = False,
    ) -> None:
        if scanners not in (1, 2):
            raise ValueError("the pipeline runs 1 or 2 scanners")
        self.tmp = tmp
        self.period = period
        self.scanners = scanners
        self.use_router = router
        # With the router: the services its clients (all data through it), or (direct) its
        # peers as with no flags at all (the router for discovery, data process to process).
        self.direct = direct
        # The router with Zenoh's stock configuration (tests/support/stock_router.py) rather
        # than `localmap router`: shared memory on, as somebody else's router may have it.
        self.stock_router = stock_router
        self.service_flags = service_flags
        self.faults = faults or Faults()
        self.counts = Counts()
        self._lock = threading.Condition()
        self._written: dict[tuple[int, int], int] = {}  # (emulator, device ms) -> written ns
        # identities of clean scans: (plug session, device timestamp), as written / as published
        self.plug_session = 0
        self.sent_ids: list[tuple[int, int]] = []
        self.published_ids: list[tuple[int, int]] = []
        # replies the tap could not parse (a fault's corruption, or a scan an overflow cut), as
        # (plug session, index in sent_ids of the next clean scan): where in the stream each was
        self.spoilt_at: list[tuple[int, int]] = []
        self._sub_session = 0
        self._sub_last_ms = -1
        # stamp_ns -> (emulator, device ms, recv ns)
        self._scan_recv: dict[int, tuple[int, int, int]] = {}
        self._tap_parsers = [ReplyParser() for _ in range(scanners)]
        self._tap_parser = self._tap_parsers[0]
        self.emulators: list[Emulator] = []
        for i in range(scanners):
            config = DeviceConfig(period=period, noise=noise, qt_inflight=0.0)
            link = tmp / "hokuyo"
            if scanners > 1:
                name, x, y, yaw = MOUNTS[i]
                world = dataclasses.replace(default_world(), pose=Pose(x, y, yaw))
                config = dataclasses.replace(config, world=world)
                link = tmp / name
            self.emulators.append(
                Emulator(
                    config,
                    link=link,
                    faults=self.faults if i == 0 else Faults(),
                    tap=functools.partial(self._tap, emulator=i),
                )
            )
        self.emulator = self.emulators[0]
        self.procs: list[Child] = []
        self.session: zenoh.Session | None = None
        self.keys = Keys()

    # --- instrumentation ---

    def _tap(self, chunk: bytes, t_ns: int, emulator: int = 0) -> None:
        parser = self._tap_parsers[emulator]
        parser.feed(chunk)
        while True:
            try:
                r = parser.next_reply()
            except ProtocolError:
                if emulator == 0:
                    with self._lock:
                        self.spoilt_at.append((self.plug_session, len(self.sent_ids)))
                continue
            if r is None:
                return
            if isinstance(r, ScanReply):
                with self._lock:
                    self._written[(emulator, r.timestamp_ms)] = t_ns
                    if emulator == 0:
                        self.sent_ids.append((self.plug_session, r.timestamp_ms))
                    if len(self._written) > 50_000:
                        self._written.clear()

    def _on_scan(self, sample: zenoh.Sample) -> None:
        now = time.time_ns()
        try:
            scan = decode_scan(sample.payload.to_bytes())
        except MessageError:
            return
        key = str(sample.key_expr)
        emulator = next((i for i, m in enumerate(MOUNTS) if key.endswith("/" + m[0])), 0)
        with self._lock:
            raw = scan.device_stamp_ms & 0xFFFFFF
            if emulator == 0:
                if raw < self._sub_last_ms:  # the device was reset: the next plug session
                    self._sub_session += 1
                self._sub_last_ms = raw
                self.published_ids.append((self._sub_session, raw))
            self._scan_recv[scan.stamp_ns] = (emulator, raw, now)
            if len(self._scan_recv) > 50_000:
                self._scan_recv.clear()
            written = self._written.get((emulator, raw))
            if written is not None:
                self.counts.scan_stage_ms.append((now - written) / 1e6)
            self.counts.scans += 1
            self._lock.notify_all()

    def _on_grid(self, sample: zenoh.Sample) -> None:
        now = time.time_ns()
        try:
            grid = decode_grid(sample.payload.to_bytes())
        except MessageError:
            return
        with self._lock:
            self.counts.grids += 1
            if grid.stale:
                self.counts.stale_grids += 1
            seen = self._scan_recv.get(grid.stamp_ns)
            if seen is not None:
                emulator, raw, scan_recv = seen
                written = self._written.get((emulator, raw))
                self.counts.grid_stage_ms.append((now - scan_recv) / 1e6)
                if written is not None:
                    self.counts.latencies_ms.append((now - written) / 1e6)
            self._lock.notify_all()

    def _on_status(self, sample: zenoh.Sample) -> None:
        try:
            _, typed = receive_status(str(sample.key_expr), sample.payload.to_bytes())
        except (MessageError, StatusError):
            return
        with self._lock:
            if isinstance(typed, ScannerStatus):
                self.counts.scanner = typed
                self.counts.scanner_reports += 1
            elif isinstance(typed, MapperStatus):
                self.counts.mapper = typed
                self.counts.mapper_reports += 1
            self._lock.notify_all()

    # --- lifecycle ---

    def start(self) -> Pipeline:
        for e in self.emulators:
            e.start()
        flags = ["--no-multicast-scouting", "--cfg", "scouting/gossip/enabled:false"]
        if self.use_router:
            rport = free_port()
            ep = f"tcp/127.0.0.1:{rport}"
            router = _child(
                "router",
                ["-m", "tests.support.stock_router", ep]
                if self.stock_router
                else ["-m", "localmap", "router", "-l", ep, "--no-multicast-scouting"],
            )
            self.procs.append(router)
            router.wait_for("ready")
            if self.direct:
                scanner_z = mapper_z = ["-e", ep, "--no-multicast-scouting"]
                mine = ZenohOptions(connect=(ep,), multicast_scouting=False)
            else:
                scanner_z = ["-m", "client", "-e", ep, *flags]
                mapper_z = ["-m", "client", "-e", ep, *flags]
                mine = ZenohOptions(mode="client", connect=(ep,))
        else:
            sp, mp = free_port(), free_port()
            s_ep, m_ep = f"tcp/127.0.0.1:{sp}", f"tcp/127.0.0.1:{mp}"
            scanner_z = ["-m", "peer", "-l", s_ep, *flags]
            mapper_z = ["-m", "peer", "-l", m_ep, "-e", s_ep, *flags]
            mine = ZenohOptions(mode="peer", connect=(s_ep, m_ep))
        self.session = open_session(mine)
        scans = self.keys.scan if self.scanners == 1 else f"{self.keys.scan}/*"
        self.session.declare_subscriber(scans, self._on_scan)
        self.session.declare_subscriber(self.keys.grid, self._on_grid)
        self.session.declare_subscriber(self.keys.status_all, self._on_status)
        fused = []
        if self.scanners > 1:
            for name, x, y, yaw in MOUNTS[: self.scanners]:
                fused += ["--scanner", f"{name}={x!r},{y!r},{yaw!r}"]
        mapper = _child(
            "mapper",
            [
                "-m",
                "mapper_service",
                *mapper_z,
                "--log-level",
                "warning",
                "--stale-timeout",
                "2",
                # the emulator's top rate (250 Hz) is above a real scanner's ceiling
                "--max-scan-rate",
                "0" if self.period < 0.01 else "120",
                *self.service_flags,
                *fused,
            ],
        )
        self.procs.append(mapper)
        scanners: list[Child] = []
        for i, e in enumerate(self.emulators):
            named = ["--name", MOUNTS[i][0]] if self.scanners > 1 else []
            scanner = _child(
                "scanner" if i == 0 else f"scanner_{MOUNTS[i][0]}",
                [
                    "-m",
                    "scanner_service",
                    "--port",
                    str(e.link),
                    *named,
                    *scanner_z,
                    "--log-level",
                    "info",
                    "--status-every",
                    "3600",
                    *self.service_flags,
                ],
            )
            self.procs.append(scanner)
            scanners.append(scanner)
        for c in scanners:
            c.wait_for("ready")
        self.wait(lambda c: c.grids >= 3, timeout=30)
        return self

    def stop(self) -> None:
        for p in reversed(self.procs):
            p.stop()
        if self.session is not None:
            self.session.close()
        for e in self.emulators:
            e.stop()

    def __enter__(self) -> Pipeline:
        try:
            return self.start()
        except BaseException:
            self.stop()
            raise

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def replug(self) -> None:
        """Unplug and plug the emulator back, keeping scan identities apart per session."""
        self.emulator.unplug()
        self._tap_parser.clear()
        with self._lock:
            self.plug_session += 1
        self.emulator.replug()

    def account(self, timeout: float = 10.0) -> tuple[int, int, int]:
        """(clean scans sent, of them published, lost): waits for everything sent so far."""
        with self._lock:
            sent = list(self.sent_ids)
        last = sent[-1] if sent else None
        with contextlib.suppress(TimeoutError):
            self.wait(lambda c: last is None or last in self.published_ids[-200:], timeout)
        with self._lock:
            published = set(self.published_ids)
        got = sum(1 for i in sent if i in published)
        return len(sent), got, len(sent) - got

    def lost_mid_session(self) -> list[tuple[int, int]]:
        """The clean scans sent but never received that a later scan of the same plug session
        overtook: not the ones still in the pty when the cable was pulled (a session's tail,
        however late the reader was), so each is a loss something else must explain."""
        return self.losses().mid

    def losses(self) -> Losses:
        """Where each scan the device wrote and this subscriber never received was lost: in a
        session's tail (still in the pty when the cable was pulled) or mid-session."""
        with self._lock:
            sent, received = list(self.sent_ids), set(self.published_ids)
            spoilt = list(self.spoilt_at)
        last_received: dict[int, int] = {}  # plug session: the index of its last received
        for i, scan in enumerate(sent):
            if scan in received:
                last_received[scan[0]] = i
        lost = [(i, scan) for i, scan in enumerate(sent) if scan not in received]
        mid = [scan for i, scan in lost if i < last_received.get(scan[0], -1)]
        return Losses(
            tail=len(lost) - len(mid),
            mid=mid,
            spoilt_written=len(spoilt),
            spoilt_in_tails=sum(1 for s, i in spoilt if i > last_received.get(s, -1)),
        )

    # --- waiting and measuring ---

    def wait(self, pred: Callable[[Counts], bool], timeout: float) -> None:
        with self._lock:
            if not self._lock.wait_for(lambda: pred(self.counts), timeout):
                raise TimeoutError(
                    f"pipeline condition not met in {timeout} s: "
                    f"{self.counts.scanner} {self.counts.mapper}"
                )

    def proc(self, name: str) -> Child:
        return next(p for p in self.procs if p.name == name)

    def reset_samples(self) -> None:
        with self._lock:
            self.counts.latencies_ms.clear()
            self.counts.scan_stage_ms.clear()
            self.counts.grid_stage_ms.clear()

    def usage(self, seconds: float, windows: int = 4) -> dict[str, dict[str, float]]:
        """Median CPU % of one core and resident MB per service over ``windows`` windows."""
        out: dict[str, dict[str, float]] = {}
        names = ("scanner", "mapper")
        shares: dict[str, list[float]] = {n: [] for n in names}
        rss: dict[str, list[float]] = {n: [] for n in names}
        for _ in range(windows):
            c0 = {n: cpu_seconds(self.proc(n).pid) for n in names}
            t0 = time.monotonic()
            time.sleep(seconds / windows)
            dt = time.monotonic() - t0
            for n in names:
                pid = self.proc(n).pid
                shares[n].append(100 * (cpu_seconds(pid) - c0[n]) / dt)
                rss[n].append(rss_mb(pid))
        for n in names:
            out[n] = {"cpu": statistics.median(shares[n]), "rss": statistics.median(rss[n])}
        return out
