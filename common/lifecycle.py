"""Signal handling shared by every service's ``__main__``: SIGINT/SIGTERM ask for a clean stop."""

from __future__ import annotations

import logging
import signal
import sys
import threading
from types import FrameType


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM (a second signal still interrupts)."""
    stop = threading.Event()

    def handler(signum: int, frame: FrameType | None) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


# Longest log line written: a peer's 1 MB string must not become a 1 MB journald entry.
LOG_LINE_MAX = 2000


class OneLineFormatter(logging.Formatter):
    """Caps each record at :data:`LOG_LINE_MAX` characters and shows control characters in
    the message escaped (a log line is one line; a terminal reading it is not driven)."""

    def formatMessage(self, record: logging.LogRecord) -> str:  # noqa: N802 (logging's name)
        text = super().formatMessage(record)
        if not text.isprintable():
            text = "".join(
                c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in text
            )
        return _cap(text)

    def format(self, record: logging.LogRecord) -> str:
        out = super().format(record)
        return out if len(out) <= 4 * LOG_LINE_MAX else _cap(out, 4 * LOG_LINE_MAX)


def _cap(text: str, limit: int = LOG_LINE_MAX) -> str:
    if len(text) <= limit:
        return text
    return f"{text[: limit - 40]}… ({len(text) - limit + 40} more characters)"


def setup_logging(level: str, role: str) -> None:
    """One line per event on stderr; journald and docker keep their own timestamps."""
    try:
        lvl = logging.getLevelNamesMapping()[level.upper()]
    except KeyError:
        msg = f"--log-level {level!r}: use debug, info, warning or error"
        raise ValueError(msg) from None
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(
        OneLineFormatter(f"%(asctime)s {role} %(levelname)s %(message)s", "%H:%M:%S")
    )
    logging.basicConfig(level=lvl, handlers=[handler])
