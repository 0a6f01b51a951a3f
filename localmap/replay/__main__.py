"""``localmap replay in.mcap``: put a recording's scans (and with ``--grids`` its grids) back on
Zenoh at the recorded pace.

Exit 0 after a full replay (or Ctrl-C). A damaged or truncated file is replayed up to the
damage, then a one-line warning says where it stopped, and the exit status is 1; a file with
nothing readable exits 1 at once. Bad flags exit 2.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from common.keys import DEFAULT_PREFIX, Keys
from common.lifecycle import setup_logging, stop_on_signals
from common.ros2.options import ros2_options
from common.settings import Option, SettingsError, add_options, resolve
from common.zenoh_setup import ZenohConfigError, add_zenoh_arguments, open_session, zenoh_options
from localmap.record.bag import GRID_TOPIC, SCAN_TOPIC, BagError, read_bag
from localmap.replay import Player, PlayOptions
from mapper_service.config import PRESETS

PROG = "localmap replay"

# Like the scanner's: a replay stands in for it, under the same LOCALMAP_* settings.
OPTIONS = (Option("prefix", str, DEFAULT_PREFIX, "key prefix"), *ros2_options("scan"))


def _rate(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not 0 < v < float("inf"):
        msg = f"{text!r} is not a positive speed factor"
        raise argparse.ArgumentTypeError(msg)
    return v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Republish a recording's laser scans on Zenoh at the recorded pace "
        "(Scan v1 on <prefix>/scan, and the LaserScan on the bridge key), e.g. to run the "
        "mapper on it.",
    )
    p.add_argument("bag", type=Path, metavar="IN.mcap", help="an MCAP recording (ros2 profile)")
    p.add_argument(
        "--rate", type=_rate, default=1.0, metavar="X", help="speed factor (default 1.0)"
    )
    p.add_argument("--loop", action="store_true", help="start again at the end, until Ctrl-C")
    p.add_argument(
        "--grids",
        action="store_true",
        help="also replay the recorded grids (on <prefix>/grid and local_map)",
    )
    p.add_argument(
        "--values",
        choices=sorted(PRESETS),
        default="default",
        help="which cell-value preset replayed grids declare (default: default)",
    )
    p.add_argument(
        "--wait",
        action="store_true",
        help="wait until something subscribes to <prefix>/scan before playing",
    )
    p.add_argument(
        "--scan-topic",
        default=SCAN_TOPIC,
        metavar="TOPIC",
        help=f"recorded topic of the scans (default {SCAN_TOPIC})",
    )
    p.add_argument(
        "--grid-topic",
        default=GRID_TOPIC,
        metavar="TOPIC",
        help=f"recorded topic of the grids (default {GRID_TOPIC})",
    )
    add_options(p, OPTIONS)
    add_zenoh_arguments(p)
    return p


def _check_readable(path: Path) -> str | None:
    """A one-line reason if ``path`` cannot be replayed at all."""
    try:
        with path.open("rb") as f:
            for _ in read_bag(f):
                return None
    except OSError as e:
        return f"cannot read {path}: {e.strerror}"
    except BagError as e:
        if e.messages == 0:
            return f"{path}: {e.reason}; nothing to replay"
        return None
    return f"{path} holds no messages; nothing to replay"


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    ns = parser.parse_args(argv)
    try:
        values = resolve(ns, OPTIONS, section="replay")
        keys = Keys(values["prefix"])
    except (SettingsError, ValueError) as e:
        parser.exit(2, f"{PROG}: error: {e}\n")
    setup_logging("info", "replay")
    path: Path = ns.bag
    reason = _check_readable(path)
    if reason is not None:
        print(f"{PROG}: error: {reason}", file=sys.stderr)
        return 1
    options = PlayOptions(
        rate=ns.rate,
        grids=ns.grids,
        ros2=not values["no_ros2"],
        ros2_namespace=values["ros2_namespace"],
        scan_topic=ns.scan_topic,
        grid_topic=ns.grid_topic,
        values=PRESETS[ns.values],
    )
    try:
        session = open_session(zenoh_options(ns))
    except ZenohConfigError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    stop = stop_on_signals()
    player = Player(session, keys, options)
    damaged: BagError | None = None
    start = time.monotonic()
    try:
        player.open()
        print(
            f"replay ready: {path} -> {', '.join(player.keys_out)} at {ns.rate:g}x",
            file=sys.stderr,
            flush=True,
        )
        if ns.wait and not player.wait_for_subscriber(stop):
            return 0
        damaged = _play(player, path, stop, loop=ns.loop)
    finally:
        player.close()
        with contextlib.suppress(Exception):
            session.close()
    parts = [f"{player.sent['scan']} scans"]
    if ns.grids:
        parts.append(f"{player.sent['grid']} grids")
    skipped = sum(player.skipped.values())
    if skipped:
        parts.append(f"{skipped} skipped")
    print(f"replayed {', '.join(parts)} in {time.monotonic() - start:.1f} s", flush=True)
    if damaged is not None:
        print(
            f"{PROG}: warning: {path} is damaged after {damaged.messages} messages "
            f"({damaged.reason}); replayed the readable part",
            file=sys.stderr,
            flush=True,
        )
        return 1
    return 0


def _play(player: Player, path: Path, stop: threading.Event, *, loop: bool) -> BagError | None:
    """Play the file once, or until ``stop`` with ``loop``; the damage found, if any."""
    damaged: BagError | None = None
    while not stop.is_set():
        before = sum(player.sent.values())
        try:
            with path.open("rb") as f:
                player.play(read_bag(f, player.topics), stop)
        except BagError as e:
            damaged = e
        except OSError as e:
            damaged = BagError(f"cannot read it: {e.strerror}", messages=0)
        if not loop or sum(player.sent.values()) == before:  # nothing (more) to play
            break
    return damaged


if __name__ == "__main__":
    sys.exit(main())
