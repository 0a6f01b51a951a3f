"""The Foxglove bridge: localmap's Zenoh keys in, the Foxglove WebSocket protocol out.

Threads, and who owns what:

- Zenoh's callback threads decode each grid, scan and mapper status (a bad one is counted by
  kind and logged once, then at most every 10 s) and drop it into :class:`Latest`, one slot
  per kind (the grid, and each scanner's scans): a newer message replaces one not yet sent
  (counted as replaced), so a slow conversion never queues up.
- The ``foxglove`` worker thread takes the slots, converts (:mod:`localmap.foxglove.convert`)
  and logs to the SDK's channels, only while a client is subscribed to the channel.
- The SDK's server (its own Rust threads) listens on a private loopback address and sends
  what was logged, from a queue of :data:`BACKLOG` messages per connection.
- The front (:mod:`localmap.foxglove.front`, its own asyncio thread) is what clients reach:
  it refuses what the web viewer refuses (Host, Origin), caps connections and handshake time,
  and relays to the SDK's server with a per-client queue bounded in bytes (the oldest message
  dropped first), so a slow or hostile client costs a bounded amount of memory.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import quote

import foxglove
import zenoh
from foxglove.channels import FrameTransformsChannel, GridChannel, LaserScanChannel
from foxglove.messages import FrameTransforms
from foxglove.websocket import WebSocketServer

from common.keys import MAX_SCANNERS, Keys
from common.messages import FRAME_ID_MAX, Grid, MessageError, Scan, decode_scan
from common.pubsub import undeclare_all
from common.ratelimit import RateLimitedLog
from common.status import MapperStatus, Mount, StatusError, receive_status
from localmap.foxglove.banner import update_banner
from localmap.foxglove.convert import frame_transform, to_foxglove_grid, to_laser_scan
from localmap.foxglove.costmap_feed import COSTMAP_TOPIC, CostmapFeed
from localmap.foxglove.front import Front
from localmap.foxglove.gate import COSTMAP_SHARE, Gate
from localmap.foxglove.latest import Counts, Latest
from localmap.foxglove.limits import FOXGLOVE_ORIGINS, FrontLimits
from localmap.foxglove.listener import Subscriptions
from localmap.foxglove.sdk_server import BACKLOG, CannotServe, PrivateServer, start_server
from localmap.foxglove.transforms import FRAMES_PER_SCANNER, Transform, TransformTable
from localmap.scanner_slots import ScannerSlots
from localmap.tool import FOXGLOVE_PORT, Serving, StackServer
from localmap.viewer.hosts import HostPolicy

__all__ = [
    "BACKLOG",
    "FOXGLOVE_ORIGINS",
    "FRAMES_PER_SCANNER",
    "GRID_TOPIC",
    "MAX_GRID_CELLS",
    "SCAN_TOPIC",
    "TF_TOPIC",
    "CannotServe",
    "FoxgloveBridge",
    "Latest",
    "scan_topic",
    "start_server",
]

log = logging.getLogger("localmap.foxglove")
# The SDK's own lines (a few per connection, at info) only from warnings up: a client that
# reconnects in a loop must not flood the log; the front logs refusals, rate-limited.
logging.getLogger("foxglove").setLevel(logging.WARNING)

# The topics: the ROS 2 output's names (docs/ros2.md), carrying Foxglove's own schemas.
GRID_TOPIC = "/local_map"
SCAN_TOPIC = "/scan"
TF_TOPIC = "/tf"
# Named scanners (<prefix>/scan/NAME) each get a channel /scan/NAME with their first valid scan,
# by localmap.scanner_slots (the mapper's scanners always, at most MAX_SCANNERS others, which
# lose theirs after IDLE_S without a scan): a publisher on <prefix>/scan/<anything> cannot make
# the server advertise without end, nor lock a real scanner out (/scan is always there).
# The most cells a grid may have to be served (2048 x 2048: 82 m at 4 cm, as the web viewer):
# 21 MB a message at five bytes a cell. A larger grid is refused (grid:too_large).
MAX_GRID_CELLS = 2048 * 2048
SUMMARY_EVERY = 30.0  # s between summary log lines
WAKE_S = 0.5  # the worker's longest sleep (so it sees the banner and summary clocks)
# A new subscriber's resend of the latest grid or transforms goes to every subscriber (the SDK
# cannot log to one client): at most once a second per topic, so churn costs others little.
RESEND_EVERY = 1.0
APP_URL = FOXGLOVE_ORIGINS[0]  # a link that opens the web app on this server
SDK_STOP_WAIT = 0.5  # s for the SDK's server to stop (with the front's 0.8, the worker's 0.3)


def scan_topic(name: str) -> str:
    """The channel of scanner ``name``'s scans: ``/scan`` unnamed, ``/scan/NAME`` named (the
    ROS 2 copies' topics, docs/ros2.md)."""
    return f"{SCAN_TOPIC}/{name}" if name else SCAN_TOPIC


@dataclass(frozen=True, kw_only=True)
class FoxgloveServing(Serving):
    port: int = FOXGLOVE_PORT
    backlog: int = BACKLOG  # messages the SDK queues per connection before the oldest go
    max_cells: int = MAX_GRID_CELLS
    grid_rate: float = 0.0  # grids a second at most (0: every grid)
    limits: FrontLimits = field(default_factory=FrontLimits)  # connections, time, bytes, churn
    allow_origins: tuple[str, ...] = FOXGLOVE_ORIGINS
    allow_hosts: tuple[str, ...] = ()


APP = FoxgloveServing()  # 127.0.0.1, on the bridge's port


# The front's counts of clients disconnected by the server: too slow to read, given up by the
# SDK (its queue full), or idle at the cap for a newcomer.
LET_GO = ("too_slow", "closed_by_sdk", "let_go:idle")


class FoxgloveBridge(StackServer):
    def __init__(self, session: zenoh.Session, keys: Keys, serving: FoxgloveServing = APP) -> None:
        super().__init__(session, keys, serving, max_cells=serving.max_cells)
        self._backlog = serving.backlog
        self._max_cells = serving.max_cells
        # At most grid_rate grids a second (0: every grid); a held-back grid is replaced by a
        # newer one, so the client still gets the newest map, only less often.
        rate = serving.grid_rate
        self._grid_period = 1.0 / rate if rate > 0 else 0.0
        self._rl = RateLimitedLog(log)
        self._lock = threading.Lock()  # guards counts and the latest-known state below
        self.counts = Counts()
        self.latest = Latest()
        self._resend: set[str] = set()
        self._resent: dict[str, float] = {}  # when each topic was last resent
        self._grid: Grid | None = None  # the last grid sent (for a new subscriber)
        self._grid_frame = ""
        self._mount: Mount | None = None
        self._mounts: dict[str, Mount] = {}  # several scanners: each one's, by name
        self._tf = TransformTable()  # the scanner frames' transforms, by scanner
        self.slots = ScannerSlots()  # which named scanners have a channel
        self._stop = threading.Event()
        self._worker: threading.Thread | None = None
        self._handles: list[Any] = []
        self._listener = Subscriptions(self._want_resend)
        self.context = foxglove.Context()
        self._sdk: PrivateServer | None = None
        self.front: Front | None = None
        self.url = ""
        self._grids = GridChannel(GRID_TOPIC, context=self.context)
        # The unnamed scanner's channel at once; a named one's when its first scan comes.
        self._scans = {"": LaserScanChannel(SCAN_TOPIC, context=self.context)}
        self._tfs = FrameTransformsChannel(TF_TOPIC, context=self.context)
        self._banner = (0, 0.0)  # (rejected total shown, when)
        self.costmap = CostmapFeed(self.context, self._reject)

    # --- Zenoh callbacks (Zenoh's threads) -------------------------------------------------

    def _reject(self, kind: str, detail: str) -> None:
        with self._lock:
            Counts.add(self.counts.rejected, kind)
        self._rl.log(kind, logging.WARNING, "ignored (%s): %s", kind, detail[:200])
        self.latest.ready.set()  # the worker updates the app's banner

    def _take_grid(self, grid: Grid, kind: str = "grid") -> bool:
        """A grid, or (``kind`` costmap) the mapper's costmap; refused when too large."""
        if grid.width * grid.height > self._max_cells:
            self._reject(
                f"{kind}:too_large",
                f"{grid.width} x {grid.height} cells (at most {self._max_cells} are served)",
            )
            return False
        with self._lock:
            Counts.add(self.counts.received, kind)
        self.latest.put(kind, grid)
        return True

    def _on_scan(self, sample: zenoh.Sample) -> None:
        """A scan of the unnamed scanner (``<prefix>/scan``) or a named one (``/scan/NAME``),
        which takes a slot with its first valid scan (:mod:`localmap.scanner_slots`)."""
        key = str(sample.key_expr)
        try:
            name = self.keys.scanner_of(key)
        except ValueError as e:
            self._reject("scan:bad_name", str(e))
            return
        full = f"{key}: at most {MAX_SCANNERS} named scanners besides the mapper's"
        if not self.slots.may_take(name):
            self._reject("scan:too_many_scanners", full)
            return
        if (scan := self._decoded("scan", decode_scan, sample)) is not None:
            if not self.slots.take(name):
                self._reject("scan:too_many_scanners", full)
                return
            with self._lock:
                Counts.add(self.counts.received, "scan")
            self.latest.put(f"scan:{name}" if name else "scan", (name, scan))

    def _on_status(self, sample: zenoh.Sample) -> None:
        if not self._admitted("status", sample, ledger=False):
            return
        try:
            _, status = receive_status(str(sample.key_expr), sample.payload.to_bytes())
        except MessageError as e:
            self._reject(f"status:{e.kind}", e.detail)
            return
        except StatusError as e:
            self._reject("status:role", str(e))
            return
        if isinstance(status, MapperStatus):
            self.slots.configure(status.mounts)
            with self._lock:
                self._mount = status.mount
                self._mounts = dict(status.mounts)

    def _take_first_grid(self, grid: Grid) -> bool:
        return self._take_grid(grid)

    # --- the SDK's thread ------------------------------------------------------------------

    def _want_resend(self, topic: str) -> None:
        with self._lock:
            self._resend.add(topic)
        self.latest.ready.set()

    # --- the worker ------------------------------------------------------------------------

    def _error(self, where: str, exc: BaseException) -> None:
        kind = f"{where}:{type(exc).__name__}"
        with self._lock:
            first = kind not in self.counts.errors
            Counts.add(self.counts.errors, kind)
        self._rl.log(kind, logging.ERROR, "%s failed, carrying on: %r", where, exc)
        if first:
            log.debug("the first %s", kind, exc_info=exc)

    def _send_grid(self, grid: Grid) -> None:
        with self._lock:
            self._grid, self._grid_frame = grid, grid.frame_id
        if not self._grids.has_sinks():
            with self._lock:
                Counts.add(self.counts.unwatched, "grid")
            return
        try:
            msg = to_foxglove_grid(grid)
        except (OverflowError, ValueError) as e:  # a stamp Foxglove cannot hold
            self._reject("grid:unconvertible", f"grid {grid.seq}: {e}")
            return
        self._grids.log(msg)
        with self._lock:
            Counts.add(self.counts.sent, "grid")

    def forget_scanner(self, name: str) -> None:  # its slot has gone: its frames go
        with self._lock:
            self._tf.forget(name)

    def _send_transforms(self, known: list[tuple[str, Transform]]) -> None:
        """One FrameTransforms holding the transforms of these scanner frames, each at the
        stamp of its scanner's last scan."""
        if not known:
            return
        if not self._tfs.has_sinks():
            with self._lock:
                Counts.add(self.counts.unwatched, "tf")
            return
        try:
            transforms = [frame_transform(p, c, m, stamp) for c, (p, m, stamp) in known]
        except (OverflowError, ValueError) as e:
            self._reject("tf:unconvertible", f"stamp of {[c for c, _ in known]}: {e}")
            return
        self._tfs.log(FrameTransforms(transforms=transforms))
        with self._lock:
            Counts.add(self.counts.sent, "tf")

    def _channel(self, name: str) -> LaserScanChannel | None:
        """The scan channel of scanner ``name``, advertised on its first scan; None once it
        lost its slot."""
        channel = self._scans.get(name)
        if channel is None and self.slots.holds(name):
            channel = self._scans[name] = LaserScanChannel(scan_topic(name), context=self.context)
            log.info("scanner %s: channel %s", name, scan_topic(name))
        return channel

    def _close_idle_channels(self) -> None:
        """Withdraw the channels of the scanners that lost their slot (no scan for IDLE_S)."""
        for name in self.slots.expired():
            self.forget_scanner(name)  # its frames go with it
            if (channel := self._scans.pop(name, None)) is not None:
                channel.close()
                log.info("scanner %s: no scan for %g s, channel %s closed", name,
                         self.slots.idle_s, scan_topic(name))  # fmt: skip

    def _send_scan(self, item: tuple[str, Scan]) -> None:
        name, scan = item
        # The scanner frame in the grid frame, once a grid and the mapper's mount of this
        # scanner are known (its entry in ``mounts``, else the single ``mount``) and the two
        # frames differ (the default, both "laser", needs no transform).
        child = scan.frame_id
        if len(child) > FRAME_ID_MAX:
            self._reject("scan:frame_id", f"a frame_id of {len(child)} characters")
            return
        with self._lock:
            parent = self._grid_frame
            mount = self._mounts.get(name, self._mount) if name else self._mount
            ok = parent and mount is not None and parent != child
            t = (parent, mount, scan.stamp_ns) if ok and mount is not None else None
            self._tf.keep(name, child, t)
        self._send_transforms([(child, t)] if t is not None else [])
        channel = self._channel(name)
        if channel is None:
            return
        if not channel.has_sinks():
            with self._lock:
                Counts.add(self.counts.unwatched, "scan")
            return
        try:
            msg = to_laser_scan(scan)
        except (OverflowError, ValueError) as e:
            self._reject("scan:unconvertible", f"scan {scan.seq}: {e}")
            return
        channel.log(msg)
        with self._lock:
            Counts.add(self.counts.sent, "scan")

    def _resend_latest(self, now: float) -> float:
        """Resend what new subscribers asked for, each topic at most every RESEND_EVERY;
        the time left until the next one is due (or WAKE_S)."""
        with self._lock:
            last = self._resent
            due = {t for t in self._resend if now - last.get(t, -RESEND_EVERY) >= RESEND_EVERY}
            self._resend -= due
            left = [RESEND_EVERY - (now - self._resent[t]) for t in self._resend]
            grid, known = self._grid, self._tf.known()
        for t in due:
            self._resent[t] = now
        if GRID_TOPIC in due and grid is not None:
            self._send_grid(grid)
        if TF_TOPIC in due:
            self._send_transforms(known)  # every scanner frame known, in one message
        if COSTMAP_TOPIC in due:
            self.costmap.resend()
        return min([WAKE_S, *left])

    @property
    def server(self) -> WebSocketServer | None:
        """The SDK's server (behind the front), while serving."""
        return self._sdk.server if self._sdk is not None else None

    def _update_banner(self, now: float) -> None:
        with self._lock:
            rejected = dict(self.counts.rejected)
        self._banner = update_banner(self.server, rejected, self._banner, now)

    def summary(self) -> str:
        with self._lock:
            c = self.counts
            sent, rejected = dict(c.sent), sum(c.rejected.values())
        replaced = sum(self.latest.replaced.values())
        front = dict(self.front.counts) if self.front is not None else {}
        refused = sum(n for k, n in front.items() if k.startswith("refused:"))
        let_go = sum(front.get(k, 0) for k in LET_GO)
        gaps = sum(s.gaps for s in self.streams().values())  # the loss ledger (common.ledger)
        return (
            f"clients {self._listener.clients()} | grids {sent.get('grid', 0)} | "
            f"scans {sent.get('scan', 0)} | transforms {sent.get('tf', 0)} | "
            f"replaced {replaced} | rejected {rejected} | never came {gaps} | "
            f"connections refused {refused} | let go {let_go}"
        )

    def _send(self, kind: str, send: Callable[[Any], None], item: Any) -> None:
        try:
            send(item)
        except Exception as e:  # one message's failure; the next one goes out
            self._error(kind, e)

    def _work(self) -> None:
        last_summary = time.monotonic()
        gates = {  # the grid and the costmap, at most one each per --grid-rate period; the
            # costmap with at most its share of this thread's time (localmap/foxglove/gate.py)
            kind: Gate(
                send,
                self._grid_period,
                functools.partial(self.latest.count_replaced, kind),
                share=share,
            )
            for kind, send, share in (
                ("grid", self._send_grid, 1.0),
                ("costmap", self.costmap.send, COSTMAP_SHARE),
            )
        }
        resend_in = WAKE_S
        while not self._stop.is_set():
            wait = min(resend_in, *(g.due_in(time.monotonic()) for g in gates.values()))
            self.latest.ready.wait(max(0.0, wait))
            items = self.latest.take()
            now = time.monotonic()
            for kind, gate in gates.items():
                if kind in items:
                    gate.put(items[kind])
                self._send(kind, gate.tick, now)
            for kind, item in items.items():
                if kind == "scan" or kind.startswith("scan:"):
                    self._send("scan", self._send_scan, item)
            try:
                resend_in = self._resend_latest(now)
                self._close_idle_channels()
                self._update_banner(now)
                if now - last_summary >= SUMMARY_EVERY:
                    last_summary = now
                    log.info("foxglove: %s", self.summary())
            except Exception as e:
                self._error("worker", e)

    # --- life ------------------------------------------------------------------------------

    def open(self) -> str:
        """Start the server and the subscriptions; the ``ws://`` address clients connect to.
        Raises :class:`CannotServe` when the address cannot be bound."""
        cfg = self.serving
        assert isinstance(cfg, FoxgloveServing)
        policy = HostPolicy(self.bind, cfg.allow_hosts, cfg.allow_origins)
        try:
            self.front = Front(self.bind, self.port, policy, cfg.limits)
        except OSError as e:
            raise CannotServe(e.strerror or str(e)) from None
        try:
            self._sdk = PrivateServer(
                name=f"localmap ({self.keys.prefix})",
                context=self.context,
                listener=self._listener,
                backlog=self._backlog,
            )
        except CannotServe:
            self.front.stop()
            raise
        self.front.upstream = self._sdk.address
        self.front.restart_upstream = self._sdk.restart
        self.front.start()
        self.port = self.front.port
        host = f"[{self.bind}]" if ":" in self.bind else self.bind
        self.url = f"ws://{host}:{self.port}"
        try:
            self._worker = threading.Thread(target=self._work, name="foxglove", daemon=True)
            self._worker.start()
            s = self._session
            self._handles = [
                s.declare_subscriber(self.keys.grid, self._guard("grid", self._on_grid)),
                s.declare_subscriber(self.keys.costmap, self._guard("costmap", self._on_costmap)),
                s.declare_subscriber(self.keys.scan, self._guard("scan", self._on_scan)),
                s.declare_subscriber(self.keys.scan_all, self._guard("scan", self._on_scan)),
                s.declare_subscriber(
                    self.keys.status("mapper"), self._guard("status", self._on_status)
                ),
            ]
            self._fetch_latest()
        except BaseException:
            self.close()
            raise
        return self.url

    def _guard(
        self, where: str, fn: Callable[[zenoh.Sample], None]
    ) -> Callable[[zenoh.Sample], None]:
        def guarded(sample: zenoh.Sample) -> None:
            try:
                fn(sample)
            except Exception as e:  # a callback never raises into Zenoh
                self._error(where, e)

        return guarded

    def close(self) -> None:
        """Stop within about two seconds whatever the clients do: the front drops every
        connection first, so the SDK's server has no client left to wait for."""
        if self.front is not None:
            self.front.stop()
            self.front = None
        undeclare_all(*self._handles)
        self._handles = []
        self._stop.set()
        self.latest.ready.set()
        if self._worker is not None:
            self._worker.join(0.3)  # it wakes at once (ready is set)
            self._worker = None
        if self._sdk is not None:
            sdk, self._sdk = self._sdk, None
            sdk.stop(SDK_STOP_WAIT)

    def run(self, stop: threading.Event) -> None:
        """Serve until ``stop`` is set."""
        self.open()
        try:
            topics = ", ".join((GRID_TOPIC, COSTMAP_TOPIC, SCAN_TOPIC, TF_TOPIC))
            log.info("foxglove ready: %s (topics %s)", self.url, topics)
            app = f"{APP_URL}?ds=foxglove-websocket&ds.url={quote(self.url, safe='')}"
            log.info("in the Foxglove app: Open connection → %s, or open %s", self.url, app)
            stop.wait()
        finally:
            self.close()
            log.info("foxglove: stopped; %s", self.summary())
