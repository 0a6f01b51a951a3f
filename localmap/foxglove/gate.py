"""At most one message a period, the newest: what ``--grid-rate`` does to the grid and to the
costmap. A newer item replaces one held back (counted), so a slow rate still sends the newest
map, only less often. Used by the bridge's worker thread only.

A gate may also hold its channel to a ``share`` of the worker's time: after a send that took
``cost`` seconds, the next goes ``cost / share`` after it began, at the soonest. The costmap's
gate has one, so a costmap that is costly to convert (a 2048² one takes a good part of a
second) cannot starve the grid and the scans that share the worker: they came at a fifth of
their rate under a flood of them, and now keep theirs.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

__all__ = ["COSTMAP_SHARE", "Gate"]

COSTMAP_SHARE = 0.25  # of the worker's time, at most, for the costmap's channel


class Gate:
    def __init__(
        self,
        send: Callable[[Any], None],
        period: float,
        replaced: Callable[[], None],
        *,
        share: float = 1.0,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        if not 0 < share <= 1:
            raise ValueError(f"a gate's share of the worker is in (0, 1], not {share}")
        self._send = send
        self._period = period  # s between two items at most (0: every item)
        self._replaced = replaced
        self._share = share
        self._clock = clock  # times a send, for the share
        self._held: Any = None
        self._due = 0.0

    def put(self, item: Any) -> None:
        if self._held is not None:
            self._replaced()
        self._held = item

    def due_in(self, now: float) -> float:
        """Seconds until the held item may go (inf: none is held)."""
        return math.inf if self._held is None else self._due - now

    def tick(self, now: float) -> None:
        """Send the held item if its time has come."""
        if self._held is not None and now >= self._due:
            item, self._held = self._held, None
            t0 = self._clock()
            try:
                self._send(item)
            finally:
                cost = self._clock() - t0
                self._due = now + max(self._period, cost / self._share)
