"""Log a recurring fault once, then at most once per interval with a count of what was hidden.

A scanner unplugged for an hour or a publisher spamming bad messages must not flood journald.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable


class RateLimitedLog:
    """Per-kind rate limiting for log lines."""

    def __init__(
        self,
        logger: logging.Logger,
        interval: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._logger = logger
        self._interval = interval
        self._clock = clock
        self._last: dict[str, float] = {}
        self._hidden: dict[str, int] = {}

    def log(self, kind: str, level: int, msg: str, *args: object) -> bool:
        """Log ``msg`` unless ``kind`` was logged less than ``interval`` ago; True if logged."""
        now = self._clock()
        last = self._last.get(kind)
        if last is not None and now - last < self._interval:
            self._hidden[kind] = self._hidden.get(kind, 0) + 1
            return False
        hidden = self._hidden.pop(kind, 0)
        self._last[kind] = now
        if hidden:
            msg = f"{msg} (+{hidden} more since last report)"
        self._logger.log(level, msg, *args)
        return True

    def reset(self, kind: str) -> None:
        """Forget ``kind`` so the next occurrence is logged at once (e.g. after recovery)."""
        self._last.pop(kind, None)
        self._hidden.pop(kind, None)
