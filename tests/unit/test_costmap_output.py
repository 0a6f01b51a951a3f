"""The costmap layer behind the service's outputs: each grid goes out before its costmap is made,
and the costmap is made only while something subscribes to ``<prefix>/costmap``. The service's
own publishing path (``MapperService._emit``) on a stand-in session whose subscribers the test
adds and removes; the core is driven with the test's times."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import pytest

from common.keys import Keys
from common.messages import decode_grid, encode_scan
from common.ratelimit import RateLimitedLog
from mapper_service.config import MapperSettings
from mapper_service.costmap import Inflation
from mapper_service.grid import GridSpec
from mapper_service.service import MapperService, log
from tests.support.rig import make_scan

S = 10**9
WALL = 1_700_000_000 * S


@dataclass
class Matching:
    matching: bool = False


@dataclass
class Publisher:
    """A publisher of the stand-in session: its puts go to the session's record."""

    key: str
    session: Session
    matching_status: Matching = field(default_factory=Matching)
    listeners: list[Callable[[Matching], None]] = field(default_factory=list)

    def put(self, payload: bytes, **_: Any) -> None:
        self.session.record(self.key, payload)

    def declare_matching_listener(self, callback: Callable[[Matching], None]) -> object:
        self.listeners.append(callback)
        return object()

    def subscribed(self, present: bool) -> None:
        """A subscriber to its key appeared (True) or went away."""
        self.matching_status = Matching(present)
        for callback in self.listeners:
            callback(self.matching_status)


class Session:
    def __init__(self) -> None:
        self.pubs: dict[str, Publisher] = {}
        self.puts: list[tuple[str, int, int]] = []  # (key, grid seq, costmaps made by then)
        self.made: Callable[[], int] = lambda: 0

    def declare_publisher(self, key: str, **_: Any) -> Publisher:
        return self.pubs.setdefault(key, Publisher(key, self))

    def record(self, key: str, payload: bytes) -> None:
        self.puts.append((key, decode_grid(payload).seq, self.made()))


@pytest.fixture
def service() -> Iterator[tuple[MapperService, Session, Keys]]:
    settings = MapperSettings(
        spec=GridSpec(width=120, height=120),
        inflation=Inflation(inflation_radius=0.3),
        ros2=False,
    )
    session = Session()
    svc = MapperService(settings, session)  # type: ignore[arg-type]
    keys = Keys(settings.prefix)
    svc._pub = session.declare_publisher(keys.grid)
    assert svc._costmap is not None
    svc._costmap.open(session, None, RateLimitedLog(log))  # type: ignore[arg-type]
    session.made = lambda: svc.snapshot().costmaps_made
    svc._core.start(0)
    try:
        yield svc, session, keys
    finally:
        svc._builder.shutdown(wait=True, cancel_futures=True)  # (the table builder's thread)


def scan(svc: MapperService, seq: int) -> None:
    ns = seq * S // 10
    payload = encode_scan(make_scan(seq, stamp_ns=WALL + ns))
    svc._emit(svc._core.scan(payload, "", arrived_ns=ns, now_ns=ns, wall_ns=WALL + ns))


def test_the_costmap_is_made_only_while_subscribed_and_after_its_grid_went_out(
    service: tuple[MapperService, Session, Keys],
) -> None:
    svc, session, keys = service
    costmap = session.pubs[keys.costmap]
    scan(svc, 1)
    scan(svc, 2)
    assert session.puts == [(keys.grid, 0, 0), (keys.grid, 1, 0)]  # nobody listens: not made
    costmap.subscribed(True)
    scan(svc, 3)
    scan(svc, 4)
    # each grid out first (its costmap not made yet), then its costmap
    assert session.puts[2:] == [
        (keys.grid, 2, 0),
        (keys.costmap, 2, 1),
        (keys.grid, 3, 1),
        (keys.costmap, 3, 2),
    ]
    costmap.subscribed(False)
    scan(svc, 5)
    assert session.puts[6:] == [(keys.grid, 4, 2)]
    status = svc.snapshot()
    assert status.costmaps_made == 2 and status.costmaps_sent == 2
    assert status.streams[svc._costmap_stream].published == 2
