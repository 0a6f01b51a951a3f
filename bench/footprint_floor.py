"""The floor of a service's footprint: Python, NumPy and a Zenoh client session publishing a
90 kB payload at 10 Hz, nothing else; prints its resident MB after ``--seconds``.

    python -m bench.footprint_floor ENDPOINT [--zenoh-default] [--seconds 8]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from common.zenoh_setup import ZenohOptions, open_session
from tests.support.pipeline import rss_mb


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m bench.footprint_floor")
    ap.add_argument("endpoint")
    ap.add_argument("--zenoh-default", action="store_true", help="zenoh's shared memory on")
    ap.add_argument("--seconds", type=float, default=8.0)
    ns = ap.parse_args()
    opts = ZenohOptions(
        mode="client",
        connect=(ns.endpoint,),
        multicast_scouting=False,
        shared_memory=True if ns.zenoh_default else None,
    )
    with open_session(opts) as session:
        pub = session.declare_publisher("bench/floor", express=True)
        payload = np.zeros(90_000, np.int8).tobytes()
        end = time.monotonic() + ns.seconds
        while time.monotonic() < end:
            pub.put(payload)
            time.sleep(0.1)
        print(f"{rss_mb(__import__('os').getpid()):.1f}", flush=True)


if __name__ == "__main__":
    main()
