"""The door of every subscription that decodes in Zenoh's receive thread: a payload's size
is checked on the sample (``len(sample.payload)``, before it is copied or read), and where a
stream's rate is known, a rate ceiling, so a flood on any key costs its consumer a length
check and a counter per payload, never a decoding (docs/deploy.md, "What is bounded").

The limits are the messages' own (:mod:`common.messages`): what the largest valid message of
each schema takes, so a valid message always passes; a consumer that keeps less (the web
viewer and the Foxglove bridge show grids up to 2048 x 2048 cells) asks for its own with
:func:`grid_bytes`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from common.messages import ECHOES, MAX_BEAMS, MAX_CELLS, MAX_STATUS_BYTES

__all__ = [
    "ENVELOPE",
    "MAX_GRID_AGE_BYTES",
    "MAX_GRID_BYTES",
    "MAX_ODOM_BYTES",
    "MAX_SCAN_BYTES",
    "STATUS_DOOR",
    "TOO_FAST",
    "TOO_LARGE",
    "Door",
    "Limit",
    "grid_age_bytes",
    "grid_bytes",
    "server_doors",
]

TOO_LARGE = "too_large"  # over the size limit: never copied nor read
TOO_FAST = "too_fast"  # past the rate ceiling (after its burst): never copied nor read

# What a message holds besides its arrays: schema, version, numbers, frame names (256
# characters at most), a grid's 64 source names, a scan's device strings: under 40 kB.
ENVELOPE = 64 * 1024
# A Scan v1 of MAX_BEAMS beams with every optional array: ranges, angles, intensities (4
# bytes each), raw (2) and three echoes' ranges and intensities (4 each): 2.5 MB.
MAX_SCAN_BYTES = MAX_BEAMS * (4 + 4 + 2 + 4 + 2 * 4 * ECHOES) + ENVELOPE


def grid_bytes(cells: int) -> int:
    """The largest Grid v1 of ``cells`` cells (one byte each)."""
    return cells + ENVELOPE


def grid_age_bytes(cells: int) -> int:
    """The largest GridAge v1 of ``cells`` cells (two bytes each)."""
    return 2 * cells + ENVELOPE


MAX_GRID_BYTES = grid_bytes(MAX_CELLS)  # 16 MB
MAX_GRID_AGE_BYTES = grid_age_bytes(MAX_CELLS)  # 32 MB
# An Odometry v1 with 256-character frame names is under 700 bytes, a ROS 2 nav_msgs/Odometry
# with its two covariances under 1.5 kB.
MAX_ODOM_BYTES = 4096


@dataclass(frozen=True, slots=True)
class Limit:
    """A door's bounds: at most ``max_bytes`` a payload and, if ``max_rate`` > 0, at most
    ``max_rate`` payloads a second after a burst of ``burst`` (a receiver held up delivers what
    came meanwhile at once)."""

    max_bytes: int
    max_rate: float = 0.0
    burst: float = 1.0


# Every service sends a status at most ten times a second (--status-every 0.1); a consumer of
# every status (the viewer, localmap status) sees a few dozen services at most.
STATUS_DOOR = Limit(MAX_STATUS_BYTES, max_rate=200.0, burst=100.0)


class Door:
    """One subscription's :class:`Limit`, checked on a payload's size before anything reads
    it; thread-safe (Zenoh's callbacks may run on several threads). ``prefix`` goes before the
    refusal's kind (``odom_`` makes ``odom_too_large``)."""

    def __init__(
        self, limit: Limit, *, prefix: str = "", clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.limit = limit
        self._large, self._fast = prefix + TOO_LARGE, prefix + TOO_FAST
        self._clock = clock
        self._allowance, self._at = limit.burst, clock()
        self._lock = threading.Lock()

    def refusal(self, size: int) -> str | None:
        """The kind a payload of ``size`` bytes is refused for now, or None to let it in."""
        lim = self.limit
        if size > lim.max_bytes:
            return self._large
        if lim.max_rate <= 0:
            return None
        with self._lock:
            now = self._clock()
            self._allowance = min(lim.burst, self._allowance + (now - self._at) * lim.max_rate)
            self._at = now
            if self._allowance < 1.0:
                return self._fast
            self._allowance -= 1.0
        return None

    def detail(self, size: int, key: object) -> str:
        """The refusal's log detail: the payload's size and key, and the bound it broke."""
        lim = self.limit
        if size > lim.max_bytes:
            return f"{size} bytes on {key} (at most {lim.max_bytes})"
        return f"on {key}: more than {lim.max_rate:g} a second"


# Grids, costmaps and age layers come to the servers' latest-only slots, where a newer one
# replaces one not yet sent: past this many a second (after a burst) they are refused unread,
# as they would be replaced anyway. A mapper makes one grid a scan: 10 to 50 a second a scanner.
LATEST_RATE = 250.0
LATEST_BURST = 25.0


def server_doors(max_cells: int) -> dict[str, Limit]:
    """The bounds of a server's inputs, by kind (each for a :class:`Door`): grids
    and age layers no larger than the ``max_cells`` it serves, scans no larger than Scan v1's
    largest, statuses as every consumer's (:data:`STATUS_DOOR`)."""
    grid = Limit(grid_bytes(max_cells), LATEST_RATE, LATEST_BURST)
    return {
        "grid": grid,
        "costmap": grid,
        "age": Limit(grid_age_bytes(max_cells), LATEST_RATE, LATEST_BURST),
        "scan": Limit(MAX_SCAN_BYTES),
        "status": STATUS_DOOR,
    }
