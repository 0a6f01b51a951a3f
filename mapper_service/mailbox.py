"""The mapper's mailbox: one per scanner, so that whatever arrives on one scanner's key can
neither push out another's scans nor make the map go stale.

Zenoh's callback threads :meth:`Mailbox.put` payloads; the mapping thread :meth:`Mailbox.take`
s them, oldest arrival first across the scanners, so each scanner's newest scans are mapped in
turn. Each scanner keeps at most ``slots`` payloads: when its slots are taken its oldest goes
(counted as dropped), so when scans come faster than they are mapped the newest ones win and
no queue grows. Two slots, not one: a payload that arrives right after a scan does not displace
it before the mapper has woken.

A scanner that sends faster than a device can (above ``max_rate`` scans a second: 2-D scanners
send 10 to 50, so the default ceiling is over twice the fastest) is throttled at the door:
beyond a short burst, its payloads are counted (``throttled``) and not kept, before any
decoding, so a flood costs the mapper a counter per payload, and the other scanners none of
their slots. A payload larger than any Scan v1 (:data:`common.door.MAX_SCAN_BYTES`) is refused
(``too_large``) before it is copied out of Zenoh's buffer (:meth:`Mailbox.refused`).

The mailbox keeps the scans' loss ledger (:mod:`common.ledger`, a stream per scanner: ``scan``,
``scan/NAME``): every arrival, by its seq when it is kept (read without decoding the rest),
unread when throttled; ``replaced`` and ``throttled`` by cause, and whatever the mapper reports
of a scan it took and did not map (:meth:`Mailbox.lost`).
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from common.keys import Keys
from common.ledger import SeqLedger, StreamLedger
from common.messages import peek_seq

__all__ = ["BURST", "MAX_SCAN_RATE", "Mailbox", "Taken"]

MAX_SCAN_RATE = 120.0  # scans a second one scanner may send (--max-scan-rate)
BURST = 10  # scans beyond the rate let through at once (a late batch after a stall)


@dataclass(frozen=True, slots=True)
class Taken:
    """One scan payload, when it arrived (``perf_counter_ns``) and its scanner ("" for the one
    unnamed scanner)."""

    payload: bytes
    arrived_ns: int
    source: str


class _Box:
    """One scanner's payloads, token bucket and liveliness."""

    __slots__ = ("alive", "allowance", "at_ns", "payloads")

    def __init__(self, slots: int, burst: float, now_ns: int) -> None:
        self.payloads: collections.deque[Taken] = collections.deque(maxlen=slots)
        self.allowance = burst
        self.at_ns = now_ns
        self.alive: bool | None = None  # None until its token is seen


class Mailbox:
    """Per scanner ``names``: its newest ``slots`` payloads, throttled at ``max_rate`` (0: no
    ceiling); also the scanners whose liveliness token went away. Thread-safe."""

    def __init__(
        self,
        names: Iterable[str],
        *,
        slots: int = 2,
        max_rate: float = MAX_SCAN_RATE,
        burst: int = BURST,
        clock: Callable[[], int] = time.perf_counter_ns,
    ) -> None:
        self.cond = threading.Condition()
        self._clock = clock
        self._rate = max_rate
        self._burst = float(burst)
        now = clock()
        self._boxes = {n: _Box(slots, self._burst, now) for n in names}
        keys = Keys()  # a stream's name is its key less the prefix, whatever the prefix
        self._streams = {n: keys.stream_of(keys.scan_of(n)) for n in self._boxes}
        self._ledger = SeqLedger()
        self.received = 0
        self.dropped = 0
        self.throttled = 0
        self.too_large = 0
        self._gone: set[str] = set()

    def put(self, source: str, payload: bytes) -> bool:
        """Keep ``payload`` of scanner ``source`` (its oldest goes if its slots are full);
        False if it was throttled (counted, not kept)."""
        with self.cond:
            box = self._boxes[source]
            stream = self._streams[source]
            now = self._clock()
            self.received += 1
            if self._rate > 0:
                box.allowance = min(
                    self._burst, box.allowance + (now - box.at_ns) * self._rate / 1e9
                )
                box.at_ns = now
                if box.allowance < 1.0:
                    self.throttled += 1
                    self._ledger.received(stream, None)  # unread: a flood costs no decoding
                    self._ledger.lost(stream, "throttled")
                    return False
                box.allowance -= 1.0
            self._ledger.received(stream, peek_seq(payload))
            if len(box.payloads) == box.payloads.maxlen:
                self.dropped += 1  # the oldest goes
                self._ledger.lost(stream, "replaced")
            box.payloads.append(Taken(payload, now, source))
            self.cond.notify()
            return True

    def refused(self, source: str) -> None:
        """A payload of ``source`` too large to be a scan: counted in the ledger, unread."""
        with self.cond:
            self.received += 1
            self.too_large += 1
            stream = self._streams[source]
            self._ledger.received(stream, None)
            self._ledger.lost(stream, "too_large")

    def lost(self, source: str, cause: str) -> None:
        """A scan of ``source`` taken and not mapped, for ``cause`` (the mapper's refusals)."""
        with self.cond:
            self._ledger.lost(self._streams[source], cause)

    def streams(self) -> dict[str, StreamLedger]:
        """The scans' loss ledger, by stream."""
        with self.cond:
            return self._ledger.snapshot()

    def token(self, source: str, present: bool) -> None:
        """Scanner ``source``'s liveliness token appeared (True) or went away (False)."""
        with self.cond:
            self._boxes[source].alive = present
            if not present:
                self._gone.add(source)
                self.cond.notify()

    def alive(self, source: str) -> bool | None:
        """Whether ``source``'s token is there (None: never seen)."""
        with self.cond:
            return self._boxes[source].alive

    def tokens(self) -> list[bool | None]:
        with self.cond:
            return [b.alive for b in self._boxes.values()]

    def take(self, wait: float) -> tuple[Taken | None, set[str]]:
        """The oldest payload waiting (None if none came within ``wait`` s), and the scanners
        whose token went away since the last call. A payload of a scanner whose token is gone
        is still handed out: the caller decides (it may have been sent before the token went).
        """
        with self.cond:
            if not self._gone and not any(b.payloads for b in self._boxes.values()):
                self.cond.wait(max(wait, 0.0))
            heads = [b.payloads for b in self._boxes.values() if b.payloads]
            taken = min(heads, key=lambda q: q[0].arrived_ns).popleft() if heads else None
            gone, self._gone = self._gone, set()
            return taken, gone
