"""The front: what clients reach on the public port, relaying to the SDK's server on a
private loopback port, because the SDK has no hook to refuse a connection.

Per connection it reads the handshake's request head (within ``handshake_timeout``), refuses
what the web viewer refuses (:class:`localmap.viewer.hosts.HostPolicy`: an unknown ``Host``,
a cross-origin ``Origin`` not allowed), then relays frames byte for byte both ways. On the
way out each client has an :class:`~localmap.foxglove.frames.Outbox` bounded in bytes (the
oldest Message Data goes first); on the way in, (un)subscriptions are let through at a rate
(a token bucket): a client that churns is slowed down, not the server.

At most ``max_clients`` connections (handshaking or not) are held. At the cap, a new one lets
go of the client that has subscribed to nothing for longest (at least ``idle_grace`` seconds:
it connected, or dropped its last subscription, that long ago), so idle clients cannot lock
everyone out; with no such client, the new one is answered 503 and closed. When the process
runs out of descriptors, one kept in reserve lets the listener take each waiting connection
and close it, logs once and recovers as descriptors come back.

Its own thread runs an asyncio loop; :meth:`Front.stop` ends every connection at once
(aborting, never waiting for a client that does not read).
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import os
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from common.ratelimit import RateLimitedLog
from localmap.foxglove.frames import (
    CLOSE,
    HEAD_MAX,
    FrameError,
    FrameHeader,
    Outbox,
    Unit,
    data_channel,
    frame_length,
    header_size,
    parse_head,
    subscription_change,
)
from localmap.foxglove.limits import MIB, FrontLimits
from localmap.foxglove.sdk_server import CannotServe
from localmap.viewer.hosts import HostPolicy

__all__ = ["Front", "FrontLimits"]

log = logging.getLogger("localmap.foxglove")

CLIENT_FRAME_MAX = 64 * 1024  # a client sends small JSON ops
SERVER_FRAME_MAX = 64 * 1024 * 1024  # a grid at the cell cap is 21 MB
WRITE_HIGH = 64 * 1024  # the socket transport's own buffer, before the outbox waits
FD_RETRY_S = 0.05  # between accepts while out of descriptors
SPARES = 4  # descriptors held in reserve to refuse connections with when none are left
OUT_OF_FDS = (errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM)
STOP_WAIT = 0.8  # s the stop waits for the loop to drop every connection
UP_LIMIT = MIB  # bytes read ahead from the SDK's server


@dataclass
class _Bucket:
    """A token bucket: how long to wait before ``n`` more (un)subscriptions."""

    rate: float
    tokens: float
    at: float = field(default_factory=time.monotonic)

    def wait(self, n: int, burst: int) -> float:
        now = time.monotonic()
        self.tokens = min(float(burst), self.tokens + (now - self.at) * self.rate)
        self.at = now
        self.tokens -= n
        return 0.0 if self.tokens >= 0 else -self.tokens / self.rate


def _response(status: int, reason: str, text: str) -> bytes:
    body = text.encode()
    return (
        f"HTTP/1.1 {status} {reason}\r\nContent-Type: text/plain; charset=utf-8\r\n"
        f"Content-Length: {len(body)}\r\nConnection: close\r\n\r\n"
    ).encode() + body


BUSY = _response(503, "Service Unavailable", "too many clients\n")
# A client's close frame (masked, zero key), status 1001 "going away": what the SDK's server
# is told when its client goes, so it ends the connection quietly.
GOING_AWAY = bytes([0x88, 0x82, 0, 0, 0, 0]) + (1001).to_bytes(2, "big")


async def _read_frame(
    reader: asyncio.StreamReader, max_payload: int
) -> tuple[FrameHeader, bytes, bytes]:
    """A frame's header, its head bytes and its payload (as sent: masked or not)."""
    first = await reader.readexactly(2)
    head = first + await reader.readexactly(header_size(first) - 2)
    h = frame_length(head, max_payload)
    assert h is not None  # the whole header is there
    return h, head, await reader.readexactly(h.size)


@dataclass(eq=False, slots=True)
class _Relayed:
    """A client past its handshake: the subscriptions it holds, since when it has held none
    (monotonic s; None while it holds one), and whether it has asked to close."""

    peer: str
    task: asyncio.Task[None]
    idle_since: float | None
    subscribed: set[int] = field(default_factory=set)
    closing: bool = False  # it sent its close frame

    def change(self, added: list[int], removed: list[int], now: float) -> None:
        self.subscribed.update(added)
        self.subscribed.difference_update(removed)
        if self.subscribed:
            self.idle_since = None
        elif self.idle_since is None:
            self.idle_since = now


class Front:
    """The public listener on ``bind:port``, relaying to the SDK's server at ``upstream``
    (address, port: set before :meth:`start`)."""

    def __init__(
        self,
        bind: str,
        port: int,
        policy: HostPolicy,
        limits: FrontLimits | None = None,
    ) -> None:
        self.limits = limits or FrontLimits()
        self.policy = policy
        self.upstream = ("127.0.0.1", 0)
        # Called (in a worker thread) when the SDK's server refuses: a new one's address.
        self.restart_upstream: Callable[[tuple[str, int]], tuple[str, int]] | None = None
        self.counts: dict[str, int] = {}
        self._rl = RateLimitedLog(log)
        family = socket.AF_INET6 if ":" in bind else socket.AF_INET
        self._sock = socket.create_server((bind, port), family=family, backlog=128)
        self._sock.setblocking(False)
        self.port: int = self._sock.getsockname()[1]
        self._spares: list[int] = []  # descriptors held in reserve, to refuse with
        self._reserve()
        self._short = False  # out of descriptors, said so
        self._conns: set[asyncio.Task[None]] = set()
        self._relayed: dict[asyncio.Task[None], _Relayed] = {}  # past their handshake
        self._transports: set[asyncio.WriteTransport] = set()  # to abort at once on stop
        self._outboxes: set[Outbox] = set()
        self._dropped_gone = 0  # dropped for clients that have since left
        self._loop = asyncio.new_event_loop()
        self._main: asyncio.Task[None] | None = None
        self._thread = threading.Thread(target=self._run, name="foxglove-front", daemon=True)
        self._started = threading.Event()

    def _count(self, kind: str) -> None:
        self.counts[kind] = self.counts.get(kind, 0) + 1

    def clients(self) -> int:
        return len(self._conns)

    def queued(self) -> tuple[int, int]:
        """Bytes waiting for clients, in all, and messages dropped for slow ones so far (those
        that have left included)."""
        boxes = list(self._outboxes)
        return sum(b.size for b in boxes), self._dropped_gone + sum(b.dropped for b in boxes)

    def start(self) -> None:
        self._thread.start()
        self._started.wait()

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        self._main = self._loop.create_task(self._accept())
        self._loop.call_soon(self._started.set)
        with contextlib.suppress(asyncio.CancelledError):
            self._loop.run_until_complete(self._main)
        self._loop.close()

    def stop(self) -> None:
        """End every connection and the listener, whatever the clients do."""
        if self._thread.is_alive() and self._main is not None:
            self._loop.call_soon_threadsafe(self._shutdown, self._main)
            self._thread.join(STOP_WAIT)
        self._sock.close()
        while self._spares:
            os.close(self._spares.pop())

    def _shutdown(self, main: asyncio.Task[None]) -> None:
        """Abort every socket in one go (a busy loop would take long to reach each task's
        cancellation), then end the tasks."""
        for t in list(self._transports):
            t.abort()
        main.cancel()

    # --- the listener ---------------------------------------------------------------------

    async def _accept(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            while True:
                try:
                    conn, peer = await loop.sock_accept(self._sock)
                except OSError as e:
                    if e.errno not in OUT_OF_FDS:
                        raise
                    self._out_of_fds(e)
                    await asyncio.sleep(FD_RETRY_S)
                    continue
                if self._short and self._reserve():
                    self._short = False
                    self._rl.log("fds:ok", logging.INFO, "descriptors available again")
                if len(self._conns) >= self.limits.max_clients and not self._let_go_idle():
                    self._refuse(conn, "cap", f"{len(self._conns)} connections (--max-clients)")
                    continue
                task = loop.create_task(self._serve(conn, f"{peer[0]}:{peer[1]}"))
                self._conns.add(task)
                task.add_done_callback(self._conns.discard)
        finally:
            for t in list(self._conns):
                t.cancel()
            await asyncio.gather(*self._conns, return_exceptions=True)

    def _let_go_idle(self) -> bool:
        """At the cap: end the client idle the longest (no subscription for ``idle_grace``
        seconds at least), making room for a new one; False if none is."""
        now = time.monotonic()
        idle = [
            c
            for c in self._relayed.values()
            if c.idle_since is not None and now - c.idle_since >= self.limits.idle_grace
        ]
        if not idle:
            return False
        victim = min(idle, key=lambda c: c.idle_since or now)
        del self._relayed[victim.task]
        self._conns.discard(victim.task)  # its place is the new client's at once
        victim.task.cancel()
        self._count("let_go:idle")
        self._rl.log(
            "let_go:idle",
            logging.INFO,
            "client %s let go for a new one: subscribed to nothing for %.0f s (at --max-clients)",
            victim.peer,
            now - (victim.idle_since or now),
        )
        return True

    def _refuse(self, conn: socket.socket, kind: str, why: str) -> None:
        self._count(f"refused:{kind}")
        self._rl.log(f"refused:{kind}", logging.WARNING, "connection refused: %s", why)
        with contextlib.suppress(OSError):
            conn.send(BUSY)
        conn.close()

    def _reserve(self) -> bool:
        """Hold SPARES descriptors in reserve (as many as can be had); True if all are."""
        with contextlib.suppress(OSError):
            while len(self._spares) < SPARES:
                self._spares.append(os.open(os.devnull, os.O_RDONLY))
        return len(self._spares) == SPARES

    def _out_of_fds(self, e: OSError) -> None:
        """Take each waiting connection with a reserved descriptor and close it, so clients
        are refused rather than left hanging in the kernel's queue (another thread may take
        the descriptor freed for it: hence several)."""
        if not self._short:
            self._short = True
            self._rl.log(
                "fds", logging.ERROR, "out of file descriptors (%s): refusing connections", e
            )
        self._reserve()
        for _ in range(64):
            if not self._spares:
                break
            os.close(self._spares.pop())
            try:
                conn, _ = self._sock.accept()
            except OSError:
                break
            finally:
                self._reserve()
            self._count("refused:fds")
            conn.close()

    # --- one connection -------------------------------------------------------------------

    async def _serve(self, conn: socket.socket, peer: str) -> None:
        writer: asyncio.StreamWriter | None = None
        up_w: asyncio.StreamWriter | None = None
        try:
            reader, writer = await asyncio.open_connection(sock=conn, limit=HEAD_MAX)
            self._transports.add(writer.transport)
            try:
                async with asyncio.timeout(self.limits.handshake_timeout):
                    up = await self._handshake(reader, writer, peer)
            except TimeoutError:
                self._count("handshake_timeout")
                self._rl.log(
                    "timeout",
                    logging.WARNING,
                    "client %s: no handshake within %g s, closed",
                    peer,
                    self.limits.handshake_timeout,
                )
                return
            if up is None:
                return
            up_w = up[1]
            self._transports.add(up_w.transport)
            task = asyncio.current_task()
            assert task is not None
            client = self._relayed[task] = _Relayed(peer, task, time.monotonic())
            try:
                await self._relay(reader, writer, *up, client)
            finally:
                self._relayed.pop(task, None)
        except ConnectionResetError:  # a client's own doing: said once in a while, at info
            self._count("reset")
            self._rl.log("reset", logging.INFO, "client %s reset its connection", peer)
        except (OSError, EOFError, asyncio.IncompleteReadError, asyncio.LimitOverrunError):
            pass  # the client or the SDK went away
        except FrameError as e:
            self._count("bad_frame")
            self._rl.log("frame", logging.WARNING, "client %s: %s, closed", peer, e)
        finally:
            if writer is not None:
                writer.transport.abort()  # never waits for a client that does not read
                self._transports.discard(writer.transport)
            else:
                conn.close()
            if up_w is not None and not up_w.transport.is_closing():
                up_w.write(GOING_AWAY)
                up_w.close()
            if up_w is not None:
                self._transports.discard(up_w.transport)

    async def _handshake(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, peer: str
    ) -> tuple[asyncio.StreamReader, asyncio.StreamWriter] | None:
        """The client's request checked and passed on; the SDK's answer passed back. The
        SDK's reader and writer, or None when refused (answered and closed)."""
        raw = await reader.readuntil(b"\r\n\r\n")
        head = parse_head(raw)
        refused = self.policy.refusal(head.get_all("host"), head.get_all("origin"))
        if refused is not None:
            status, text = refused
            self._count(f"refused:{status.value}")
            origin = head.get_all("origin")
            self._rl.log(
                f"refused:{status.value}",
                logging.WARNING,
                "client %s refused (%d %s): Host %s, Origin %s (allow an origin with "
                "--allow-origin, a host name with --allow-host)",
                peer,
                status.value,
                text.strip(),
                head.get_all("host"),
                origin[0] if origin else "none",
            )
            writer.write(_response(status.value, status.phrase, text))
            await writer.drain()
            return None
        try:
            up_r, up_w = await self._upstream()
        except (OSError, CannotServe) as e:
            self._count("upstream")
            self._rl.log("upstream", logging.ERROR, "the SDK's server is unreachable: %s", e)
            writer.write(_response(502, "Bad Gateway", "server unavailable\n"))
            await writer.drain()
            return None
        up_w.write(raw)
        answer = await up_r.readuntil(b"\r\n\r\n")
        writer.write(answer)
        if not answer.startswith(b"HTTP/1.1 101"):  # the SDK's refusal, with its body
            writer.write(await up_r.read(HEAD_MAX))
            await writer.drain()
            up_w.transport.abort()
            return None
        return up_r, up_w

    async def _upstream(self) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
        """A connection to the SDK's server; one that refuses is replaced once."""
        at = self.upstream
        try:
            return await asyncio.open_connection(*at, limit=UP_LIMIT)
        except ConnectionRefusedError:
            if self.restart_upstream is None:
                raise
        loop = asyncio.get_running_loop()
        self.upstream = await loop.run_in_executor(None, self.restart_upstream, at)
        return await asyncio.open_connection(*self.upstream, limit=UP_LIMIT)

    async def _relay(
        self,
        reader: asyncio.StreamReader,
        writer: asyncio.StreamWriter,
        up_r: asyncio.StreamReader,
        up_w: asyncio.StreamWriter,
        client: _Relayed,
    ) -> None:
        peer = client.peer
        writer.transport.set_write_buffer_limits(high=WRITE_HIGH)
        outbox = Outbox(self.limits.send_buffer)
        self._outboxes.add(outbox)
        ready = asyncio.Event()
        tasks = [
            asyncio.create_task(self._inbound(reader, up_w, client)),
            asyncio.create_task(self._outbound(up_r, outbox, ready, client)),
            asyncio.create_task(self._write(writer, outbox, ready, peer)),
        ]
        try:
            done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            for t in done:
                if (e := t.exception()) is not None:
                    raise e
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            self._outboxes.discard(outbox)
            self._dropped_gone += outbox.dropped

    async def _inbound(
        self, reader: asyncio.StreamReader, up_w: asyncio.StreamWriter, client: _Relayed
    ) -> None:
        """The client's frames to the SDK, (un)subscriptions at most at the bucket's rate; the
        subscriptions it holds are kept track of (an idle client may be let go)."""
        lim, peer = self.limits, client.peer
        bucket = _Bucket(lim.sub_rate, float(lim.sub_burst))
        while True:
            h, head, payload = await _read_frame(reader, CLIENT_FRAME_MAX)
            client.closing = client.closing or h.opcode == CLOSE
            added, removed = subscription_change(h, payload)
            client.change(added, removed, time.monotonic())
            n = len(added) + len(removed)
            if n and (wait := bucket.wait(n, lim.sub_burst)) > 0:
                self._count("churn")
                self._rl.log(
                    "churn",
                    logging.WARNING,
                    "client %s: more than %g (un)subscriptions a second, slowed down",
                    peer,
                    lim.sub_rate,
                )
                await asyncio.sleep(wait)
            up_w.writelines((head, payload))
            await up_w.drain()

    async def _outbound(
        self, up_r: asyncio.StreamReader, outbox: Outbox, ready: asyncio.Event, client: _Relayed
    ) -> None:
        """The SDK's frames into the client's outbox, read as fast as the SDK sends them. A
        close the client did not ask for is the SDK letting it go (its queue was full): it is
        passed on, with the status before it, and counted."""
        pending: list[bytes] = []  # a fragmented message's frames so far
        while True:
            h, head, payload = await _read_frame(up_r, SERVER_FRAME_MAX)
            size = len(head) + len(payload)
            if h.opcode >= CLOSE:  # a control frame, between fragments or not
                unit = Unit([head, payload], size, None)
                if h.opcode == CLOSE and not client.closing:
                    self._count("closed_by_sdk")
                    self._rl.log(
                        "closed_by_sdk",
                        logging.WARNING,
                        "client %s disconnected by the SDK's server: its message queue was full",
                        client.peer,
                    )
            elif not h.fin or pending:
                pending += (head, payload)
                if not h.fin:
                    continue
                unit, pending = Unit(pending, sum(map(len, pending)), None), []
            else:
                unit = Unit([head, payload], size, data_channel(h, payload[:5]))
            if not outbox.put(unit):
                self._too_slow(client.peer, "its control messages alone pass --send-buffer")
                return
            ready.set()

    def _too_slow(self, peer: str, why: str) -> None:
        self._count("too_slow")
        self._rl.log("slow", logging.WARNING, "client %s disconnected: %s", peer, why)

    async def _write(
        self, writer: asyncio.StreamWriter, outbox: Outbox, ready: asyncio.Event, peer: str
    ) -> None:
        stall = self.limits.send_stall
        while True:
            unit = outbox.get()
            if unit is None:
                ready.clear()
                await ready.wait()
                continue
            writer.writelines(unit.parts)
            while True:  # a client that takes nothing for send_stall seconds is let go
                before = writer.transport.get_write_buffer_size()
                try:
                    async with asyncio.timeout(stall):
                        await writer.drain()
                    break
                except TimeoutError:
                    if writer.transport.get_write_buffer_size() >= before:
                        self._too_slow(peer, f"it read nothing for {stall:g} s")
                        return
