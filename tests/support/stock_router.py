"""A Zenoh router with Zenoh's stock configuration (shared memory on, its copies of messages
above 3 kB into its pool on), as a robot's own zenohd or rmw_zenohd may run: what a service
meets behind somebody else's router. Only its endpoint and multicast scouting (off, to stay
hermetic) are set.

    python -m tests.support.stock_router tcp/127.0.0.1:PORT    # prints "ready", then serves
"""

from __future__ import annotations

import json
import signal
import sys
import threading

import zenoh


def stock_config(endpoint: str) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("router"))
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def main() -> None:
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    with zenoh.open(stock_config(sys.argv[1])):
        print("stock router ready", flush=True)
        stop.wait()


if __name__ == "__main__":
    main()
