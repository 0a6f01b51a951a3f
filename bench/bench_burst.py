"""A grid's burst on a busy machine: the mapper puts a grid (90 kB), its age layer (180 kB) and
its costmap (90 kB) back to back, under the drop policy, through a router to a subscriber,
while busy loops hold the CPUs. Counted: the messages of each kind that never arrived, with
Zenoh's default data queue (2 batches of 64 kB) and with ours (``TX_QUEUE_BATCHES``), the two
in turns so that both see the same machine.

    python bench/bench_burst.py [--bursts 200] [--rounds 3] [--hogs 4] [--write]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import zenoh

from bench.common import Hogs, machine, report
from common.router import free_port
from common.zenoh_setup import TX_QUEUE, TX_QUEUE_BATCHES
from tests.support.sync import wait_matching

TITLE = "A grid's burst on a busy machine"
SIZES = {"grid": 90_000, "age": 180_000, "costmap": 90_000}  # in the order they are put
ZENOH_DEFAULT = 2


def _config(mode: str, endpoint: str, batches: int) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    key = "listen/endpoints" if mode == "router" else "connect/endpoints"
    c.insert_json5(key, json.dumps([endpoint]))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5(TX_QUEUE, str(batches))
    return c


def lost(batches: int, bursts: int) -> dict[str, int]:
    """The messages of each kind lost out of ``bursts`` bursts (router and both ends with a
    data queue of ``batches``)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(_config("router", endpoint, batches))
    pub_s = zenoh.open(_config("client", endpoint, batches))
    sub_s = zenoh.open(_config("client", endpoint, batches))
    got = dict.fromkeys(SIZES, 0)
    lock = threading.Lock()

    def on(sample: zenoh.Sample) -> None:
        with lock:
            got[str(sample.key_expr).rsplit("/", 1)[1]] += 1

    subs = [sub_s.declare_subscriber(f"burst/{k}", on) for k in SIZES]
    drop = zenoh.CongestionControl.DROP
    pubs = {  # as the mapper declares them: express (not held back for batching), drop
        k: pub_s.declare_publisher(f"burst/{k}", congestion_control=drop, express=True)
        for k in SIZES
    }
    try:
        for p in pubs.values():
            wait_matching(p)
        payloads = {k: bytes(n) for k, n in SIZES.items()}
        for _ in range(bursts):
            for k, p in pubs.items():
                p.put(payloads[k])
            time.sleep(0.02)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            with lock:
                if all(v == bursts for v in got.values()):
                    break
            time.sleep(0.05)
        with lock:
            return {k: bursts - v for k, v in got.items()}
    finally:
        for s in subs:
            s.undeclare()
        for p in pubs.values():
            p.undeclare()
        for session in (sub_s, pub_s, router):
            session.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--bursts", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--hogs", type=int, default=4, help="busy processes holding the CPUs")
    ap.add_argument("--write", action="store_true")
    args = ap.parse_args()
    runs: dict[int, list[dict[str, int]]] = {ZENOH_DEFAULT: [], TX_QUEUE_BATCHES: []}
    with Hogs(args.hogs):
        for _ in range(args.rounds):
            for batches, out in runs.items():
                out.append(lost(batches, args.bursts))
    lines = [
        f"Measured on {machine()}, with {args.hogs} busy processes; {args.bursts} bursts at "
        f"~40 Hz (a grid, its age layer, its costmap: the order the mapper puts them), through a "
        f"router; medians of {args.rounds} runs taken in turns (`python bench/bench_burst.py`).",
        "",
        "| data queue (batches of 64 kB) | grids lost | age layers lost | costmaps lost |",
        "|---|---:|---:|---:|",
    ]
    for batches, out in runs.items():
        name = "Zenoh's default, 2" if batches == ZENOH_DEFAULT else f"ours, {batches}"
        med = [statistics.median(r[k] for r in out) for k in SIZES]
        lines.append(f"| {name} | " + " | ".join(f"{m:g} of {args.bursts}" for m in med) + " |")
    lines += [
        "",
        "What is lost is the end of a burst: the grid and its age layer fit Zenoh's default "
        "queue, the costmap after them waits for room, and under the drop policy it is dropped "
        "when the sending thread has not made room within the wait Zenoh allows. A link that "
        "really is too slow drops with either queue (docs/deploy.md).",
    ]
    report(TITLE, lines, write=args.write)
    return 0


if __name__ == "__main__":
    sys.exit(main())
