"""What went wrong in the viewer, counted by kind, so that no input can stop a task or flood
the log: a bad message is *rejected* (its sender's fault), anything else is an *error* (ours).
Each kind is logged once, then at most every 10 s with a count; a traceback only at debug
level, and only the first time a kind of error happens.
"""

from __future__ import annotations

import functools
import logging
import threading
from collections.abc import Callable
from typing import ParamSpec

from common.messages import MessageError
from common.ratelimit import RateLimitedLog

P = ParamSpec("P")
DETAIL_CHARS = 200  # longest detail a log line quotes


def _short(text: str) -> str:
    return text if len(text) <= DETAIL_CHARS else text[: DETAIL_CHARS - 1] + "…"


class ViewerFaults:
    def __init__(self, logger: logging.Logger) -> None:
        self._log = logger
        self._rl = RateLimitedLog(logger)
        self._lock = threading.Lock()
        self.rejected: dict[str, int] = {}
        self.errors: dict[str, int] = {}

    def reject(self, kind: str, detail: str) -> None:
        """A message we will not use (``kind`` like ``grid:bad_resolution``)."""
        with self._lock:
            self.rejected[kind] = self.rejected.get(kind, 0) + 1
        self._rl.log(kind, logging.WARNING, "ignored (%s): %s", kind, _short(detail))

    def error(self, where: str, exc: BaseException) -> None:
        """A failure of ours while handling ``where``; the task goes on."""
        kind = f"{where}:{type(exc).__name__}"
        with self._lock:
            first = kind not in self.errors
            self.errors[kind] = self.errors.get(kind, 0) + 1
        self._rl.log(kind, logging.ERROR, "%s failed, carrying on: %s", where, _short(repr(exc)))
        if first:
            self._log.debug("the first %s", kind, exc_info=exc)

    def guard(self, where: str, fn: Callable[P, None]) -> Callable[P, None]:
        """``fn`` (a callback) that never raises: a :class:`MessageError` is a rejection of
        its kind, anything else an error."""

        @functools.wraps(fn)
        def guarded(*args: P.args, **kwargs: P.kwargs) -> None:
            try:
                fn(*args, **kwargs)
            except MessageError as e:
                self.reject(f"{where}:{e.kind}", e.detail)
            except Exception as e:
                self.error(where, e)

        return guarded

    def totals(self) -> tuple[dict[str, int], dict[str, int]]:
        with self._lock:
            return dict(self.rejected), dict(self.errors)
