"""The mapper service: scans in on ``<prefix>/scan``, grids out on ``<prefix>/grid``.

Threads, and who owns what:

- Zenoh's callback thread runs :meth:`MapperService._on_scan`. It only copies the payload into
  its scanner's :class:`~mapper_service.mailbox.Mailbox` (two slots per scanner, the newest
  win; a scanner above ``--max-scan-rate`` is throttled there) and wakes the mapper.
- The mapping thread (the caller of :meth:`MapperService.run`) takes the payload, decodes it
  (a malformed one is counted by its ``MessageError`` kind and logged once per kind, rate
  limited), builds the grid with the pure kernel and publishes it. It also keeps time: after
  ``stale_timeout`` without a valid scan, or when the scanner's liveliness token goes away, it
  publishes one all-unknown grid marked stale, and resumes with the next valid scan (after a
  token went, once the token is back).
- A queryable on ``<prefix>/grid`` answers every ``get`` with the latest grid.
- Unless ROS 2 output is off, each grid also goes out as a CDR ``nav_msgs/msg/OccupancyGrid``
  on the zenoh-bridge-ros2dds key ``local_map`` (``NS/local_map``), through an
  AdvancedPublisher that caches the latest map for late transient-local subscribers.
- :class:`~common.health.Heartbeat` declares ``<prefix>/alive/mapper`` and publishes the status.

Several scanners (``--scanner NAME=…``): one subscriber per ``<prefix>/scan/NAME`` and per
liveliness token ``<prefix>/alive/scanner.NAME``, each into its own mailbox, so a flood on
one scanner's key cannot push out another's scans. Every valid scan maps that scanner's scan and
fuses it with the newest of every other fresh scanner (:class:`~mapper_service.fusion.Fusion`
keeps their kernel outputs, so a grid still costs one kernel call), and is published at once:
grids come at the scanners' combined rate, each as fresh as the scan that made it. A scanner
with no valid scan for ``stale_timeout`` (or whose token goes away) drops out: a grid without
it goes out at once, naming it ``missing`` in ``sources``; the grid goes stale only when no
scanner is left.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import functools
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
import zenoh
import zenoh.ext

from common.health import Heartbeat
from common.keys import Keys, member
from common.messages import Grid, MessageError, OdomPose, Scan, decode_scan, encode_grid
from common.pubsub import RateMeter, undeclare_all
from common.ratelimit import RateLimitedLog
from common.ros2.keys import Ros2Keys
from common.status import GridShape, MapperState, MapperStatus
from mapper_service.admission import Refusal, refusal
from mapper_service.config import MapperSettings
from mapper_service.costmap_out import CostmapOutput
from mapper_service.filters import ScanFilters
from mapper_service.fusion import Fusion
from mapper_service.mailbox import Mailbox, Taken
from mapper_service.motion import Motion
from mapper_service.tf_options import FUSED_FRAME
from mapper_service.timings import Timings

if TYPE_CHECKING:
    from mapper_service.ros2_out import MapperRos2

log = logging.getLogger("mapper_service")

# Longest the mapping thread sleeps between looks at the stop flag.
_POLL = 0.1
_SLOTS = 2  # scan payloads waiting at most, per scanner (see mapper_service.mailbox)
_BUILD_YIELD = 0.05  # s a table build waits for a scan's mapping at most, per stage


def _release_memory() -> None:
    """Return freed heap to the OS (glibc keeps it otherwise); a no-op elsewhere."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).malloc_trim(0)


class MapperService:
    def __init__(self, settings: MapperSettings, session: zenoh.Session) -> None:
        self.settings = settings
        self.spec = settings.spec
        self.keys = Keys(settings.prefix)
        self._session = session
        scanners = settings.scanners
        # One scanner is a fusion of one: the unnamed scanner "" at the spec's own mount. Its
        # tables are built on a thread of their own: meanwhile the scans are traced, so no scan
        # waits behind a build (the first scans after start, a scanner's new angle set).
        self._builder = ThreadPoolExecutor(1, thread_name_prefix="tables")
        self._idle = threading.Event()  # clear while a scan is mapped: a build waits then
        self._idle.set()
        self._fusion = Fusion(self.spec, scanners, builder=self._builder, pause=self._wait_idle)
        self._names = tuple(self._fusion.mounts)
        self._mail = Mailbox(self._names, slots=_SLOTS, max_rate=settings.max_scan_rate)
        # For a planner (both optional): scan filters, and the costmap of each grid.
        self._filters = ScanFilters(settings.shadow, settings.speckle)
        self._costmap = CostmapOutput.of(settings)
        self._last_cached_at: dict[str, float] = {}  # per scanner: its last cheap scan mapped
        self._mapped_at = 0.0  # when the last valid scan was mapped (monotonic, as the above)
        self._newest: dict[str, Scan] = {}  # per scanner, its last scan mapped
        self._missing: dict[str, str] = {}  # scanners out of the fused grid, and why
        self._refused = 0  # scans refused as too costly since the last one mapped
        self._rl = RateLimitedLog(log)
        self._motion = Motion(settings, self._rl)  # odometry, deskew, memory: a moving robot
        self._lock = threading.Lock()  # guards the counters below for snapshot()
        self.scans_in = 0
        self.grids_out = 0
        self.rejected: dict[str, int] = {}
        self.errors = 0
        self.traced = 0  # scans answered by tracing while their table was being built
        self._built_seen = 0
        self.stale = False
        self.stale_reason = ""
        self._grid_seq = -1
        self._last_scan_seq = -1
        self._build_ns = Timings()  # the kernel's time per scan, the last scans only
        self._map_ns = Timings()  # arrival to grid sent
        self._rate = RateMeter()
        self._latest: bytes | None = None  # the last grid, encoded, for the queryable
        self._pub: Any = None
        self._ros2: MapperRos2 | None = None
        self.ros2_key = Ros2Keys(settings.ros2_namespace).local_map if settings.ros2 else None
        # A fused grid is in the robot's frame, whatever frame each scan is in; one unnamed
        # scanner's grids are in its scans' frame unless --frame-id names one.
        self._frame_id = settings.frame_id or (FUSED_FRAME if scanners else "laser")
        self._frame_of_scan = not (settings.frame_id or scanners)
        ox, oy = self.spec.origin
        self._position = (ox, oy, 0.0)

    # --- status --------------------------------------------------------------------------

    def snapshot(self) -> MapperStatus:
        mail = self._mail
        with mail.cond:
            received, dropped, throttled = mail.received, mail.dropped, mail.throttled
        tokens = mail.tokens()
        # The scanner's token; with several, False if one is gone, True once all were seen.
        alive = False if False in tokens else (None if None in tokens else True)
        spec = self.spec
        with self._lock:
            rejected = dict(self.rejected)
            if throttled:
                rejected["too_fast"] = throttled
            if self.stale:
                state = MapperState.STALE
            else:
                state = MapperState.MAPPING if self.scans_in else MapperState.WAITING
            return MapperStatus(
                state=state,
                received=received,
                scans_in=self.scans_in,
                grids_out=self.grids_out,
                dropped=dropped,
                rejected=rejected,
                rejected_total=sum(rejected.values()),
                errors=self.errors,
                ros2_sent=self._ros2.map.sent if self._ros2 else 0,
                ros2_skipped=self._ros2.map.skipped if self._ros2 else 0,
                build_ms_p50=self._build_ns.percentile_ms(50),
                build_ms_p99=self._build_ns.percentile_ms(99),
                map_ms_p50=self._map_ns.percentile_ms(50),
                map_ms_p99=self._map_ns.percentile_ms(99),
                traced=self.traced,
                tables_built=sum(c.built for c in self._fusion.caches.values()),
                rate_hz=round(self._rate.rate(), 2),
                stale=self.stale,
                stale_reason=self.stale_reason,
                scanner_alive=alive,
                last_scan_seq=self._last_scan_seq,
                grid_seq=self._grid_seq,
                grid=GridShape(width=spec.width, height=spec.height, resolution=spec.resolution),
                mount=dataclasses.replace(spec.mount, z=self.settings.mount_z),
                mounts={
                    m.name: dataclasses.replace(m.pose, z=self.settings.mount_z)
                    for m in self.settings.scanners
                },
                sources=self._sources(),
                **self._motion.status_fields(),
                **self._filters.status(),
                **(self._costmap.status() if self._costmap is not None else {}),
            )

    def _sources(self) -> dict[str, str]:
        """Each named scanner: "fresh" (its newest scan is in the grid) or "missing"."""
        held = self._fusion.held
        return {n: "fresh" if n in held else "missing" for n in self._names if n}

    # --- Zenoh callbacks (Zenoh's threads) -------------------------------------------------

    def _on_scan(self, sample: zenoh.Sample, source: str = "") -> None:
        if not self._mail.put(source, sample.payload.to_bytes()):
            self._rl.log(
                f"too_fast:{source}",
                logging.WARNING,
                "throttled scanner %s: more than %g scans a second (--max-scan-rate)",
                source or "(unnamed)",
                self.settings.max_scan_rate,
            )

    def _on_scanner_token(self, sample: zenoh.Sample, source: str = "") -> None:
        self._mail.token(source, sample.kind != zenoh.SampleKind.DELETE)

    def _on_query(self, query: zenoh.Query) -> None:
        latest = self._latest
        if latest is None:
            return  # nothing mapped yet: the get ends with no reply
        try:
            query.reply(self.keys.grid, latest, encoding=zenoh.Encoding(Grid.ENCODING))
        except Exception as e:  # a selector that does not intersect our key, a closed session
            self._rl.log("query", logging.WARNING, "could not answer a grid query: %s", e)

    # --- main loop -----------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        s = self._session
        self._pub = s.declare_publisher(
            self.keys.grid, encoding=zenoh.Encoding(Grid.ENCODING), express=True
        )
        queryable = s.declare_queryable(self.keys.grid, self._on_query, complete=True)
        if self.ros2_key is not None or self.settings.rmw_zenoh is not None:
            # ROS 2's modules only when its output is on (see mapper_service.ros2_out)
            from mapper_service.ros2_out import MapperRos2  # noqa: PLC0415

            self._ros2 = MapperRos2(s, self.settings, self.ros2_key, self._rl)
        subs: list[Any] = []
        for name in self._names:
            subs.append(
                s.liveliness().declare_subscriber(
                    self.keys.alive(member("scanner", name)),
                    functools.partial(self._on_scanner_token, source=name),
                    history=True,
                )
            )
            subs.append(
                s.declare_subscriber(
                    self.keys.scan_of(name), functools.partial(self._on_scan, source=name)
                )
            )
        node = self._ros2.map.node if self._ros2 is not None else None
        self._motion.open(s, self.keys, self.settings, node)
        heartbeat = Heartbeat(
            s, self.keys, self.snapshot, logger=log, log_every=self.settings.status_every
        )
        heartbeat.open()
        if self._costmap is not None:  # (closed with the other outputs)
            self._costmap.open(s, node, self._rl)
        if self._ros2 is not None:
            self._ros2.open_tf()
        spec = self.spec
        log.info(
            "mapper ready: %s -> %s%s%s, %d x %d cells at %g m, stale after %g s",
            ", ".join(self.keys.scan_of(n) for n in self._names),
            self.keys.grid,
            self._ros2.map.describe() if self._ros2 else "",
            f"; costmap on {', '.join(self._costmap.keys)}" if self._costmap else "",
            spec.width,
            spec.height,
            spec.resolution,
            self.settings.stale_timeout,
        )
        try:
            self._loop(stop)
        finally:
            undeclare_all(*subs, queryable)
            heartbeat.close()
            undeclare_all(self._pub, self._motion, self._costmap)
            if self._ros2 is not None:
                self._ros2.close()
            self._builder.shutdown(wait=False, cancel_futures=True)

    def _loop(self, stop: threading.Event) -> None:
        mail = self._mail
        timeout = self.settings.stale_timeout
        start = time.monotonic()
        last_valid = dict.fromkeys(self._names, start)  # start-up counts as a valid scan
        while not stop.is_set():
            due = min(last_valid[n] for n in self._due())
            wait = _POLL if self.stale else due + timeout - time.monotonic()
            taken, gone = mail.take(min(wait, _POLL))
            # A scanner whose token went stays out until its token is back: its scan sent before
            # may arrive after the token's deletion (declarations go ahead of data) and must not
            # bring it back nor turn the stale grid fresh (no token ever: never judged by one).
            if taken is not None and mail.alive(taken.source) is False:
                who = taken.source or "the scanner"
                self._reject("scanner_gone", f"a scan of {who} after its token went")
                taken = None
            if taken is not None:
                # A late wake (a loaded machine) changes nothing: what was silent for the timeout
                # before this scan arrived goes missing (or stale) first, its cost judged then.
                at = time.monotonic() - (time.perf_counter_ns() - taken.arrived_ns) / 1e9
                self._expire(set(), last_valid, timeout, now=at)
                if self._map_idle(taken, at):
                    last_valid[taken.source] = self._mapped_at
            self._expire(gone, last_valid, timeout)

    def _wait_idle(self) -> None:
        """(The table builder's pause) until no scan is being mapped, or at most a while."""
        self._idle.wait(_BUILD_YIELD)

    def _map_idle(self, taken: Taken, at: float) -> bool:
        """:meth:`_map`, with any table build paused meanwhile."""
        self._idle.clear()
        try:
            return self._map(taken.payload, taken.arrived_ns, taken.source, at)
        finally:
            self._idle.set()

    def _due(self) -> tuple[str, ...]:
        """The scanners whose staleness the loop waits for: those in the grid (all of them
        while none is)."""
        return self._fusion.held or self._names

    def _expire(
        self, gone: set[str], last_valid: dict[str, float], timeout: float, now: float | None = None
    ) -> None:
        """Drop the scanners gone or silent for ``timeout`` (at ``now``, monotonic: by default
        this moment); publish the grid of the rest at once, or the stale grid when none is
        left."""
        fusion = self._fusion
        now = time.monotonic() if now is None else now
        dropped = False
        for n in self._names:
            if n in gone:
                why = (
                    "its liveliness token went away"
                    if n
                    else "the scanner's liveliness token went away"
                )
            elif now - last_valid[n] >= timeout and n not in self._missing:
                why = f"no valid scan for {timeout:g} s"
            else:
                continue
            self._missing[n] = why
            if n in fusion.held:
                fusion.drop(n)
                dropped = True
                if n:  # (the one unnamed scanner's absence is the stale grid's reason)
                    self._rl.log(f"missing:{n}", logging.WARNING, "scanner %s missing: %s", n, why)
        refused = f" ({self._refused} refused as too costly)" if self._refused else ""
        if fusion.held:
            if dropped:
                newest = max((self._newest[n] for n in fusion.held), key=lambda s: s.stamp_ns)
                self._publish(newest, fusion.grid())
        elif self._names == ("",):  # the unnamed scanner: its own reason
            if gone or (not self.stale and "" in self._missing):
                self._go_stale(self._missing[""] + ("" if gone else refused))
        elif not self.stale and (gone or all(n in self._missing for n in self._names)):
            whys = "; ".join(f"{n}: {self._missing.get(n, '?')}" for n in self._names)
            self._go_stale(f"no scanner fresh ({whys}){refused}")

    def _map(self, payload: bytes, arrived_ns: int, source: str, at: float) -> bool:
        """Decode, map and publish a payload that arrived ``at`` (monotonic); True if valid."""
        try:
            scan = decode_scan(payload)
        except MessageError as e:
            self._reject(e.kind, e.detail)
            return False
        if (why := refusal(scan, time.time_ns())) is not None:
            self._reject(*why)
            return False
        scan = self._filters.apply(scan)  # mixed pixels and speckles: no data
        fusion = self._fusion
        cache = fusion.caches[source]
        cached = fusion.cached(source, scan)
        if (why := self._affordable(scan, cached, source, at)) is not None:
            self._refused += 1
            self._reject(*why)
            return False
        try:
            t0 = time.perf_counter_ns()
            traced = cache.traced
            data, odom, age = self._motion.grid(scan, fusion, source)
            t1 = time.perf_counter_ns()
            if (built := sum(c.built for c in fusion.caches.values())) != self._built_seen:
                self._built_seen = built
                _release_memory()  # building a table peaks at ~3x its size; give that back
            if cache.traced != traced:
                with self._lock:
                    self.traced += 1
            # its table asked for now: the next scans of these angles will be cheap
            cached = cached or fusion.cached(source, scan)
            self._mapped_at = time.monotonic()  # valid from now (and cheap, if cached)
            if cached:
                self._last_cached_at[source] = self._mapped_at
            self._newest[source] = scan
            if self._missing.pop(source, None) is not None and len(self._names) > 1:
                self._rl.log(f"back:{source}", logging.INFO, "scanner %s is back", source)
            self._publish(scan, data, odom, age)
        except Exception as e:  # a bug must not stop the map: count it and carry on
            with self._lock:
                self.errors += 1
            self._rl.log("error", logging.ERROR, "could not map scan %d: %r", scan.seq, e)
            log.debug("mapping failed", exc_info=True)
            return False
        t2 = time.perf_counter_ns()
        self._refused = 0
        with self._lock:
            self.scans_in += 1
            self._build_ns.add(t1 - t0)
            self._map_ns.add(t2 - arrived_ns)
            resumed = self.stale
            self.stale = False
            self.stale_reason = ""
        if resumed:
            self._rl.log(
                "resumed", logging.INFO, "resumed: mapping scans again (scan %d)", scan.seq
            )
        return True

    def _reject(self, kind: str, detail: str) -> None:
        with self._lock:
            self.rejected[kind] = self.rejected.get(kind, 0) + 1
        self._rl.log(kind, logging.WARNING, "rejected scan (kind=%s): %s", kind, detail)

    def _affordable(self, scan: Scan, cached: bool, source: str, at: float) -> Refusal | None:
        """Why this scan is not worth its cost now (a rejection kind and detail), or None.

        A scan with more than ``max_beams`` beams is refused. A scan whose traversal table is
        cached costs a millisecond or so; one that needs tracing (a new angle set, new limits,
        or a table too large to keep) costs up to seconds, and while it is traced the scans
        arriving meanwhile are replaced in the mailbox. So it is mapped only when no scan with a
        cached table went through within the stale timeout: a scanner that changes its angles
        (or the first scan) waits at most that long, while a flood of costly scans from another
        source never starves the usual one. With several named scanners, each is judged on its
        own scans (a first scan from the rear is not refused for the front's cached ones).
        """
        n, limit = int(scan.ranges.size), self.settings.max_beams
        if n > limit:
            return "too_many_beams", f"{n} beams (limit {limit}: --max-beams)"
        if cached:
            return None
        last = self._last_cached_at.get(source, -float("inf"))
        if at - last < self.settings.stale_timeout:  # (at its arrival, as its staleness)
            why = (
                f"scan {scan.seq}: {n} beams whose traversal is not cached, while scans with a "
                "cached one keep arriving"
            )
            return "too_costly", why
        return None

    def _publish(
        self,
        scan: Scan | None,
        data: npt.NDArray[np.int8],
        odom: OdomPose | None = None,
        age: npt.NDArray[np.uint16] | None = None,
    ) -> None:
        """Publish the grid of ``scan`` (placed at odometry pose ``odom``, with the age layer
        ``age``), or (None) an all-unknown stale grid."""
        with self._lock:
            self._grid_seq += 1
            if scan is not None:
                self._last_scan_seq = scan.seq
                if self._frame_of_scan:
                    self._frame_id = scan.frame_id
        grid = Grid(
            seq=self._grid_seq,
            stamp_ns=scan.stamp_ns if scan is not None else time.time_ns(),
            frame_id=self._frame_id,
            resolution=self.spec.resolution,
            width=self.spec.width,
            height=self.spec.height,
            position=self._position,
            data=data,
            values=self.spec.values,
            scan_seq=self._last_scan_seq,
            stale=scan is None,
            sources=self._sources(),
            odom=odom,
        )
        payload = encode_grid(grid)
        self._latest = payload
        if age is not None:  # first, so a viewer holds a grid's age layer when the grid comes
            self._motion.publish_age(grid, age)
        self._pub.put(payload)
        if self._ros2 is not None:
            self._ros2.put(grid)
        if self._costmap is not None:
            self._costmap.put(grid)
        with self._lock:
            self.grids_out += 1
            self._rate.tick()

    def _go_stale(self, reason: str) -> None:
        """Publish one all-unknown stale grid (once per stale spell; a later reason is noted)."""
        with self._lock:
            was, self.stale, self.stale_reason = self.stale, True, reason
        if was:
            return
        try:
            self._publish(None, np.full(self.spec.size, self.spec.values.unknown, dtype=np.int8))
        except Exception as e:  # e.g. the session is closing
            with self._lock:
                self.errors += 1
            self._rl.log("error", logging.ERROR, "could not publish the stale grid: %r", e)
            return
        self._rl.log("stale", logging.WARNING, "stale: %s; published an all-unknown grid", reason)
