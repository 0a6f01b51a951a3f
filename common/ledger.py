"""The loss ledger: what one end of a stream knows of it, so that nothing is lost uncounted.

Scans, grids, age layers and costmaps carry their publisher's ``seq`` (Scan v1, Grid v1, Grid
age v1: docs/wire-format.md), numbered from 0 by each publisher's run; odometry (Odometry v1)
has none, so its stream counts arrivals and causes, never gaps. A consumer feeds
each seq it receives to :class:`SeqLedger`, which counts, per stream (a key, or a source on it):

- ``received``: messages that arrived, used or not (a malformed one too, and one refused
  before its seq was read, as a rate ceiling does: it takes the next gap's place);
- ``gaps``: seq numbers that never came, however they were lost (in transit, or before the
  publisher could send them: a scan's seq counts scan periods, so a scan the scanner could not
  read is a gap too, and the scanner counts it on its side);
- ``restarts``: the seq went back, so the publisher started again (its new run's missing
  first numbers are gaps: every run starts at 0);
- ``repeats``: a seq that came again (a late joiner's cached copy of what it already had);
- ``lost``: messages that arrived and were not used, by cause (``malformed``, and whatever the
  consumer names: ``replaced`` in a mailbox, ``throttled`` past a rate ceiling, ``dropped``
  from a full queue, ...).

A producer fills the same record from its side: ``published`` (puts that went out) and
``lost`` by cause (``put_failed``: Zenoh refused the put). So a stream balances as
``published = received + gaps + lost in transit`` and every message a consumer got is either
used or in ``lost``. The ledger is sans-I/O (no clock, no lock: its owner holds one) and
bounded: past :data:`MAX_STREAMS` streams, more are counted in ``untracked`` only.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

# Streams one ledger keeps apart: a robot's scanners, the mapper's outputs and a few more. A
# network that invents names (a scanner per key) cannot grow a consumer past this.
MAX_STREAMS = 64
# Causes kept apart per stream; past it they are counted together under OTHER.
MAX_CAUSES = 16
OTHER = "other"


@dataclass(kw_only=True)
class StreamLedger:
    """One stream, as one end saw it (the Status v1 form of each stream's entry)."""

    published: int = 0
    received: int = 0
    gaps: int = 0
    restarts: int = 0
    repeats: int = 0
    last_seq: int = -1
    lost: dict[str, int] = field(default_factory=dict)

    @property
    def lost_total(self) -> int:
        return sum(self.lost.values())

    def copy(self) -> StreamLedger:
        return replace(self, lost=dict(self.lost))

    def add(self, other: StreamLedger) -> None:
        """Add another end's (or subscription's) counts of the same stream to these."""
        self.published += other.published
        self.received += other.received
        self.gaps += other.gaps
        self.restarts += other.restarts
        self.repeats += other.repeats
        self.last_seq = max(self.last_seq, other.last_seq)
        for cause, n in other.lost.items():
            self.lost[cause] = self.lost.get(cause, 0) + n

    def describe(self) -> str:
        """One line: the counts that are not zero, causes last (``received 120 gaps 2 ...``)."""
        parts = [
            f"{name} {n}"
            for name, n in (
                ("published", self.published),
                ("received", self.received),
                ("gaps", self.gaps),
                ("restarts", self.restarts),
                ("repeats", self.repeats),
            )
            if n
        ]
        parts += [f"{cause} {n}" for cause, n in sorted(self.lost.items()) if n]
        return " ".join(parts) or "nothing yet"


class SeqLedger:
    """Per-stream counts from the seq numbers an end sends or receives. Not thread-safe: the
    owner calls it under its own lock."""

    def __init__(self, max_streams: int = MAX_STREAMS) -> None:
        self._streams: dict[str, StreamLedger] = {}
        self._unread: dict[str, int] = {}  # per stream, arrivals since its last seq read
        self._max = max_streams
        self.untracked = 0  # events for streams past max_streams

    def _stream(self, stream: str) -> StreamLedger | None:
        entry = self._streams.get(stream)
        if entry is None:
            if len(self._streams) >= self._max:
                self.untracked += 1
                return None
            entry = self._streams[stream] = StreamLedger()
        return entry

    def received(self, stream: str, seq: int | None) -> int:
        """A message arrived, with ``seq`` (None: its seq was not read, as for a payload refused
        before decoding: it fills the next gap found instead of counting as one). The number
        of gaps it reveals."""
        entry = self._stream(stream)
        if entry is None:
            return 0
        entry.received += 1
        if seq is None:
            self._unread[stream] = self._unread.get(stream, 0) + 1
            return 0
        unread = self._unread.pop(stream, 0)
        gap = 0
        if entry.last_seq < 0:
            pass  # the first one: what came before is what this end joined after
        elif seq == entry.last_seq:
            entry.repeats += 1
            return 0
        elif seq < entry.last_seq:
            entry.restarts += 1
            gap = max(0, seq - unread)  # the new run's 0 .. seq-1 never came
        else:
            gap = max(0, seq - entry.last_seq - 1 - unread)
        entry.gaps += gap
        entry.last_seq = seq
        return gap

    def published(self, stream: str, seq: int | None = None) -> None:
        """A put went out (with ``seq``, if the stream numbers its messages)."""
        entry = self._stream(stream)
        if entry is not None:
            entry.published += 1
            if seq is not None:
                entry.last_seq = seq

    def lost(self, stream: str, cause: str, n: int = 1) -> None:
        """``n`` messages of ``stream`` not sent, or received and not used, for ``cause``."""
        entry = self._stream(stream)
        if entry is None or n <= 0:
            return
        if cause not in entry.lost and len(entry.lost) >= MAX_CAUSES:
            cause = OTHER
        entry.lost[cause] = entry.lost.get(cause, 0) + n

    def get(self, stream: str) -> StreamLedger:
        """A copy of one stream's counts (all zero if it was never seen)."""
        entry = self._streams.get(stream)
        return StreamLedger() if entry is None else entry.copy()

    def snapshot(self) -> dict[str, StreamLedger]:
        """A copy of every stream's counts, by stream name."""
        return {name: entry.copy() for name, entry in self._streams.items()}
