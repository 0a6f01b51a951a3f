"""A Zenoh router in Python, for boards and laptops without ``zenohd``: the same routing,
liveliness and access control, from the eclipse-zenoh package the services already need."""

from __future__ import annotations

import json
import os
import threading

import zenoh

from common.zenoh_setup import ZenohOptions, zenoh_config

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def router_config(opts: ZenohOptions) -> zenoh.Config:
    conf = zenoh_config(
        ZenohOptions(
            mode="router",
            connect=opts.connect,
            listen=opts.listen
            or (() if opts.config or os.environ.get("ZENOH_CONFIG") else (DEFAULT_LISTEN,)),
            config=opts.config,
            multicast_scouting=opts.multicast_scouting,
            cfg=opts.cfg,
        )
    )
    return conf


def run_router(opts: ZenohOptions, stop: threading.Event) -> None:
    conf = router_config(opts)
    with zenoh.open(conf) as session:
        listen = json.loads(conf.get_json("listen/endpoints"))
        print(f"router ready: {session.zid()} listening on {listen}", flush=True)
        stop.wait()
