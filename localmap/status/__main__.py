"""``localmap status``: one screen of every localmap service on the network (liveliness and
status): role, state, rate, counters, and what looks wrong. ``--watch`` refreshes it."""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Sequence

from common.keys import DEFAULT_PREFIX, Keys
from common.lifecycle import stop_on_signals
from common.settings import positive
from common.zenoh_setup import ZenohConfigError, add_zenoh_arguments, open_session, zenoh_options
from localmap.status import collect, render, watch

PROG = "localmap status"
CLEAR = "\x1b[H\x1b[2J"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description="One screen of every localmap service on the network (liveliness and "
        "status): role, state, rate, counters, and what looks wrong.",
    )
    p.add_argument(
        "--watch",
        nargs="?",
        type=positive,
        const=1.0,
        default=None,
        metavar="S",
        help="refresh every S seconds (default 1) until Ctrl-C",
    )
    p.add_argument(
        "--wait",
        type=positive,
        default=1.5,
        metavar="S",
        help="how long to listen for status (default 1.5 s; services report once a second)",
    )
    p.add_argument(
        "--prefix", default=DEFAULT_PREFIX, help=f"key prefix (default {DEFAULT_PREFIX})"
    )
    add_zenoh_arguments(p)
    return p


def _watch(stop: threading.Event, every: float, ns: argparse.Namespace, keys: Keys) -> int:
    session = open_session(zenoh_options(ns))
    collector, handles = watch(session, keys)
    tty = sys.stdout.isatty()
    try:
        stop.wait(min(ns.wait, every))
        while not stop.is_set():
            screen = render(collector.snapshot(), time.monotonic(), prefix=keys.prefix)
            stamp = time.strftime("%H:%M:%S")
            sys.stdout.write((CLEAR if tty else "\n") + f"{stamp}  " + screen)
            sys.stdout.flush()
            stop.wait(every)
    finally:
        for h in handles:
            h.undeclare()
        session.close()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    ns = parser.parse_args(argv)
    try:
        keys = Keys(ns.prefix)
        if ns.watch is not None:
            return _watch(stop_on_signals(), ns.watch, ns, keys)
        session = open_session(zenoh_options(ns))
    except (ZenohConfigError, ValueError) as e:
        parser.exit(2, f"{PROG}: error: {e}\n")
    try:
        services = collect(session, keys, ns.wait)
    finally:
        session.close()
    sys.stdout.write(render(services, time.monotonic(), prefix=keys.prefix))
    return 0 if services else 1


if __name__ == "__main__":
    sys.exit(main())
