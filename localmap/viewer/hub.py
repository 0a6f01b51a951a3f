"""Fan-out from Zenoh's threads to the browsers, latest-only per client.

Each connected page has one slot per kind of frame (grid, costmap, info, and a scan kind per
scanner: ``scan`` for the unnamed one, ``scan:NAME`` for each named one holding a scanner slot,
:mod:`localmap.scanner_slots`; a kind is forgotten when its scanner loses its slot).
Publishing a frame overwrites the slot, so a page that reads slowly gets the newest map when
it is ready again, never a backlog; the overwritten frames are counted as skipped. All methods
but :meth:`Hub.publish_threadsafe` and :meth:`Hub.totals` run on the event loop's thread.
"""

from __future__ import annotations

import asyncio
import contextlib
from dataclasses import dataclass, field

Frame = bytes | str
KINDS = ("grid", "costmap", "scan", "info")  # the order a writer sends them in


@dataclass(eq=False, slots=True)
class Page:
    slots: dict[str, Frame] = field(default_factory=dict)
    ready: asyncio.Event = field(default_factory=asyncio.Event)
    sent: int = 0
    skipped: int = 0

    def put(self, kind: str, frame: Frame) -> None:
        if kind in self.slots:
            self.skipped += 1
        self.slots[kind] = frame
        self.ready.set()

    async def take(self) -> list[Frame]:
        """Wait for at least one frame; return the latest of each kind, emptying the slots."""
        await self.ready.wait()
        self.ready.clear()
        frames = [self.slots[k] for k in KINDS if k in self.slots]
        frames += [f for k, f in self.slots.items() if k not in KINDS]
        self.slots.clear()
        return frames


class Hub:
    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self._latest: dict[str, Frame] = {}
        self._arrived: dict[str, asyncio.Event] = {}
        self.clients: set[Page] = set()
        self.sent = 0
        self.skipped = 0

    def publish(self, kind: str, frame: Frame) -> None:
        self._latest[kind] = frame
        self._arrived.setdefault(kind, asyncio.Event()).set()
        for c in self.clients:
            c.put(kind, frame)

    def publish_threadsafe(self, kind: str, frame: Frame) -> None:
        """From any thread; silently dropped once the loop is closed (shutting down)."""
        with contextlib.suppress(RuntimeError):
            self._loop.call_soon_threadsafe(self.publish, kind, frame)

    def forget(self, kind: str) -> None:
        """No more frames of ``kind`` (a scanner gone idle): its latest, and any not yet sent."""
        self._latest.pop(kind, None)
        self._arrived.pop(kind, None)
        for c in self.clients:
            c.slots.pop(kind, None)

    def latest(self, kind: str) -> Frame | None:
        return self._latest.get(kind)

    async def wait_latest(self, kind: str, timeout: float) -> Frame | None:
        """The latest frame of a kind, waiting up to ``timeout`` s for a first one."""
        if kind not in self._latest:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(
                    self._arrived.setdefault(kind, asyncio.Event()).wait(), timeout
                )
        return self._latest.get(kind)

    def join(self) -> Page:
        """A new client, primed with the latest frame of each kind so it can draw at once."""
        c = Page()
        for kind, frame in self._latest.items():
            c.put(kind, frame)
        self.clients.add(c)
        return c

    def leave(self, c: Page) -> None:
        self.clients.discard(c)
        self.sent += c.sent
        self.skipped += c.skipped

    def totals(self) -> tuple[int, int]:
        """Frames sent and skipped, over every client so far (safe from any thread)."""
        clients = list(self.clients)  # one C-level copy: the loop may add or remove meanwhile
        sent = self.sent + sum(c.sent for c in clients)
        skipped = self.skipped + sum(c.skipped for c in clients)
        return sent, skipped
