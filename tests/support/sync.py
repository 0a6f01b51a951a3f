"""Synchronising on Zenoh's own events: a match between a publisher (or querier) and the other
side, and the sample a late joiner gets from a latched publisher's cache."""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from typing import Any

import zenoh
import zenoh.ext


def wait_matching(entity: Any, timeout: float = 10.0) -> None:
    """Until Zenoh has told ``entity`` (a publisher or a querier) that something matches it:
    puts (or gets) from then on reach that subscriber (or queryable)."""
    matched = threading.Event()

    def on_status(status: Any) -> None:
        if status.matching:
            matched.set()

    listener = entity.declare_matching_listener(on_status)
    try:
        # a MatchingStatus, whatever the stub says (a bool)
        if not entity.matching_status.matching:
            assert matched.wait(timeout), f"{entity.key_expr}: nothing matched in {timeout} s"
    finally:
        listener.undeclare()


def matched_publisher(
    session: zenoh.Session,
    key: str,
    encoding: zenoh.Encoding | None = None,
    wait: float = 10.0,
    *,
    block: bool = False,
) -> zenoh.Publisher:
    """A publisher on ``key`` that returns once a subscriber matches it; ``block``: one that
    waits for room in Zenoh's queue rather than drop (a test whose every sample must arrive,
    a large one among them, on a loaded machine)."""
    congestion = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
    pub = session.declare_publisher(
        key, encoding=encoding or zenoh.Encoding.ZENOH_BYTES, congestion_control=congestion
    )
    wait_matching(pub, wait)
    return pub


def late_sample(
    session: zenoh.Session,
    key: str,
    timeout: float = 10.0,
    declare: Callable[..., Any] | None = None,
) -> zenoh.Sample:
    """The sample a TRANSIENT_LOCAL reader declared late gets from a latched publisher's cache
    (the bridge's AdvancedSubscriber, or ``declare(session, key, callback)`` for another)."""
    got: queue.Queue[zenoh.Sample] = queue.Queue()
    if declare is None:
        late = zenoh.ext.declare_advanced_subscriber(
            session,
            key,
            got.put,
            history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
        )
    else:
        late = declare(session, key, got.put)
    try:
        return got.get(timeout=timeout)
    finally:
        late.undeclare()
