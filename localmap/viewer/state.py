"""What the viewer knows about the robot: the latest grid and scan, the services' status and
liveliness, and the figures and banners derived from them. Thread-safe and free of I/O (the
clocks are injectable), so the banner rules are unit-tested without a network.
"""

from __future__ import annotations

import collections
import statistics
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

from common.keys import role_of
from common.messages import Grid, Scan, Status
from common.pose import Pose
from common.pubsub import RateMeter
from common.status import (
    STATUS_STALE_S,
    MapperStatus,
    ScannerStatus,
    StatusError,
    parse_status,
)
from localmap.overview import MAX_ROLES, Service, admit, expire, key_figures, problem
from localmap.scanner_slots import ScannerSlots

EXPECTED = ("scanner", "mapper")
# Named scanners the viewer draws (a kind of frame each, latest-only) are those holding a slot
# (localmap.scanner_slots): the mapper's, and at most MAX_SCANNERS others with a valid scan in
# the last IDLE_S, so a publisher on <prefix>/scan/<anything> cannot make the viewer keep
# unbounded state nor lock a real scanner out.
_Role = TypeVar("_Role", ScannerStatus, MapperStatus)
RATE_WINDOW = 21  # events a rate is taken over: two seconds at 10 Hz, for a lively figure


class ViewerModel:
    def __init__(
        self,
        *,
        expected: Iterable[str] = EXPECTED,
        grace: float = 3.0,
        no_map_after: float = 2.0,
        clock: Callable[[], float] = time.monotonic,
        wall_ns: Callable[[], int] = time.time_ns,
        slots: ScannerSlots | None = None,
    ) -> None:
        self.expected = tuple(expected)
        self.grace = grace
        self.no_map_after = no_map_after
        self._clock = clock
        self._wall_ns = wall_ns
        self.slots = slots if slots is not None else ScannerSlots(clock=clock)
        self._lock = threading.Lock()
        self._started = clock()
        self.grid: Grid | None = None
        self._grid_at: float | None = None
        self._grid_rate = RateMeter(RATE_WINDOW, clock)
        # Scan arrival times per scanner ("" the unnamed one): its rate, and the total.
        self._scan_rates: dict[str, RateMeter] = {}  # per scanner ("" for the unnamed one)
        self._age_ms: collections.deque[float] = collections.deque(maxlen=21)
        self._scan_to_map_ms: collections.deque[float] = collections.deque(maxlen=21)
        # (seq, stamp_ns) of recent scans → arrival: the grid made from one carries both (each
        # scanner counts its own seq, so the seq alone could name another scanner's scan).
        self._scan_arrivals: collections.OrderedDict[tuple[int, int], float] = (
            collections.OrderedDict()
        )
        self._services: dict[str, Service] = {}
        self._gone_at: dict[str, float] = {}
        self.grids_in = 0
        self.scans_in = 0

    # --- inputs (any thread) -------------------------------------------------------------

    def on_grid(self, grid: Grid) -> None:
        now, wall = self._clock(), self._wall_ns()
        with self._lock:
            self.grid = grid
            self._grid_at = now
            self.grids_in += 1
            if not grid.stale:
                self._grid_rate.tick()
                self._age_ms.append((wall - grid.stamp_ns) / 1e6)
                arrived = self._scan_arrivals.get((grid.scan_seq, grid.stamp_ns))
                if arrived is not None:
                    self._scan_to_map_ms.append((now - arrived) * 1e3)

    def admit_scanner(self, name: str) -> bool:
        """Whether a scan from scanner ``name`` ("" the unnamed one) is worth decoding: it has
        a slot or could take one (:meth:`ScannerSlots.may_take`)."""
        return self.slots.may_take(name)

    def on_scan(self, scan: Scan, name: str = "") -> bool:
        """A valid scan from scanner ``name`` ("" the unnamed one): counted and True if the
        scanner holds (or now takes) a slot; False if none is free."""
        if not self.slots.take(name):
            return False
        with self._lock:
            self.scans_in += 1
            now = self._clock()
            self._scan_rates.setdefault(name, RateMeter(RATE_WINDOW, self._clock)).tick()
            self._scan_arrivals[(scan.seq, scan.stamp_ns)] = now
            while len(self._scan_arrivals) > 64:
                self._scan_arrivals.popitem(last=False)
        return True

    def forget_idle_scanners(self) -> list[str]:
        """The scanners that lost their slot since the last call (no valid scan for
        ``slots.idle_s``): their figures are forgotten; the caller drops their frames."""
        gone = self.slots.expired()
        with self._lock:
            for name in gone:
                self._scan_rates.pop(name, None)
        return gone

    def on_status(self, status: Status) -> None:
        """A status as :func:`~common.status.receive_status` let it through (this raises
        :class:`~common.status.StatusError` too, if it does not fit its role)."""
        typed = parse_status(status)
        with self._lock:
            svc = admit(self._services, status.role)
            if svc is None:
                raise StatusError(f"more than {MAX_ROLES} roles: {status.role!r} not admitted")
            svc.status = status
            svc.typed = typed
            svc.received = svc.seen = self._clock()
        if isinstance(typed, MapperStatus) and status.role == MapperStatus.ROLE:
            self.slots.configure(typed.mounts)  # the scanners it fuses always have a slot

    def on_alive(self, role: str, alive: bool) -> None:
        with self._lock:
            svc = admit(self._services, role)
            if svc is None:
                return
            svc.alive = alive
            svc.seen = self._clock()
            if alive:
                self._gone_at.pop(role, None)
            else:
                self._gone_at[role] = self._clock()

    # --- outputs -------------------------------------------------------------------------

    def mount(self, name: str = "") -> Pose:
        """Scanner ``name``'s pose in the map frame: its entry in the mapper's ``mounts`` (several
        scanners fused), else the mapper's ``mount`` status field (one scanner), else the map
        frame's origin (where the mapper puts it by default)."""
        mapper = self._typed(MapperStatus)
        if mapper is None:
            return Pose()
        return mapper.mounts.get(name, mapper.mount) if name else mapper.mount

    def mounts(self) -> list[dict[str, Any]]:
        """Several scanners fused (the mapper's ``mounts``): each one's name, pose and whether
        the map holds its scan; empty with one scanner (the page then draws :meth:`mount`)."""
        mapper = self._typed(MapperStatus)
        if mapper is None:
            return []
        return [
            {
                "name": name,
                "x": m.x,
                "y": m.y,
                "yaw": m.yaw,
                "fresh": mapper.sources.get(name) == "fresh",
            }
            for name, m in sorted(mapper.mounts.items())
        ]

    def _found(self, role: str, services: Iterable[str]) -> bool:
        """Whether some service of ``role`` reports (a named scanner counts as a scanner)."""
        return any(role_of(s) == role for s in services)

    def _typed(self, cls: type[_Role]) -> _Role | None:
        with self._lock:
            svc = self._services.get(cls.ROLE)
            typed = svc.typed if svc is not None else None
        return typed if isinstance(typed, cls) else None

    def _scanners(self) -> list[ScannerStatus]:
        """Every scanner's status: the unnamed one's and each named one's (``scanner.NAME``)."""
        with self._lock:
            typed = [s.typed for r, s in self._services.items() if role_of(r) == "scanner"]
        return [t for t in typed if isinstance(t, ScannerStatus)]

    def banners(self) -> list[dict[str, str]]:
        """What the page must say loudly, most serious first: ``{"level", "text"}``."""
        now = self._clock()
        out: list[dict[str, str]] = []
        with self._lock:
            for role in expire(self._services, now):
                self._gone_at.pop(role, None)
            grid, grid_at = self.grid, self._grid_at
            services = dict(self._services)
            gone = dict(self._gone_at)
        for role, at in sorted(gone.items()):
            out.append(
                {"level": "error", "text": f"{role} is gone: liveliness lost {now - at:.0f} s ago"}
            )
        if grid is not None and grid.stale:
            mapper = self._typed(MapperStatus)
            reason = mapper.stale_reason if mapper is not None else ""
            why = f": {reason}" if reason else ""
            out.append({"level": "error", "text": f"map is stale{why}"})
        elif grid_at is not None and now - grid_at > self.no_map_after:
            out.append({"level": "error", "text": f"no new map for {now - grid_at:.0f} s"})
        if now - self._started >= self.grace:
            for role in self.expected:
                if not self._found(role, services):
                    out.append({"level": "warn", "text": f"no {role} found on the network"})
            if grid is None:
                out.append({"level": "warn", "text": "waiting for a first map"})
        for role, svc in sorted(services.items()):
            if role in gone or svc.status is None:
                continue
            why = problem(svc, now)
            if why and not why.startswith("map stale"):
                out.append({"level": "warn", "text": f"{role}: {why}"})
        return out

    def info(self, clients: int = 0) -> dict[str, Any]:
        """The JSON the page shows in its panel (and ``/info.json`` returns)."""
        now = self._clock()
        with self._lock:
            grid = self.grid
            services = {
                r: Service(s.role, s.alive, s.status, s.received, s.typed, s.seen)
                for r, s in self._services.items()
            }
            ages = list(self._age_ms)
            scan_to_map = list(self._scan_to_map_ms)
            grid_rate = self._grid_rate.rate(now)
            scan_rates = {n: m.rate(now) for n, m in sorted(self._scan_rates.items())}
            grids_in, scans_in = self.grids_in, self.scans_in
        scanners = self._scanners()

        def scanner_sum(name: str) -> int | None:  # over every scanner; None: no status yet
            return sum(getattr(s, name) for s in scanners) if scanners else None

        mp = self._typed(MapperStatus)
        figures: dict[str, Any] = {
            # every scanner together; each one's by name ("" the unnamed one) beside it
            "scan_rate_hz": round(sum(scan_rates.values()), 2),
            "scan_rates_hz": {n: round(r, 2) for n, r in scan_rates.items()},
            "map_rate_hz": round(grid_rate, 2),
            "scan_to_map_ms": round(statistics.median(scan_to_map), 1) if scan_to_map else None,
            "age_ms": round(statistics.median(ages), 1) if ages else None,
            "build_ms_p50": mp.build_ms_p50 if mp else None,
            "build_ms_p99": mp.build_ms_p99 if mp else None,
            "scanner_dropped": scanner_sum("dropped"),
            "mapper_dropped": mp.dropped if mp else None,
            "rejected": mp.rejected_total if mp else None,
            "checksum_errors": scanner_sum("checksum_errors"),
            "reconnects": scanner_sum("reconnects"),
            "grids_in": grids_in,
            "scans_in": scans_in,
        }
        roles = {}
        missing = {r for r in self.expected if not self._found(r, services)}
        for role in sorted(set(services) | missing):
            svc = services.get(role)
            age = svc.age(now) if svc else None
            roles[role] = {
                "alive": svc.alive if svc else None,
                "state": svc.status.state if svc and svc.status else None,
                "age_s": None if age is None else round(age, 1),
                "status_stale": age is not None and age > STATUS_STALE_S,
                "figures": dict(key_figures(svc)),
            }
        grid_info = None
        if grid is not None:
            grid_info = {
                "seq": grid.seq,
                "width": grid.width,
                "height": grid.height,
                "resolution": grid.resolution,
                "frame_id": grid.frame_id,
                "stale": grid.stale,
            }
        return {
            "type": "info",
            "figures": figures,
            "services": roles,
            "grid": grid_info,
            "banners": self.banners(),
            "clients": clients,
            "scanners": self.mounts(),
        }
