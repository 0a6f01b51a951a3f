"""A Zenoh router in Python, for boards and laptops without ``zenohd``: the same routing,
liveliness and access control, from the eclipse-zenoh package the services already need."""

from __future__ import annotations

import json
import threading

import zenoh

from common.router import router_config
from common.zenoh_setup import ZenohOptions


def run_router(opts: ZenohOptions, stop: threading.Event) -> None:
    conf = router_config(opts)
    with zenoh.open(conf) as session:
        listen = json.loads(conf.get_json("listen/endpoints"))
        print(f"router ready: {session.zid()} listening on {listen}", flush=True)
        stop.wait()
