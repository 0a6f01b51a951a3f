"""What the front (:mod:`localmap.foxglove.front`) needs to read of the traffic it relays:
an HTTP request head, WebSocket frames (RFC 6455 §5.2) and the few Foxglove ops that cost the
server work (subscribe, unsubscribe). No I/O here: bytes in, values out.

The front relays every frame byte for byte; it only reads them to decide what may be dropped
for a slow client (Foxglove Message Data, never the control frames) and how fast a client
may (un)subscribe.
"""

from __future__ import annotations

import json
from collections import deque
from dataclasses import dataclass

__all__ = [
    "CLOSE",
    "HEAD_MAX",
    "FrameError",
    "FrameHeader",
    "Head",
    "Outbox",
    "Unit",
    "data_channel",
    "frame_length",
    "header_size",
    "parse_head",
    "subscription_change",
    "subscription_ops",
]

HEAD_MAX = 16 * 1024  # bytes of a request head at most (browsers send under 2 kB)
TEXT, BINARY, CLOSE = 0x1, 0x2, 0x8
MESSAGE_DATA = 0x01  # the Foxglove binary opcode of a message on a subscription


class FrameError(ValueError):
    """Traffic that is no WebSocket (or an over-long frame): the connection is closed."""


@dataclass(frozen=True, slots=True)
class Head:
    """A request head: its first line and its headers (names lower case, in order)."""

    line: str
    headers: tuple[tuple[str, str], ...]

    def get_all(self, name: str) -> list[str]:
        return [v for n, v in self.headers if n == name]


def parse_head(raw: bytes) -> Head:
    """The head up to its blank line (``raw`` ends with CRLF CRLF); FrameError if malformed."""
    try:
        text = raw.decode("latin-1")
    except UnicodeDecodeError:  # pragma: no cover - latin-1 decodes every byte
        raise FrameError("undecodable head") from None
    line, *rest = text.split("\r\n")
    if not line.startswith("GET ") or not line.endswith(" HTTP/1.1"):
        raise FrameError(f"not a WebSocket request: {line[:80]!r}")
    headers = []
    for h in rest:
        if not h:
            continue
        name, sep, value = h.partition(":")
        if not sep or not name or name != name.strip():
            raise FrameError(f"malformed header line {h[:80]!r}")
        headers.append((name.lower(), value.strip()))
    return Head(line, tuple(headers))


@dataclass(frozen=True, slots=True)
class FrameHeader:
    """A frame's first bytes: whether it ends its message, its opcode, and where its payload
    lies in the frame (``start`` after the length and mask, ``size`` bytes)."""

    fin: bool
    opcode: int
    start: int
    size: int
    mask: bytes

    @property
    def total(self) -> int:
        return self.start + self.size


def frame_length(buf: bytes | bytearray, max_payload: int) -> FrameHeader | None:
    """The header of the frame at the start of ``buf``, None until enough bytes are there;
    FrameError if its payload is over ``max_payload``."""
    if len(buf) < 2:
        return None
    b0, b1 = buf[0], buf[1]
    n, at = b1 & 0x7F, 2
    if n == 126:
        if len(buf) < 4:
            return None
        n, at = int.from_bytes(buf[2:4], "big"), 4
    elif n == 127:
        if len(buf) < 10:
            return None
        n, at = int.from_bytes(buf[2:10], "big"), 10
    if n > max_payload:
        raise FrameError(f"a frame of {n} bytes (at most {max_payload})")
    mask = b""
    if b1 & 0x80:
        if len(buf) < at + 4:
            return None
        mask, at = bytes(buf[at : at + 4]), at + 4
    return FrameHeader(bool(b0 & 0x80), b0 & 0x0F, at, n, mask)


def unmask(payload: bytes, mask: bytes) -> bytes:
    if not mask:
        return payload
    key = int.from_bytes((mask * (len(payload) // 4 + 1))[: len(payload)], "little")
    return (int.from_bytes(payload, "little") ^ key).to_bytes(len(payload), "little")


def subscription_change(header: FrameHeader, payload: bytes) -> tuple[list[int], list[int]]:
    """The subscription ids a client's frame adds and removes (Foxglove's ``subscribe`` and
    ``unsubscribe`` ops); nothing for anything else."""
    if header.opcode != TEXT or not header.fin:
        return [], []
    text = unmask(payload, header.mask)
    try:
        m = json.loads(text)
    except ValueError:
        return [], []
    if not isinstance(m, dict):
        return [], []
    if m.get("op") == "subscribe" and isinstance(items := m.get("subscriptions"), list):
        return [_id(i.get("id") if isinstance(i, dict) else None) for i in items], []
    if m.get("op") == "unsubscribe" and isinstance(items := m.get("subscriptionIds"), list):
        return [], [_id(i) for i in items]
    return [], []


def _id(value: object) -> int:
    """A subscription id as the server keys it (-1: not one it would accept)."""
    return value if isinstance(value, int) and not isinstance(value, bool) else -1


def subscription_ops(header: FrameHeader, payload: bytes) -> int:
    """How many (un)subscriptions a client's frame asks for: each one costs the server a
    listener call (and a subscribe, a resend); 0 for anything else."""
    added, removed = subscription_change(header, payload)
    return len(added) + len(removed)


@dataclass(slots=True)
class Unit:
    """A whole message (its frames) the server sends, or one control frame. ``channel`` is
    the subscription id of a Foxglove Message Data (droppable for a newer one), else None."""

    parts: list[bytes]
    size: int
    channel: int | None


def data_channel(header: FrameHeader, payload: bytes) -> int | None:
    """The subscription id of an unfragmented server frame holding Message Data, else None."""
    if header.opcode != BINARY or not header.fin or len(payload) < 5 or header.mask:
        return None
    if payload[0] != MESSAGE_DATA:
        return None
    return int.from_bytes(payload[1:5], "little")


def header_size(first: bytes) -> int:
    """The length of a frame's header from its first two bytes."""
    n = first[1] & 0x7F
    return 2 + (2 if n == 126 else 8 if n == 127 else 0) + (4 if first[1] & 0x80 else 0)


class Outbox:
    """What waits to be written to one client, bounded in bytes: past ``limit`` the oldest
    Message Data goes, first one a newer message of its subscription replaces, then the oldest
    of the subscription holding the most bytes, never the newest message; a newest message
    larger than the limit by itself is not counted in it, so one channel's large messages (a
    flood of 2048 x 2048 costmaps) cannot push out the others' small ones. Control messages
    (advertisements, status, pings, close) are never dropped; a client so far behind that they
    alone pass the limit is given up (:meth:`put` is False)."""

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self.size = 0
        self.dropped = 0
        self._units: deque[Unit] = deque()

    def __len__(self) -> int:
        return len(self._units)

    def put(self, unit: Unit) -> bool:
        self._units.append(unit)
        self.size += unit.size
        if self._over():
            self._shed()
        control = sum(u.size for u in self._units if u.channel is None)
        return control <= self.limit

    def _over(self) -> bool:
        newest = self._units[-1].size
        return self.size - (newest if newest > self.limit else 0) > self.limit

    def _shed(self) -> None:
        newest: dict[int, int] = {}
        for i, u in enumerate(self._units):
            if u.channel is not None:
                newest[u.channel] = i
        keep: deque[Unit] = deque()
        for i, u in enumerate(self._units):  # superseded messages first, oldest first
            if self._over() and u.channel is not None and newest[u.channel] != i:
                self._drop(u)
            else:
                keep.append(u)
        self._units = keep
        while self._over():  # then the heaviest subscription's oldest, never the newest
            held: dict[int, int] = {}
            for u in list(self._units)[:-1]:
                if u.channel is not None:
                    held[u.channel] = held.get(u.channel, 0) + u.size
            if not held:
                return
            heaviest = max(held, key=held.__getitem__)
            victim = next(u for u in self._units if u.channel == heaviest)
            self._units.remove(victim)
            self._drop(victim)

    def _drop(self, u: Unit) -> None:
        self.size -= u.size
        self.dropped += 1

    def get(self) -> Unit | None:
        if not self._units:
            return None
        u = self._units.popleft()
        self.size -= u.size
        return u
