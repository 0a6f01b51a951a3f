"""The emulator's I/O: a pseudo-terminal whose far end behaves like the scanner's ttyACM, or
a TCP listener like a UST's or UTM-EW's Ethernet port (:mod:`.links`).

The device side is sans-I/O (:mod:`.device`); this module only moves bytes. One background
thread per "plug" polls the link and a wake-up pipe, feeds what the client wrote into the
device and writes back what the device says, waking for the device's next deadline.

``unplug()`` closes the link: a pty's client gets EOF/EIO like a yanked USB cable, a TCP
client sees its connection closed and new ones refused. ``replug()`` opens a fresh pty (a new
/dev/pts/N; the symlink moves to it) or listens on the same port again, with a freshly
powered-on device. ``silence()`` leaves a TCP connection half-open.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import math
import os
import select
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import Protocol

from scanner_service.emulator.config import DeviceConfig
from scanner_service.emulator.device import ScipDevice
from scanner_service.emulator.faults import Counters, Faults, Stats
from scanner_service.emulator.links import Link, PtyLink, TcpLink
from scanner_service.emulator.replay import ReplayDevice

log = logging.getLogger(__name__)


class Device(Protocol):
    """What the pty server drives: :class:`ScipDevice` and :class:`ReplayDevice`."""

    def receive(self, data: bytes, now: float) -> bytes:
        """Feed host bytes that arrived at ``now``; return the device bytes due by then."""
        ...

    def poll(self, now: float) -> bytes:
        """Device bytes due by ``now`` with no new input (stream scans, delayed replies)."""
        ...

    def next_deadline(self) -> float | None:
        """When :meth:`poll` next has something to say; None when only input can wake it."""
        ...


DeviceFactory = Callable[[float], Device]
"""Builds a freshly powered-on device; called with the power-on time (``time.monotonic()``)."""

Tap = Callable[[bytes, int], None]

MAX_BACKLOG = 256 * 1024  # bytes held for a client that does not read; newer output is lost


class _Plug:
    """One link (a pty pair or a TCP listener), one device and the thread that serves them."""

    def __init__(self, device: Device, link: Link, tap: Tap | None = None) -> None:
        self._tap = tap
        self.link = link
        try:
            wake_r, wake_w = os.pipe()
        except BaseException:
            link.close()
            raise
        os.set_blocking(wake_r, False)
        os.set_blocking(wake_w, False)
        self.path = link.path
        self._wake_r, self._wake_w = wake_r, wake_w
        self.device = device
        self._calls: collections.deque[Callable[[], None]] = collections.deque()
        self._stopping = False
        self._thread = threading.Thread(
            target=self._run, name=f"scip-emulator {self.path}", daemon=True
        )
        self._thread.start()

    def close(self) -> None:
        """Stop the thread, then close every fd of this plug."""
        self._stopping = True
        self.wake()
        self._thread.join()
        self.link.close()
        os.close(self._wake_r)
        os.close(self._wake_w)

    def wake(self) -> None:
        with contextlib.suppress(BlockingIOError):
            os.write(self._wake_w, b"x")

    def call(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` on the I/O thread, which owns the link, before its next poll."""
        self._calls.append(fn)
        self.wake()

    def _run(self) -> None:
        out = bytearray()
        try:
            while not self._stopping:
                while self._calls:
                    self._calls.popleft()()
                poller = select.poll()
                poller.register(self._wake_r, select.POLLIN)
                data_fd = self.link.data_fd
                for fd in self.link.fds():
                    poller.register(
                        fd, select.POLLIN | (select.POLLOUT if out and fd == data_fd else 0)
                    )
                deadline = self.device.next_deadline()
                timeout = None
                if deadline is not None:
                    timeout = max(0, math.ceil((deadline - time.monotonic()) * 1000))
                for fd, ev in poller.poll(timeout):
                    if fd == self._wake_r:
                        with contextlib.suppress(BlockingIOError):
                            os.read(self._wake_r, 64)
                    elif ev & (select.POLLIN | select.POLLHUP):
                        data = self.link.ready(fd)
                        if data:
                            log.debug("%s <- %r", self.path, data)
                            out += self.device.receive(data, time.monotonic())
                    elif ev & (select.POLLERR | select.POLLNVAL):
                        log.error("%s: link failed (poll events %#x)", self.path, ev)
                        return
                out += self.device.poll(time.monotonic())
                if out:
                    self._write(out)
                if len(out) > MAX_BACKLOG:
                    log.warning("%s: client is not reading; dropping %d bytes", self.path, len(out))
                    out.clear()
                    stats = getattr(self.device, "stats", None)
                    if stats is not None:
                        with stats.update() as c:
                            c.overflows += 1
        except Exception:
            log.exception("%s: emulator loop failed", self.path)

    def _write(self, out: bytearray) -> None:
        n = self.link.write(out)
        if not n:
            return
        log.debug("%s -> %d bytes", self.path, n)
        if self._tap is not None:
            self._tap(bytes(out[:n]), time.time_ns())
        del out[:n]


class Emulator:
    """A Hokuyo (``config.model``) on a pty, or on TCP with ``listen=(host, port)`` (port 0: a
    free one, kept across replugs). Cheap to construct; :meth:`start` opens the link.

    ``config`` shapes the device (model, period, clock start, initial state, world...); ``link``
    is a symlink kept pointing at the current pty, replaced atomically like udev's /dev/hokuyo.
    ``faults`` arms faults from any thread; :attr:`stats` counts what was sent, across
    replugs. ``factory`` replaces the device altogether (see :meth:`replay`). ``tap`` is
    called on the I/O thread with every chunk written to the host and the UNIX ns time the
    write completed: what the end-to-end benchmark times latency from.
    """

    def __init__(
        self,
        config: DeviceConfig | None = None,
        *,
        link: str | os.PathLike[str] | None = None,
        faults: Faults | None = None,
        factory: DeviceFactory | None = None,
        tap: Tap | None = None,
        listen: tuple[str, int] | None = None,
    ) -> None:
        if listen is not None and link is not None:
            raise ValueError("a symlink names a pty: it cannot be combined with a TCP listener")
        self.config = config or DeviceConfig()
        self.listen = listen
        self.link = Path(link) if link is not None else None
        self.faults = faults if faults is not None else Faults()
        self._stats = Stats()
        self._factory = factory or self._scip_device
        self._tap = tap
        self._lock = threading.RLock()
        self._plug: _Plug | None = None
        self._started = False

    @classmethod
    def replay(
        cls,
        sensor_to_host: str | Path,
        host_to_sensor: str | Path | None = None,
        *,
        link: str | os.PathLike[str] | None = None,
    ) -> Emulator:
        """An emulator serving a recorded transcript verbatim (a new copy on each replug)."""
        replies = Path(sensor_to_host).read_bytes()
        commands = Path(host_to_sensor).read_bytes() if host_to_sensor is not None else None
        ReplayDevice(replies, commands)  # fail now, not in the I/O thread
        return cls(link=link, factory=lambda now: ReplayDevice(replies, commands))

    def _scip_device(self, now: float) -> Device:
        return ScipDevice(self.config, now=now, faults=self.faults, stats=self._stats)

    # --- lifecycle ---

    def start(self) -> Emulator:
        with self._lock:
            if self._started:
                raise RuntimeError("emulator already started")
            self._plug_in()
            self._started = True
        return self

    def stop(self) -> None:
        """Close the pty and remove the symlink. Safe to call twice."""
        with self._lock:
            self._pull_out()
            self._started = False

    def unplug(self) -> None:
        """Yank the cable: both pty ends close (the client sees EOF/EIO), the symlink goes."""
        with self._lock:
            self._require_started()
            self._pull_out()

    def replug(self) -> None:
        """Plug in again: a new pty (the symlink moved to it) or the same TCP port listening
        again, and a device fresh from power-on: a reboot."""
        with self._lock:
            self._require_started()
            self._pull_out()
            self._plug_in()

    def silence(self) -> None:
        """TCP: the current connection goes half-open, silent both ways with no FIN or RST;
        the device carries on and serves the next connection."""
        with self._lock:
            self._require_started()
            plug = self._plug
            if plug is None or not isinstance(plug.link, TcpLink):
                raise RuntimeError("silence() needs a plugged-in TCP emulator")
            plug.call(plug.link.silence)

    def __enter__(self) -> Emulator:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    # --- what tests look at ---

    @property
    def path(self) -> str:
        """The slave tty path (``/dev/pts/N``) of the current plug."""
        plug = self._plug
        if plug is None:
            raise RuntimeError("emulator is not plugged in")
        return plug.path

    @property
    def plugged(self) -> bool:
        return self._plug is not None

    @property
    def device(self) -> Device | None:
        """The current device (owned by the I/O thread: read its state, do not drive it)."""
        plug = self._plug
        return plug.device if plug is not None else None

    @property
    def stats(self) -> Counters:
        return self._stats.snapshot()

    def wait_for(self, predicate: Callable[[Counters], bool], timeout: float = 5.0) -> bool:
        """Block until ``predicate(stats)`` holds; False on timeout."""
        return self._stats.wait(predicate, timeout)

    # --- internals ---

    def _require_started(self) -> None:
        if not self._started:
            raise RuntimeError("emulator is not started")

    def _plug_in(self) -> None:
        where: Link
        if self.listen is not None:
            tcp = TcpLink(*self.listen)
            self.listen = (tcp.host, tcp.port)  # a replug listens on the same port again
            where = tcp
        else:
            where = PtyLink()
        plug = _Plug(self._factory(time.monotonic()), where, self._tap)
        try:
            if self.link is not None:
                self._point_link(plug.path)
        except BaseException:
            plug.close()
            raise
        self._plug = plug
        log.info("emulator plugged in at %s%s", plug.path, f" ({self.link})" if self.link else "")

    def _pull_out(self) -> None:
        plug, self._plug = self._plug, None
        if plug is None:
            return
        plug.close()
        if self.link is not None:
            with contextlib.suppress(OSError):
                if os.readlink(self.link) == plug.path:
                    os.unlink(self.link)
        log.info("emulator unplugged from %s", plug.path)

    def _point_link(self, target: str) -> None:
        assert self.link is not None
        tmp = self.link.with_name(f".{self.link.name}.{os.getpid()}.tmp")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        os.symlink(target, tmp)
        try:
            os.replace(tmp, self.link)
        except BaseException:
            tmp.unlink()
            raise
