"""The Foxglove bridge's gates (localmap/foxglove/gate.py) on clocks the test drives: at most
one item a period, the newest, and a channel held to its share of the worker's time."""

from __future__ import annotations

from typing import Any

import pytest

from localmap.foxglove.gate import COSTMAP_SHARE, Gate


class Worker:
    """The worker's stopwatch: each send takes ``cost`` seconds of it."""

    def __init__(self, cost: float) -> None:
        self.t = 0.0
        self.cost = cost
        self.sent: list[Any] = []

    def clock(self) -> float:
        return self.t

    def send(self, item: Any) -> None:
        self.sent.append(item)
        self.t += self.cost


def test_the_newest_item_goes_once_a_period_and_a_replaced_one_is_counted() -> None:
    w, replaced = Worker(0.0), []
    gate = Gate(w.send, 0.5, lambda: replaced.append(1), clock=w.clock)
    gate.put("a")
    gate.tick(0.0)
    gate.put("b")
    gate.put("c")  # b never goes: replaced by c
    gate.tick(0.2)  # within the period: held
    assert w.sent == ["a"] and gate.due_in(0.2) == pytest.approx(0.3)
    gate.tick(0.5)
    assert w.sent == ["a", "c"] and replaced == [1]
    assert gate.due_in(0.5) == float("inf")  # nothing held


def test_a_costly_channel_takes_at_most_its_share_of_the_worker() -> None:
    """A costmap that takes 0.3 s to convert, offered at 10 Hz: it goes at most once per
    cost / share, so the worker has three quarters of its time for the grid and the scans."""
    w = Worker(0.3)
    gate = Gate(w.send, 0.0, lambda: None, share=COSTMAP_SHARE, clock=w.clock)
    now = 0.0
    while now < 12.0:
        gate.put(now)
        gate.tick(now)
        now += 0.1
    busy = len(w.sent) * w.cost
    assert busy <= COSTMAP_SHARE * 12.0 + w.cost  # at most its share of the 12 s
    assert len(w.sent) >= 9  # and still the newest, about once every 1.2 s


def test_a_cheap_channel_keeps_every_item() -> None:
    w = Worker(0.001)
    gate = Gate(w.send, 0.0, lambda: None, share=COSTMAP_SHARE, clock=w.clock)
    for i in range(20):
        gate.put(i)
        gate.tick(i * 0.1)
    assert w.sent == list(range(20))


def test_a_share_outside_zero_to_one_is_refused() -> None:
    for bad in (0.0, 1.5, -1.0):
        with pytest.raises(ValueError, match="share"):
            Gate(print, 0.0, lambda: None, share=bad)
