"""A subscriber on the far board: counts what it receives on the keys it is given and the
bytes its end of the link received meanwhile, from its first message to its Nth, then prints
one JSON line.

    python -m bench.link_probe --dev VETH --messages 80 --keys localmap/grid -m client -e tcp/A:7447
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import zenoh

from common.messages import Grid, MessageError, decode_grid
from common.zenoh_setup import add_zenoh_arguments, open_session, zenoh_options


def _rx(dev: str) -> int:
    return int(Path(f"/sys/class/net/{dev}/statistics/rx_bytes").read_text())


def main() -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.link_probe")
    ap.add_argument("--dev", required=True, help="this board's end of the link")
    ap.add_argument("--messages", type=int, default=80, help="stop after this many (all keys)")
    ap.add_argument("--timeout", type=float, default=120.0)
    ap.add_argument("--keys", nargs="+", required=True)
    add_zenoh_arguments(ap)
    ns = ap.parse_args()
    session = open_session(zenoh_options(ns))
    lock = threading.Lock()
    counts: Counter[str] = Counter()
    payload: Counter[str] = Counter()
    latency: list[float] = []
    started = threading.Event()
    enough = threading.Event()
    window: dict[str, float] = {}

    def on_sample(key: str) -> Callable[[zenoh.Sample], None]:
        def cb(sample: zenoh.Sample) -> None:
            now = time.time_ns()
            data = sample.payload.to_bytes()
            with lock:
                if not started.is_set():  # the window opens with the first sample
                    window["rx0"], window["cpu0"] = _rx(ns.dev), time.process_time()
                    window["t0"] = time.monotonic()
                    started.set()
                    return
                counts[key] += 1
                payload[key] += len(data)
                if counts.total() >= ns.messages and not enough.is_set():
                    window["rx1"], window["cpu1"] = _rx(ns.dev), time.process_time()
                    window["t1"] = time.monotonic()
                    enough.set()
            if key.endswith("/grid"):
                try:
                    g: Grid = decode_grid(data)
                except MessageError:
                    return
                if not g.stale:
                    with lock:
                        latency.append((now - g.stamp_ns) / 1e6)

        return cb

    subs = [session.declare_subscriber(k, on_sample(k)) for k in ns.keys]
    print("probe ready", flush=True)
    if not started.wait(60):
        print(json.dumps({"error": "nothing arrived"}), flush=True)
        return 1
    if not enough.wait(ns.timeout):
        print(json.dumps({"error": f"fewer than {ns.messages} messages"}), flush=True)
        return 1
    with lock:
        rx = window["rx1"] - window["rx0"]
        cpu = window["cpu1"] - window["cpu0"]
        dt = window["t1"] - window["t0"]
        out = {
            "counts": dict(counts),
            "payload_bytes": dict(payload),
            "rx_bytes": rx,
            "seconds": dt,
            "cpu_s": cpu,
            "grid_latency_ms_p50": statistics.median(latency) if latency else None,
        }
    print("probe result " + json.dumps(out), flush=True)
    for s in subs:
        s.undeclare()
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
