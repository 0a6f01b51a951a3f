"""The transport floor of the end-to-end figure: a bare hop of a scan-sized (7 kB) and a
grid-sized (90 kB) payload between two sessions, through a router process (both its clients)
or directly (both its peers, as the services are with no flags), timed one way on one clock."""

from __future__ import annotations

import statistics
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import zenoh

from common.router import free_port
from common.zenoh_setup import ZenohOptions, open_session
from localmap.demo.supervise import Child
from tests.support.pipeline import ROOT

SCAN_BYTES = 7_000
GRID_BYTES = 90_000


@contextmanager
def router_process(*, stock: bool = False) -> Iterator[str]:
    """``localmap router`` on a free loopback port, as the pipeline runs it (``stock``: a router
    with Zenoh's stock configuration instead, tests/support/stock_router.py): its endpoint."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    args = (
        ["-m", "tests.support.stock_router", ep]
        if stock
        else ["-m", "localmap", "router", "-l", ep, "--no-multicast-scouting"]
    )
    router = Child("router", args, cwd=ROOT).start()
    try:
        router.wait_for("ready", 30)
        yield ep
    finally:
        router.stop()


def hop_ms(endpoint: str, *, direct: bool, size: int, n: int = 100, period: float = 0.02) -> float:
    """Median one-way time (ms) of ``size`` bytes from one session to another."""
    opts = (
        ZenohOptions(connect=(endpoint,), multicast_scouting=False)
        if direct
        else ZenohOptions(mode="client", connect=(endpoint,), multicast_scouting=False)
    )
    got: list[int] = []
    cond = threading.Condition()
    sent: dict[int, int] = {}

    def on(sample: zenoh.Sample) -> None:
        now = time.perf_counter_ns()
        i = int.from_bytes(sample.payload.to_bytes()[:4], "little")
        with cond:
            if i in sent:
                got.append(now - sent[i])
            cond.notify_all()

    with open_session(opts) as a, open_session(opts) as b:
        key = f"bench/hop/{size}"
        sub = b.declare_subscriber(key, on)
        pub = a.declare_publisher(key, express=True)
        deadline = time.monotonic() + 20
        while direct and not list(a.info.peers_zid()):  # until the router told them
            if time.monotonic() > deadline:
                raise TimeoutError("the peers never linked directly")
            time.sleep(0.05)
        body = bytes(size - 4)
        for i in range(n + 10):
            with cond:
                sent[i] = time.perf_counter_ns()
            pub.put(i.to_bytes(4, "little") + body)
            time.sleep(period)
        with cond:
            cond.wait_for(lambda: len(got) >= n, timeout=5)
        sub.undeclare()
    return statistics.median(got[10:]) / 1e6 if len(got) > 10 else float("nan")


def floor_ms(endpoint: str, *, direct: bool) -> tuple[float, float]:
    """(scan hop, grid hop) medians, ms."""
    return (
        hop_ms(endpoint, direct=direct, size=SCAN_BYTES),
        hop_ms(endpoint, direct=direct, size=GRID_BYTES),
    )
