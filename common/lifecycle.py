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


def setup_logging(level: str, role: str) -> None:
    """One line per event on stderr; journald and docker keep their own timestamps."""
    try:
        lvl = logging.getLevelNamesMapping()[level.upper()]
    except KeyError:
        msg = f"--log-level {level!r}: use debug, info, warning or error"
        raise ValueError(msg) from None
    logging.basicConfig(
        level=lvl,
        stream=sys.stderr,
        format=f"%(asctime)s {role} %(levelname)s %(message)s",
        datefmt="%H:%M:%S",
    )
