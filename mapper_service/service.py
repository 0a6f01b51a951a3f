"""The mapper service: scans in on ``<prefix>/scan``, grids out on ``<prefix>/grid``.

Threads, and who owns what:

- Zenoh's callback thread runs :meth:`MapperService._on_scan`. It only copies the payload into
  its scanner's :class:`~mapper_service.mailbox.Mailbox` (two slots per scanner, the newest
  win; a scanner above ``--max-scan-rate`` is throttled there) and wakes the mapper.
- The mapping thread (the caller of :meth:`MapperService.run`) takes the payload and hands it,
  with its arrival, to the sans-I/O :class:`~mapper_service.core.MapperCore`, which decodes it
  (a malformed one is counted by its ``MessageError`` kind and logged once per kind, rate
  limited), maps it and says what to publish; this thread publishes it. It also keeps time:
  it ticks the core, which after ``stale_timeout`` without a valid scan, or when the scanner's
  liveliness token goes away, asks for one all-unknown grid marked stale, and resumes with the
  next valid scan (after a token went, once the token is back).
- The table builder's thread (``tables``) has each traversal table the core asks for built in
  a child process (:mod:`~mapper_service.table_worker`), and waits for it there, so the scans
  traced meanwhile have the interpreter to themselves; where no child can be had, it builds
  the table itself, pausing while a scan is being mapped.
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

import dataclasses
import functools
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any

import zenoh
import zenoh.ext

from common.door import MAX_SCAN_BYTES
from common.grid_age import GridAge, encode_grid_age
from common.health import Heartbeat
from common.keys import Keys, member
from common.ledger import SeqLedger
from common.messages import Grid, encode_grid
from common.odometry import Odometry
from common.pubsub import RateMeter, undeclare_all
from common.ratelimit import RateLimitedLog
from common.ros2.keys import Ros2Keys
from common.status import GridShape, MapperState, MapperStatus
from mapper_service import heap, memory
from mapper_service.config import MapperSettings
from mapper_service.core import MapperCore, Publish, Step
from mapper_service.costmap_out import CostmapOutput
from mapper_service.mailbox import Mailbox, Taken
from mapper_service.notes import Note
from mapper_service.odom_input import subscribe_odometry
from mapper_service.table_worker import ChildTables
from mapper_service.timings import Timings

if TYPE_CHECKING:
    from mapper_service.ros2_out import MapperRos2

log = logging.getLogger("mapper_service")

# Longest the mapping thread sleeps between looks at the stop flag.
_POLL = 0.1
_SLOTS = 2  # scan payloads waiting at most, per scanner (see mapper_service.mailbox)
_BUILD_YIELD = 0.05  # s a table build waits for a scan's mapping at most, per stage


class MapperService:
    def __init__(self, settings: MapperSettings, session: zenoh.Session) -> None:
        self.settings = settings
        self.spec = settings.spec
        self.keys = Keys(settings.prefix)
        self._session = session
        # The tables are built off the mapping thread (in a child process, which a thread of
        # their own waits for): meanwhile the scans are traced, so no scan waits behind a build
        # (the first scans after start, a scanner's new angle set), nor shares the GIL with it.
        self._builder = ThreadPoolExecutor(1, thread_name_prefix="tables")
        self._idle = threading.Event()  # clear while a scan is mapped: a build waits then
        self._idle.set()
        self._tables = ChildTables(pause=self._wait_idle)
        self._core = MapperCore(
            settings,
            stopwatch=time.perf_counter_ns,
            builder=self._builder,
            pause=self._wait_idle,
            make=self._tables,
            make_fan=self._tables.fan,
        )
        self._names = self._core.names
        self._mail = Mailbox(self._names, slots=_SLOTS, max_rate=settings.max_scan_rate)
        self._told: dict[str, bool] = {}  # each scanner's token as the core was last told
        # For a planner (optional): the costmap of each grid.
        self._costmap = CostmapOutput.of(settings)
        self._rl = RateLimitedLog(log)
        self._lock = threading.Lock()  # guards the counters below for snapshot()
        self.grids_out = 0
        self.put_errors = 0
        # The loss ledger of what the mapper sends, and of the odometry it gets (the scans'
        # is the mailbox's): common.ledger.
        self._ledger = SeqLedger()
        self._grid_stream = self.keys.stream_of(self.keys.grid)
        self._age_stream = self.keys.stream_of(self.keys.grid_age)
        self._costmap_stream = self.keys.stream_of(self.keys.costmap)
        self._odom_stream = self.keys.stream_of(self.keys.odom)
        self._map_ns = Timings()  # arrival to grid sent
        self._rate = RateMeter()
        self._latest: bytes | None = None  # the last grid, encoded, for the queryable
        self._pub: Any = None
        self._age_pub: Any = None
        self._ros2: MapperRos2 | None = None
        self.ros2_key = Ros2Keys(settings.ros2_namespace).local_map if settings.ros2 else None

    # --- status --------------------------------------------------------------------------

    def snapshot(self) -> MapperStatus:
        mail = self._mail
        with mail.cond:  # its counters and its ledger at one instant (they move together)
            received, dropped, throttled = mail.received, mail.dropped, mail.throttled
            too_large = mail.too_large
            scans = mail.streams()
        spec = self.spec
        core = self._core.status_fields()
        # The scanner's token; with several, False if one is gone, True once all were seen. Read
        # after the core's fields: a token goes in the mailbox before the core hears of it, so a
        # scanner the core holds missing for its token is never reported alive.
        tokens = mail.tokens()
        alive = False if False in tokens else (None if None in tokens else True)
        rejected: dict[str, int] = core.pop("rejected")
        if throttled:
            rejected["too_fast"] = throttled
        if too_large:
            rejected["too_large"] = too_large
        if core["stale"]:
            state = MapperState.STALE
        else:
            state = MapperState.MAPPING if core["scans_in"] else MapperState.WAITING
        with self._lock:
            grids_out, put_errors, rate = self.grids_out, self.put_errors, self._rate.rate()
            streams = self._ledger.snapshot()
        core["errors"] += put_errors
        streams |= scans
        if core.get("odom_rejected") and self._odom_stream in streams:
            streams[self._odom_stream].lost |= core["odom_rejected"]  # by kind, never used
        return MapperStatus(
            state=state,
            received=received,
            grids_out=grids_out,
            dropped=dropped,
            rejected=rejected,
            rejected_total=sum(rejected.values()),
            ros2_sent=self._ros2.map.sent if self._ros2 else 0,
            ros2_skipped=self._ros2.map.skipped if self._ros2 else 0,
            map_ms_p50=self._map_ns.percentile_ms(50),
            map_ms_p99=self._map_ns.percentile_ms(99),
            rate_hz=round(rate, 2),
            scanner_alive=alive,
            grid=GridShape(width=spec.width, height=spec.height, resolution=spec.resolution),
            mount=dataclasses.replace(spec.mount, z=self.settings.mount_z),
            mounts={
                m.name: dataclasses.replace(m.pose, z=self.settings.mount_z)
                for m in self.settings.scanners
            },
            **core,
            table_child_failures=self._tables.failed,
            **(self._costmap.status() if self._costmap is not None else {}),
            streams=streams,
        )

    # --- Zenoh callbacks (Zenoh's threads) -------------------------------------------------

    def _on_scan(self, sample: zenoh.Sample, source: str = "") -> None:
        if (size := len(sample.payload)) > MAX_SCAN_BYTES:  # never copied nor read
            self._mail.refused(source)
            self._rl.log(
                f"too_large:{source}",
                logging.WARNING,
                "ignored (too_large): %d bytes on %s (a scan is at most %d)",
                size,
                sample.key_expr,
                MAX_SCAN_BYTES,
            )
        elif not self._mail.put(source, sample.payload.to_bytes()):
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

    # (the odometry subscribers' sink: mapper_service.odom_input.OdometrySink)

    def odometry_payload(self, payload: bytes) -> None:
        self._odometry_arrived()
        self._log(self._core.odometry_payload(payload, wall_ns=time.time_ns()).notes)

    def odometry(self, odom: Odometry) -> None:
        self._odometry_arrived()
        self._log(self._core.odometry(odom, wall_ns=time.time_ns()).notes)

    def _odometry_arrived(self) -> None:
        """One odometry sample in (Odometry v1 has no seq: counted, its refusals by kind)."""
        with self._lock:
            self._ledger.received(self._odom_stream, None)

    def odometry_refused(self, kind: str, detail: str) -> None:
        self._log(self._core.odometry_refused(kind, detail).notes)

    # --- main loop -----------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        s = self._session
        self._tables.start()  # the first table's child, loading while the rest is declared
        heap.keep_freed()  # (the warm-up's pages then stay for the first scans)
        self._core.warm_up()  # (meanwhile: the first scan is then traced warm)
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
        settings = self.settings
        subs += subscribe_odometry(
            s,
            self,
            self.keys,
            bridge_namespace=settings.ros2_namespace if settings.ros2 else None,
            rmw=settings.rmw_zenoh,
            node=node,
        )
        if settings.memory > 0:  # the age layer of each grid, on <prefix>/grid/age
            self._age_pub = s.declare_publisher(
                self.keys.grid_age, encoding=zenoh.Encoding(GridAge.ENCODING), express=True
            )
        every = settings.status_every
        heartbeat = Heartbeat(s, self.keys, self.snapshot, logger=log, log_every=every)
        heartbeat.open()
        if self._costmap is not None:  # (closed with the other outputs)
            self._costmap.open(s, node, self._rl)
        if self._ros2 is not None:
            self._ros2.open_tf()
        spec = self.spec
        if settings.memory > 0 and not memory.COMPILED:
            log.warning(
                "memory: its compiled kernel is not built here (no C compiler when localmap was"
                " installed): the NumPy path runs, about 3 times slower (docs/mapper.md, Costs)"
            )
        log.info(
            "mapper ready: %s -> %s%s%s, %d x %d cells at %g m, stale after %g s",
            ", ".join(self.keys.scan_of(n) for n in self._names),
            self.keys.grid,
            self._ros2.map.describe() if self._ros2 else "",
            f"; costmap on {', '.join(self._costmap.keys)}" if self._costmap else "",
            spec.width,
            spec.height,
            spec.resolution,
            settings.stale_timeout,
        )
        try:
            self._loop(stop)
        finally:
            undeclare_all(*subs, queryable)
            heartbeat.close()
            undeclare_all(self._pub, self._age_pub, self._costmap)
            if self._ros2 is not None:
                self._ros2.close()
            self._tables.close()  # (a child still building is killed)
            self._builder.shutdown(wait=False, cancel_futures=True)

    def _loop(self, stop: threading.Event) -> None:
        """Mailbox to core, core to outputs: each wake turns what came into the core's events
        (tokens first, then the scan, then a tick) and publishes what they return."""
        core, mail = self._core, self._mail
        core.start(time.perf_counter_ns())
        while not stop.is_set():
            wait = core.wait_s(time.perf_counter_ns())
            taken, gone = mail.take(_POLL if wait is None else min(wait, _POLL))
            now, wall = time.perf_counter_ns(), time.time_ns()
            self._emit(self._tokens(gone, now, wall))
            if taken is not None:
                self._emit(self._scan(taken, now, wall), taken)
            self._emit(core.tick(now_ns=time.perf_counter_ns(), wall_ns=time.time_ns()))

    def _tokens(self, gone: set[str], now: int, wall: int) -> Step:
        """The tokens that went (``gone``) or came since the last wake, as the core's events."""
        step = Step()
        for n in self._names:
            if n in gone:
                step.extend(self._core.token(n, False, now_ns=now, wall_ns=wall))
                self._told[n] = False
            if self._mail.alive(n) and not self._told.get(n, False):
                step.extend(self._core.token(n, True, now_ns=now, wall_ns=wall))
                self._told[n] = True
        return step

    def _scan(self, taken: Taken, now: int, wall: int) -> Step:
        """The core's scan event, with any table build paused meanwhile."""
        self._idle.clear()
        try:
            return self._core.scan(
                taken.payload, taken.source, arrived_ns=taken.arrived_ns, now_ns=now, wall_ns=wall
            )
        finally:
            self._idle.set()

    def _wait_idle(self) -> None:
        """(The table builder's pause) until no scan is being mapped, or at most a while."""
        self._idle.wait(_BUILD_YIELD)

    def _emit(self, step: Step, taken: Taken | None = None) -> None:
        """Publish what the core asked for, then log its notes."""
        for source, cause in step.lost:
            self._mail.lost(source, cause)
        for out in step.grids:
            self._publish(out)
        if step.mapped and taken is not None:
            self._map_ns.add(time.perf_counter_ns() - taken.arrived_ns)
        if step.tables_built:  # (after the grid went out: it need not wait for this)
            heap.release()  # a table built here peaks at ~3x its size; give that back
        self._log(step.notes)

    def _log(self, notes: list[Note]) -> None:
        for n in notes:
            self._rl.log(n.key, n.level, n.msg, *n.args)

    def _publish(self, out: Publish) -> None:
        """Put one grid (its age layer first, so a viewer holds a grid's layer when the grid
        comes) on every output; a failure (e.g. the session closing) is counted and logged."""
        grid = out.grid
        sent: list[str] = []  # the streams it went out on, for the ledger
        try:
            payload = encode_grid(grid)
            self._latest = payload
            if out.age is not None and self._age_pub is not None:
                self._age_pub.put(encode_grid_age(out.age))
                sent.append(self._age_stream)
            self._pub.put(payload)
            sent.append(self._grid_stream)
            if self._ros2 is not None:
                self._ros2.put(grid)
            # the costmap after its grid went out, made only for a listener (the core's layer)
            made = out.costmap
            if self._costmap is not None and made is not None and self._costmap.put(grid.seq, made):
                sent.append(self._costmap_stream)
        except Exception as e:
            with self._lock:
                self.put_errors += 1
                for stream in sent:
                    self._ledger.published(stream, grid.seq)
                # the grid, unless it went out and its costmap did not
                failed = self._costmap_stream if self._grid_stream in sent else self._grid_stream
                self._ledger.lost(failed, "put_failed")
            self._rl.log("error", logging.ERROR, "could not publish grid %d: %r", grid.seq, e)
            return
        with self._lock:
            self.grids_out += 1
            for stream in sent:
                self._ledger.published(stream, grid.seq)
            self._rate.tick()
