"""Use the live map from your own code: decoded scans and grids, and the latest grid on demand.

::

    from localmap.client import Client

    with Client() as c:  # the tools' default rendezvous: a peer of the router at tcp/127.0.0.1:7447
        grid = c.latest_grid()  # the mapper's answer to a get on localmap/grid
        for scan in c.scans(timeout=5):  # blocks; TimeoutError if 5 s pass with no scan
            print(scan.seq, scan.ranges.size)

A robot's base can publish its odometry for the mapper (``c.publish_odometry(Odometry(...))``,
on ``<prefix>/odom``), and anyone can read it back (``c.odometry()``) or read the mapper's age
layer (``c.grid_ages()``, with ``--memory``).

Several scanners (``scanner --name front``): ``c.scans("front")`` is one named scanner's
(``<prefix>/scan/front``), ``c.all_scans()`` every scanner's, each as ``(name, scan)`` with
``""`` for the unnamed scanner (``<prefix>/scan`` and ``<prefix>/scan/*``). Anyone on the network
can invent names, so ``all_scans`` follows the scanners the mapper fuses (its status' mounts)
and at most :data:`~common.keys.MAX_SCANNERS` others, each from its first valid scan until
``IDLE_S`` (10 s) pass without one (:mod:`localmap.scanner_slots`): a scan of a name past that is
counted as malformed, kind ``too_many_scanners``, and invented names with payloads that do not
decode take no place, so they cannot crowd out a real scanner.

A :class:`Client` opens one Zenoh session with the same options as every localmap tool (a
:class:`~common.zenoh_setup.ZenohOptions`, or the same fields as keywords: ``mode``,
``connect``, ``listen``, ``config``, ``multicast_scouting``, ``cfg``, ``shared_memory``;
``ZENOH_CONFIG`` is read as by the tools). Each :meth:`Client.scans` / :meth:`Client.grids`
call declares one subscriber whose samples are decoded on Zenoh's thread and kept in a
**bounded FIFO that drops the oldest**: a slow consumer sees the ``depth`` newest messages in
order (``depth=1`` is latest-wins) and :attr:`Subscription.dropped` counts what it missed. A
payload that does not decode is never raised into the iterator: it is counted by kind in
:attr:`Subscription.malformed` (kinds are :class:`~common.messages.MessageError`'s).

Nothing is lost uncounted: :meth:`Subscription.streams` (and :meth:`Client.streams`, over every
open subscription) is the loss ledger of what came in (:mod:`common.ledger`), per stream (the
key less the prefix: ``scan``, ``scan/front``, ``grid``): messages received, seq numbers that
never came (``gaps``), publisher restarts, and what arrived but was not handed to you, by
cause (``malformed``, ``dropped``: pushed out of the FIFO by newer ones).

Timeouts raise the builtin :class:`TimeoutError` with one line naming the key and where the
session went; a client that reaches no router is a :class:`ConnectionError`. Closing a
subscription or the client ends every iterator over it (a blocked one wakes up and stops).
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Generic, TypeVar

import zenoh

from common.door import (
    MAX_GRID_AGE_BYTES,
    MAX_GRID_BYTES,
    MAX_ODOM_BYTES,
    MAX_SCAN_BYTES,
    TOO_LARGE,
)
from common.grid_age import GridAge, decode_grid_age
from common.keys import DEFAULT_PREFIX, Keys
from common.ledger import SeqLedger, StreamLedger
from common.messages import (
    MAX_STATUS_BYTES,
    Grid,
    MessageError,
    Scan,
    decode_grid,
    decode_scan,
    peek_seq,
)
from common.odometry import Odometry, decode_odometry, encode_odometry
from common.pubsub import undeclare_all
from common.status import StatusError
from common.zenoh_setup import ZenohConfigError, ZenohOptions, open_session
from localmap.scanner_slots import ScannerSlots

__all__ = [
    "DEFAULT_DEPTH",
    "Client",
    "Grid",
    "GridAge",
    "NamedScans",
    "Odometry",
    "Scan",
    "Subscription",
]  # Grid, GridAge, Odometry, Scan: for hints

DEFAULT_DEPTH = 8  # messages a subscription keeps for a slow consumer: 0.8 s at 10 Hz
DEFAULT_GET_TIMEOUT = 3.0  # s latest_grid waits, as `localmap snapshot`

T = TypeVar("T")


class Subscription(Generic[T]):
    """Decoded messages from one key, in arrival order, the oldest dropped past ``depth``.

    Iterate over it (blocking, each wait bounded by ``timeout`` if given), or call
    :meth:`next`. :meth:`offer` is what the Zenoh callback calls with each payload; it is
    public so that a test or a recording can feed a subscription without Zenoh.
    """

    def __init__(
        self,
        key: str,
        decode: Callable[[bytes], T],
        *,
        depth: int = DEFAULT_DEPTH,
        timeout: float | None = None,
        hint: str = "",
        stream_of: Callable[[str], str] = str,
        max_bytes: int = MAX_SCAN_BYTES,
    ) -> None:
        if depth < 1:
            msg = f"depth {depth}: keep at least 1 message"
            raise ValueError(msg)
        self.key = key
        self.max_bytes = max_bytes  # a larger payload is refused unread (common.door)
        self.timeout = timeout
        self.hint = hint  # appended to the timeout message, e.g. "is the mapper running?"
        self.received = 0  # payloads offered, good or bad
        self.dropped = 0  # good messages pushed out by newer ones before being read
        self.malformed: collections.Counter[str] = collections.Counter()
        self._decode = decode
        self._stream_of = stream_of  # a key's name in the ledger
        self._ledger = SeqLedger()
        # (stream, message): a message pushed out is counted under its own stream
        self._items: collections.deque[tuple[str, T]] = collections.deque(maxlen=depth)
        self._cond = threading.Condition()
        self._closed = False
        self._subscribers: list[zenoh.Subscriber[Any]] = []  # set by Client
        self._on_close: Callable[[Subscription[T]], None] | None = None  # set by Client

    @property
    def closed(self) -> bool:
        return self._closed

    def offer(self, payload: bytes, key: str = "") -> None:
        """Decode one payload (that came on ``key``) and queue it; a malformed one is counted
        and dropped."""
        stream = self._stream_of(key or self.key)
        try:
            item = self._decode_sample(key, payload)
        except MessageError as e:
            with self._cond:
                self.received += 1
                self.malformed[e.kind] += 1
                self._ledger.received(stream, peek_seq(payload))
                self._ledger.lost(stream, "malformed")
            return
        with self._cond:
            self.received += 1
            self._ledger.received(stream, self._seq_of(item))
            if self._closed:
                return
            if len(self._items) == self._items.maxlen:
                self.dropped += 1
                self._ledger.lost(self._items[0][0], "dropped")
            self._items.append((stream, item))
            self._cond.notify_all()

    def too_large(self, size: int, key: str = "") -> None:
        """A payload of ``size`` bytes, over :attr:`max_bytes`, that came on ``key``: counted
        as malformed (kind ``too_large``) without being copied nor read."""
        with self._cond:
            self.received += 1
            self.malformed["too_large"] += 1
            stream = self._stream_of(key or self.key)
            self._ledger.received(stream, None)
            self._ledger.lost(stream, "malformed")

    def _decode_sample(self, key: str, payload: bytes) -> T:
        return self._decode(payload)

    def _seq_of(self, item: T) -> int:
        return int(getattr(item, "seq", -1))

    def streams(self) -> dict[str, StreamLedger]:
        """The loss ledger of this subscription, by stream (see the module docstring)."""
        with self._cond:
            return self._ledger.snapshot()

    def next(self, timeout: float | None = None) -> T:
        """The oldest queued message, waiting up to ``timeout`` s (``None``: the subscription's
        timeout, and if that is ``None`` too, for ever).

        Raises :class:`TimeoutError` when nothing arrived in time and :class:`StopIteration`
        once the subscription is closed and empty.
        """
        wait = self.timeout if timeout is None else timeout
        deadline = None if wait is None else time.monotonic() + wait
        with self._cond:
            while not self._items:
                if self._closed:
                    raise StopIteration
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    msg = f"nothing on {self.key} within {wait:g} s"
                    msg += f": {self.hint}" if self.hint else ""
                    raise TimeoutError(msg)
                self._cond.wait(left)
            return self._items.popleft()[1]

    def __iter__(self) -> Iterator[T]:
        while True:
            try:
                yield self.next()
            except StopIteration:
                return

    def close(self) -> None:
        """Undeclare the subscriber and end every iterator (queued messages are discarded)."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._items.clear()
            self._cond.notify_all()
        subs, self._subscribers = self._subscribers, []
        undeclare_all(*subs)  # never raises: the session may be closed already
        if self._on_close is not None:
            self._on_close(self)

    def __enter__(self) -> Subscription[T]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class NamedScans(Subscription[tuple[str, Scan]]):
    """Every scanner's scans, each as ``(name, scan)``: ``""`` for the unnamed scanner's
    (``<prefix>/scan``), the scanner's name for a named one's (``<prefix>/scan/NAME``). A scan
    on a key that names no scanner (a chunk that is not a name) is counted as malformed,
    kind ``bad_name``; one of a name that holds no slot and finds none free (see the module
    docstring), kind ``too_many_scanners``. :meth:`offer_status` takes the mapper's status
    (its mounts always have a slot)."""

    def __init__(self, keys: Keys, *, slots: ScannerSlots | None = None, **kw: Any) -> None:
        super().__init__(f"{keys.scan} and {keys.scan_all}", self._unused, **kw)
        self._keys = keys
        self.slots = slots if slots is not None else ScannerSlots()

    def offer_status(self, payload: bytes, key: str) -> None:
        """The mapper's status (on ``<prefix>/status/mapper``); a bad one is counted as
        malformed (kind ``status``) and changes nothing."""
        try:
            self.slots.configure_from_status(key, payload)
        except (MessageError, StatusError):
            with self._cond:
                self.malformed["status"] += 1

    def _seq_of(self, item: tuple[str, Scan]) -> int:
        return item[1].seq

    @staticmethod
    def _unused(payload: bytes) -> tuple[str, Scan]:
        raise NotImplementedError  # decoded by _decode_sample, which knows the key

    def _decode_sample(self, key: str, payload: bytes) -> tuple[str, Scan]:
        try:
            name = self._keys.scanner_of(key)
        except ValueError as e:
            raise MessageError("bad_name", str(e)) from None
        full = f"{key}: at most {self.slots.limit} named scanners besides the mapper's"
        if not self.slots.may_take(name):
            raise MessageError("too_many_scanners", full)
        scan = decode_scan(payload)
        if not self.slots.take(name):
            raise MessageError("too_many_scanners", full)
        return name, scan


class Client:
    """A consumer of one localmap stack: its scans, its grids and the latest grid.

    ``options`` or the keyword fields choose the Zenoh session (not both); with neither, the
    session is the tools' default. Building a client opens nothing: :meth:`open` (or ``with``)
    does, and :meth:`close` ends every subscription and the session.
    """

    def __init__(
        self,
        options: ZenohOptions | None = None,
        *,
        prefix: str = DEFAULT_PREFIX,
        mode: str | None = None,
        connect: Sequence[str] = (),
        listen: Sequence[str] = (),
        config: str | None = None,
        multicast_scouting: bool | None = None,
        cfg: Sequence[str] = (),
        shared_memory: bool | None = None,
    ) -> None:
        fields = ZenohOptions(
            mode=mode,
            connect=tuple(connect),
            listen=tuple(listen),
            config=config,
            multicast_scouting=multicast_scouting,
            cfg=tuple(cfg),
            shared_memory=shared_memory,
        )
        if options is not None and fields != ZenohOptions():
            msg = "give Zenoh options either as a ZenohOptions or as keywords, not both"
            raise ValueError(msg)
        self.options = options if options is not None else fields
        self.options.check()  # a ZenohConfigError (a ValueError) names the bad flag now
        self.keys = Keys(prefix)
        self._session: zenoh.Session | None = None
        self._subs: list[Subscription[Any]] = []
        self._past_malformed: collections.Counter[str] = collections.Counter()  # closed, gets
        self._lock = threading.Lock()
        self._odom_pub: zenoh.Publisher | None = None  # declared on the first publish

    # --- session ---------------------------------------------------------------------------

    @property
    def where(self) -> str:
        """Where the session goes, for messages: e.g. ``peer of tcp/127.0.0.1:7447``."""
        return self.options.describe()

    def open(self) -> Client:
        """Open the Zenoh session (once); a session that cannot open is a ConnectionError."""
        if self._session is None:
            try:
                self._session = open_session(self.options)
            except ZenohConfigError as e:
                raise ConnectionError(str(e)) from None
        return self

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            msg = "the client is not open: use `with Client() as c:` or Client().open()"
            raise RuntimeError(msg)
        return self._session

    def close(self) -> None:
        """End every subscription, then close the session. Closing twice is fine."""
        with self._lock:
            subs = list(self._subs)
        for sub in subs:
            sub.close()
        pub, self._odom_pub = self._odom_pub, None
        undeclare_all(pub)
        session, self._session = self._session, None
        if session is not None:
            session.close()

    def __enter__(self) -> Client:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- streams ---------------------------------------------------------------------------

    def scans(
        self, name: str | None = None, *, depth: int = DEFAULT_DEPTH, timeout: float | None = None
    ) -> Subscription[Scan]:
        """One scanner's decoded :class:`~common.messages.Scan` messages: with no ``name`` (or
        ``""``) the unnamed scanner's, on ``<prefix>/scan``; with a name, that named scanner's
        (``scanner --name NAME``), on ``<prefix>/scan/NAME``. For every scanner at once, tagged
        with their names, use :meth:`all_scans`; a name that is not one (``"*"`` included) is a
        ValueError."""
        if name == "*":
            msg = "scans('*'): use all_scans() for every scanner's scans, each with its name"
            raise ValueError(msg)
        key = self.keys.scan_of(name or "")
        which = f"the scanner {name!r}" if name else "the scanner"
        hint = f"is {which} running? ({self.where})"
        return self._subscribe(
            [key], Subscription(key, decode_scan, depth=depth, timeout=timeout, hint=hint)
        )  # (at most MAX_SCAN_BYTES a payload, the default)

    def all_scans(self, *, depth: int = DEFAULT_DEPTH, timeout: float | None = None) -> NamedScans:
        """Every scanner's scans, the unnamed one's and each named one's, in arrival order, as
        ``(name, scan)``: ``name`` is ``""`` for the unnamed scanner (``<prefix>/scan``) and the
        scanner's name for a named one (``<prefix>/scan/NAME``). One queue for all of them:
        ``depth`` counts scans of every scanner together. Which names are followed: the
        module docstring (the mapper's status is followed too, for its scanners)."""
        hint = f"is a scanner running? ({self.where})"
        sub = NamedScans(self.keys, depth=depth, timeout=timeout, hint=hint)
        self._subscribe([self.keys.scan, self.keys.scan_all], sub)

        def on_status(s: zenoh.Sample) -> None:
            if len(s.payload) > MAX_STATUS_BYTES:  # never copied (decode_status refuses it)
                sub.offer_status(b"", str(s.key_expr))
            else:
                sub.offer_status(s.payload.to_bytes(), str(s.key_expr))

        status = self.session.declare_subscriber(self.keys.status("mapper"), on_status)
        sub._subscribers.append(status)
        return sub

    def grids(
        self, *, depth: int = DEFAULT_DEPTH, timeout: float | None = None
    ) -> Subscription[Grid]:
        """Subscribe to ``<prefix>/grid``: decoded :class:`~common.messages.Grid` messages,
        the all-unknown ``stale`` grid included."""
        hint, most = "is the mapper running?", MAX_GRID_BYTES
        return self._stream(self.keys.grid, decode_grid, hint, depth, timeout, max_bytes=most)

    def odometry(
        self, *, depth: int = DEFAULT_DEPTH, timeout: float | None = None
    ) -> Subscription[Odometry]:
        """Subscribe to ``<prefix>/odom``: decoded :class:`~common.odometry.Odometry`."""
        hint = "is the robot's base publishing odometry?"
        most = MAX_ODOM_BYTES
        return self._stream(self.keys.odom, decode_odometry, hint, depth, timeout, max_bytes=most)

    def grid_ages(
        self, *, depth: int = DEFAULT_DEPTH, timeout: float | None = None
    ) -> Subscription[GridAge]:
        """Subscribe to ``<prefix>/grid/age``, the mapper's age layer (with ``--memory``):
        which cells of each grid are remembered, and how old they are."""
        hint = "is the mapper running with --memory?"
        key, most = self.keys.grid_age, MAX_GRID_AGE_BYTES
        return self._stream(key, decode_grid_age, hint, depth, timeout, max_bytes=most)

    def publish_odometry(self, odom: Odometry) -> None:
        """Publish one odometry sample on ``<prefix>/odom`` (the mapper's odometry input)."""
        if self._odom_pub is None:
            self._odom_pub = self.session.declare_publisher(
                self.keys.odom, encoding=zenoh.Encoding(Odometry.ENCODING)
            )
        self._odom_pub.put(encode_odometry(odom))

    def _stream(
        self,
        key: str,
        decode: Callable[[bytes], T],
        hint: str,
        depth: int,
        timeout: float | None,
        *,
        max_bytes: int,
    ) -> Subscription[T]:
        """One key's decoded messages, each at most ``max_bytes``; ``hint`` (with where the
        session goes) ends a timeout's message."""
        hint = f"{hint} ({self.where})"
        sub = Subscription(
            key, decode, depth=depth, timeout=timeout, hint=hint, max_bytes=max_bytes
        )
        return self._subscribe([key], sub)

    def _subscribe(self, keys: Sequence[str], sub: Subscription[T]) -> Subscription[T]:
        """Feed ``sub`` from a subscriber on each of ``keys``."""
        session = self.session
        sub._on_close = self._forget
        sub._stream_of = self.keys.stream_of
        with self._lock:
            self._subs.append(sub)

        def on_sample(sample: zenoh.Sample) -> None:
            if (size := len(sample.payload)) > sub.max_bytes:
                sub.too_large(size, str(sample.key_expr))
            else:
                sub.offer(sample.payload.to_bytes(), str(sample.key_expr))

        sub._subscribers = [session.declare_subscriber(k, on_sample) for k in keys]
        return sub

    def _forget(self, sub: Subscription[Any]) -> None:
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)
                self._past_malformed.update(sub.malformed)

    def latest_grid(self, timeout: float = DEFAULT_GET_TIMEOUT) -> Grid:
        """The mapper's latest grid (its queryable's answer to a ``get`` on ``<prefix>/grid``),
        or failing that the next grid published within ``timeout`` s; else TimeoutError."""
        deadline = time.monotonic() + timeout
        with self.grids(depth=1) as published:  # declared first: a grid sent meanwhile counts
            for reply in self.session.get(self.keys.grid, timeout=timeout):
                if reply.ok is None:
                    continue
                if len(reply.ok.payload) > MAX_GRID_BYTES:  # (a replier's; never copied)
                    with self._lock:
                        self._past_malformed[TOO_LARGE] += 1
                    continue
                try:
                    return decode_grid(reply.ok.payload.to_bytes())
                except MessageError as e:
                    with self._lock:
                        self._past_malformed[e.kind] += 1
            try:
                return published.next(max(0.0, deadline - time.monotonic()))
            except TimeoutError:
                pass
        msg = f"no grid on {self.keys.grid} within {timeout:g} s: is the mapper running? "
        msg += f"({self.where})"
        raise TimeoutError(msg)

    def streams(self) -> dict[str, StreamLedger]:
        """The loss ledger over every open subscription, by stream: each subscription's counts
        added up (two subscriptions on one key count its messages twice, as each got them)."""
        with self._lock:
            subs = list(self._subs)
        total: dict[str, StreamLedger] = {}
        for sub in subs:
            for name, s in sub.streams().items():
                total.setdefault(name, StreamLedger()).add(s)
        return total

    @property
    def malformed(self) -> collections.Counter[str]:
        """Malformed payloads by kind, over every subscription and every get so far."""
        with self._lock:
            total = collections.Counter(self._past_malformed)
            for sub in self._subs:
                total.update(sub.malformed)
        return total
