"""The viewer service: Zenoh in, one web page out (HTTP + WebSocket on one port).

Threads, and who owns what:

- Zenoh's callback threads decode grids, scans, status and liveliness, update the
  :class:`~localmap.viewer.state.ViewerModel` and encode the binary frames there, then hand
  them to the event loop (:meth:`Hub.publish_threadsafe`).
- The asyncio loop (the caller of :meth:`Viewer.serve`) runs the ``websockets`` server: plain
  GETs get the page's files (read once from the package, no CDN) and ``/map.png``; ``/ws``
  upgrades, and each page then gets the latest frame of each kind (latest-only slots).
- :class:`~common.health.Heartbeat` declares ``<prefix>/alive/viewer`` and publishes the
  viewer's own status.
"""

from __future__ import annotations

import asyncio
import contextlib
import http
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from typing import Any

import zenoh
from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from common.grid_age import decode_grid_age
from common.health import Heartbeat
from common.keys import MAX_SCANNERS, Keys
from common.messages import Grid, MessageError, decode_scan
from common.ratelimit import RateLimitedLog
from common.settings import Option
from common.status import StatusError, ViewerState, ViewerStatus, receive_status
from localmap.render import encode_png, grey_image
from localmap.tool import VIEWER_PORT, Serving, StackServer, bind_option, port_option
from localmap.viewer.faults import ViewerFaults
from localmap.viewer.frames import (
    encode_age_frame,
    encode_grid_frame,
    encode_scan_frame,
    info_text,
)
from localmap.viewer.hosts import HostPolicy, host_names
from localmap.viewer.hub import Hub
from localmap.viewer.state import ViewerModel

log = logging.getLogger("localmap.viewer")
ws_log = logging.getLogger("localmap.viewer.ws")  # the websockets library's own lines
ws_log.setLevel(logging.WARNING)

STATIC = {
    "/": ("index.html", "text/html; charset=utf-8"),
    "/index.html": ("index.html", "text/html; charset=utf-8"),
    "/viewer.js": ("viewer.js", "text/javascript; charset=utf-8"),
    "/viewer.css": ("viewer.css", "text/css; charset=utf-8"),
    "/favicon.svg": ("favicon.svg", "image/svg+xml"),
}
CSP = (
    "default-src 'self'; img-src 'self' data:; style-src 'self'; script-src 'self'; "
    "connect-src 'self'; frame-ancestors 'none'"
)
INFO_PERIOD = 0.5  # s between info frames (figures and banners)
FIRST_GRID_WAIT = 5.0  # s a GET /grid.bin waits for a first grid
# The most cells a grid may have for the viewer to show it (2048 x 2048: 82 m at 4 cm): what
# a page redraws ten times a second, and /map.png encodes, without making either crawl. A
# larger grid is rejected (``grid:too_large``) and the page keeps the last one it could show.
MAX_VIEW_CELLS = 2048 * 2048


def load_static() -> dict[str, tuple[bytes, str]]:
    """The page's files, read once from the package."""
    root = resources.files("localmap.viewer") / "static"
    return {path: ((root / name).read_bytes(), ctype) for path, (name, ctype) in STATIC.items()}


def _response(status: http.HTTPStatus, body: bytes, ctype: str) -> Response:
    headers = Headers(
        {
            "Content-Type": ctype,
            "Content-Length": str(len(body)),
            "Cache-Control": "no-store",
            "X-Content-Type-Options": "nosniff",
            "Content-Security-Policy": CSP,
            "Referrer-Policy": "no-referrer",
            "Connection": "close",
        }
    )
    return Response(status.value, status.phrase, headers, body)


def _text(status: http.HTTPStatus, text: str) -> Response:
    return _response(status, text.encode(), "text/plain; charset=utf-8")


@dataclass(frozen=True, kw_only=True)
class ViewerServing(Serving):
    """Where the viewer serves; each field is its setting's one declaration."""

    bind: str = bind_option("the page").field()
    port: int = port_option("http_port", VIEWER_PORT, "HTTP port").field()
    # Names the page may be opened by (--allow-host).
    allow_hosts: tuple[str, ...] = Option(
        "allow_host",
        host_names,
        "",
        "host names the page may be opened by, besides loopback names, the bound address and "
        "IP addresses (comma-separated, e.g. robot.local)",
        metavar="NAME",
    ).field()


PAGE = ViewerServing()  # 127.0.0.1, on the viewer's port


class Viewer(StackServer):
    def __init__(self, session: zenoh.Session, keys: Keys, serving: ViewerServing = PAGE) -> None:
        super().__init__(session, keys, serving, max_cells=MAX_VIEW_CELLS)
        self.state = ViewerModel()
        self._static = load_static()
        self._rl = RateLimitedLog(log)
        self.faults = ViewerFaults(log)
        self.hosts = HostPolicy(serving.bind, serving.allow_hosts)
        self._hub: Hub | None = None
        self._png_lock = threading.Lock()
        self._png: tuple[int, bytes] | None = None  # (grids_in when encoded, PNG)
        self.url = ""

    # --- Zenoh callbacks (Zenoh's threads) -------------------------------------------------

    def _publish(self, kind: str, frame: bytes | str) -> None:
        if self._hub is not None:
            self._hub.publish_threadsafe(kind, frame)

    def _take_grid(self, grid: Grid, kind: str = "grid") -> bool:
        """Show ``grid`` (kind ``costmap``: the mapper's costmap, which the page may draw over
        it), unless it is too large to show or to frame (rejected, counted)."""
        if grid.width * grid.height > MAX_VIEW_CELLS:
            cells = (
                f"{grid.width} x {grid.height} cells (the viewer shows at most {MAX_VIEW_CELLS})"
            )
            self.faults.reject(f"{kind}:too_large", cells)
            return False
        try:
            frame = encode_grid_frame(grid, costmap=kind == "costmap")
        except (ValueError, OverflowError) as e:  # struct.error is a ValueError
            self.faults.reject(f"{kind}:unframeable", f"{kind} {grid.seq}: {e}")
            return False
        if kind == "grid":
            self.state.on_grid(grid)
        self._publish(kind, frame)
        return True

    def _on_age(self, sample: zenoh.Sample) -> None:
        """The mapper's age layer: which cells of a grid are remembered (drawn tinted)."""
        age = self._decoded("age", decode_grid_age, sample)
        if age is not None and age.width * age.height <= MAX_VIEW_CELLS:
            self._publish("age", encode_age_frame(age))

    def _on_scan(self, sample: zenoh.Sample) -> None:
        """A scan of the unnamed scanner (``<prefix>/scan``) or of a named one
        (``<prefix>/scan/NAME``): drawn at that scanner's mount, in its own latest-only slot
        (kind ``scan`` or ``scan:NAME``), while it holds a slot (:mod:`localmap.scanner_slots`)."""
        key = str(sample.key_expr)
        try:
            name = self.keys.scanner_of(key)
        except ValueError as e:
            self.faults.reject("scan:bad_name", str(e))
            return
        full = f"{key}: the viewer draws at most {MAX_SCANNERS} scanners besides the mapper's"
        if not self.state.admit_scanner(name):
            self.faults.reject("scan:too_many_scanners", full)
            return
        if (scan := self._decoded("scan", decode_scan, sample)) is not None:
            if not self.state.on_scan(scan, name):
                self.faults.reject("scan:too_many_scanners", full)
                return
            frame = encode_scan_frame(scan, self.state.mount(name), name)
            self._publish(f"scan:{name}" if name else "scan", frame)

    def _on_status(self, sample: zenoh.Sample) -> None:
        if not self._admitted("status", sample, ledger=False):
            return
        try:
            self.state.on_status(receive_status(str(sample.key_expr), sample.payload.to_bytes())[0])
        except MessageError as e:
            self._rl.log("status:" + e.kind, logging.WARNING, "ignored a bad status: %s", e)
        except StatusError as e:
            self._rl.log("status:role", logging.WARNING, "ignored a bad status: %s", e)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        role = str(sample.key_expr).rsplit("/", 1)[-1]
        alive = sample.kind != zenoh.SampleKind.DELETE
        self.state.on_alive(role, alive)
        if not alive:
            log.warning("%s is gone (liveliness token removed)", role)

    def _take_first_grid(self, grid: Grid) -> bool:
        return self.state.grid is None and self._take_grid(grid)

    def _reject(self, kind: str, detail: str) -> None:
        self.faults.reject(kind, detail)

    # --- status --------------------------------------------------------------------------

    def snapshot(self) -> ViewerStatus:
        hub = self._hub
        clients = len(hub.clients) if hub else 0
        sent, skipped = hub.totals() if hub else (0, 0)
        rejected, errors = self.faults.totals()
        return ViewerStatus(
            state=ViewerState.SERVING if clients else ViewerState.IDLE,
            url=self.url,
            clients=clients,
            grids_in=self.state.grids_in,
            scans_in=self.state.scans_in,
            frames_sent=sent,
            frames_skipped=skipped,
            rejected=rejected,
            rejected_total=sum(rejected.values()),
            errors=sum(errors.values()),
            streams=self.streams(),
        )

    # --- HTTP ----------------------------------------------------------------------------

    def _map_png(self) -> bytes | None:
        """The latest grid as a PNG (encoded once per grid; run off the event loop)."""
        grid = self.state.grid
        if grid is None:
            return None
        n = self.state.grids_in
        with self._png_lock:
            if self._png is None or self._png[0] != n:
                self._png = (n, encode_png(grey_image(grid)))
            return self._png[1]

    async def _http(self, conn: ServerConnection, request: Request) -> Response | None:
        try:
            return await self._route(request)
        except Exception as e:  # one request's failure is counted; the server goes on
            self.faults.error("http", e)
            return _text(http.HTTPStatus.INTERNAL_SERVER_ERROR, "internal error\n")

    async def _route(self, request: Request) -> Response | None:
        hosts, origins = request.headers.get_all("Host"), request.headers.get_all("Origin")
        path = request.path.split("?", 1)[0]
        if (refused := self.hosts.refusal(hosts, origins, websocket=path == "/ws")) is not None:
            return _text(*refused)
        if path == "/ws":
            return None  # the WebSocket handshake goes ahead
        if path in self._static:
            body, ctype = self._static[path]
            return _response(http.HTTPStatus.OK, body, ctype)
        if path == "/grid.bin":
            # The page's first map comes by plain HTTP: it can draw before its WebSocket is
            # up, and a pending fetch holds a headless browser's virtual clock until it has.
            assert self._hub is not None
            frame = await self._hub.wait_latest("grid", FIRST_GRID_WAIT)
            if not isinstance(frame, bytes):
                return _text(http.HTTPStatus.SERVICE_UNAVAILABLE, "no map yet\n")
            return _response(http.HTTPStatus.OK, frame, "application/octet-stream")
        if path == "/map.png":
            png = await asyncio.get_running_loop().run_in_executor(None, self._map_png)
            if png is None:
                return _text(http.HTTPStatus.SERVICE_UNAVAILABLE, "no map yet\n")
            return _response(http.HTTPStatus.OK, png, "image/png")
        if path == "/info.json":
            info = self._info_json()
            return _response(http.HTTPStatus.OK, info.encode(), "application/json")
        return _text(http.HTTPStatus.NOT_FOUND, "not found\n")

    def _info_json(self) -> str:
        """The info frame; if the figures cannot be made, one that says so (the error counted),
        so the page and /info.json never go silent."""
        clients = len(self._hub.clients) if self._hub else 0
        try:
            return info_text(self.state.info(clients))
        except Exception as e:
            self.faults.error("info", e)
            banner = {"level": "error", "text": "the viewer cannot show its figures (see its log)"}
            return info_text(
                {
                    "type": "info",
                    "figures": {},
                    "services": {},
                    "grid": None,
                    "banners": [banner],
                    "clients": clients,
                }
            )

    async def _client(self, ws: ServerConnection) -> None:
        assert self._hub is not None
        hub = self._hub
        c = hub.join()
        c.put("info", self._info_json())
        log.info("page connected from %s (%d open)", ws.remote_address, len(hub.clients))
        # The page never sends data, so watch for its close while waiting for frames: a handler
        # must end with its connection, or the server's shutdown would wait for it.
        closed = asyncio.ensure_future(ws.wait_closed())
        take: asyncio.Future[list[bytes | str]] | None = None
        try:
            while True:
                take = asyncio.ensure_future(c.take())
                await asyncio.wait({take, closed}, return_when=asyncio.FIRST_COMPLETED)
                if not take.done():
                    break
                for frame in take.result():
                    await ws.send(frame)
                    c.sent += 1
        except ConnectionClosed:
            pass
        except Exception as e:  # this page's connection ends; the others carry on
            self.faults.error("ws", e)
        finally:
            for fut in (take, closed):
                if fut is not None and not fut.done():
                    fut.cancel()
            hub.leave(c)
            log.info("page disconnected (%d open)", len(hub.clients))

    async def _tick(self) -> None:
        assert self._hub is not None
        while True:
            await asyncio.sleep(INFO_PERIOD)
            try:
                for name in self.state.forget_idle_scanners():
                    self._hub.forget(f"scan:{name}")
                if self._hub.clients:
                    self._hub.publish("info", self._info_json())
            except Exception as e:
                self.faults.error("info", e)

    # --- main ----------------------------------------------------------------------------

    def _loop_error(self, loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        """What escaped a callback or task on the loop: counted and logged once per kind."""
        exc = context.get("exception")
        self.faults.error(
            "loop",
            exc
            if isinstance(exc, BaseException)
            else RuntimeError(str(context.get("message", "?"))),
        )

    async def serve(
        self, stop: asyncio.Event, on_ready: Callable[[str], None] | None = None
    ) -> None:
        """Serve until ``stop`` is set. Raises OSError if the port cannot be bound."""
        loop = asyncio.get_running_loop()
        loop.set_exception_handler(self._loop_error)
        self._hub = Hub(loop)
        s = self._session
        k = self.keys
        guard = self.faults.guard
        declared: list[Any] = [
            s.liveliness().declare_subscriber(
                k.alive_all, guard("alive", self._on_alive), history=True
            ),
            s.declare_subscriber(k.status_all, guard("status", self._on_status)),
            s.declare_subscriber(k.grid, guard("grid", self._on_grid)),
            s.declare_subscriber(k.costmap, guard("costmap", self._on_costmap)),
            s.declare_subscriber(k.grid_age, guard("age", self._on_age)),  # mapper --memory
            s.declare_subscriber(k.scan, guard("scan", self._on_scan)),
            s.declare_subscriber(k.scan_all, guard("scan", self._on_scan)),  # named scanners
        ]
        heartbeat = Heartbeat(s, k, self.snapshot, logger=log)
        try:
            async with serve(
                self._client,
                self.bind,
                self.port,
                process_request=self._http,
                max_size=2**16,  # pages send nothing but control frames
                # Browsers offer permessage-deflate: a 90 kB grid frame of the demo's room then
                # costs ~7 kB on the socket (docs/benchmarks.md, "Viewer: bytes to the browser").
                compression="deflate",
                close_timeout=2.0,
                logger=ws_log,
            ) as server:
                sock = next(iter(server.sockets))
                host, port = sock.getsockname()[:2]
                shown = f"[{host}]" if ":" in host else host
                self.url = f"http://{shown}:{port}/"
                heartbeat.open()
                fetch = loop.run_in_executor(None, self._fetch_latest)
                ticker = asyncio.create_task(self._tick())
                log.info("viewer ready: %s (prefix %s)", self.url, k.prefix)
                if on_ready is not None:
                    on_ready(self.url)
                try:
                    await stop.wait()
                finally:
                    ticker.cancel()
                    with contextlib.suppress(asyncio.CancelledError):
                        await ticker
                    server.close()
                    await server.wait_closed()
                    await fetch
        finally:
            heartbeat.close()
            for obj in declared:
                try:
                    obj.undeclare()
                except Exception:
                    log.debug("undeclare failed", exc_info=True)
            self._hub = None


def run(viewer: Viewer, stop: threading.Event) -> None:
    """Serve in a fresh event loop until ``stop`` (the shell sets it on SIGINT or SIGTERM)."""

    async def main() -> None:
        done = asyncio.Event()
        loop = asyncio.get_running_loop()

        def bridge() -> None:
            stop.wait()
            with contextlib.suppress(RuntimeError):  # the loop already ended on its own
                loop.call_soon_threadsafe(done.set)

        threading.Thread(target=bridge, name="viewer-stop", daemon=True).start()
        await viewer.serve(done)

    started = time.monotonic()
    asyncio.run(main())
    log.info("viewer stopped after %.0f s", time.monotonic() - started)
