"""``localmap replay IN``: put a recording's scans, its odometry (and with ``--grids`` its grids)
back on Zenoh at the recorded pace. IN is one of ours, or a bag that ROS 2 recorded: a rosbag2
directory, or one of its storage files (MCAP or sqlite3), see :mod:`localmap.replay.recording`.

Exit 0 after a full replay (or Ctrl-C). A damaged or truncated file is replayed up to the
damage, then a one-line warning says where it stopped, and the exit status is 1; a file with
nothing readable exits 1 at once. Bad flags exit 2.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from common.cli import PREFIX, Command, Failed, Invocation, run
from common.messages import PRESETS
from common.ros2.keys import ros2_namespace
from common.settings import Option
from localmap.record.bag import GRID_TOPIC, ODOM_TOPIC, SCAN_TOPIC, BagError
from localmap.replay import RATES, Player, PlayOptions, ScheduleError, rate_factor
from localmap.replay.recording import has_topic, read_recording

# Like the scanner's: a replay stands in for it, under the same LOCALMAP_* settings. The ROS 2
# bridge keys are opt-in: on a live robot, /scan and /local_map must not carry a second stream.
OPTIONS = (
    PREFIX,
    # Its own name (LOCALMAP_REPLAY_ROS2): LOCALMAP_ROS2 is the services' output mode.
    Option(
        "replay_ros2",
        str,
        False,
        "also publish the LaserScan (and with --grids the OccupancyGrid) on the ROS 2 bridge "
        "keys scan and local_map",
        flags=("--ros2",),
        flag=True,
    ),
    Option(
        "ros2_namespace",
        ros2_namespace,
        "",
        "with --ros2: the bridge keys become NS/scan and NS/local_map (as zenoh-bridge-ros2dds "
        "--namespace)",
        metavar="NS",
    ),
)


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "bag",
        type=Path,
        metavar="IN",
        help="a recording: an MCAP file (ours, or rosbag2's), a rosbag2 sqlite3 file (.db3), or "
        "a rosbag2 bag directory",
    )
    p.add_argument(
        "--rate",
        type=rate_factor,
        default=1.0,
        metavar="X",
        help=f"speed factor, {RATES[0]:g} to {RATES[1]:g} (default 1.0)",
    )
    p.add_argument("--loop", action="store_true", help="start again at the end, until Ctrl-C")
    p.add_argument(
        "--grids",
        action="store_true",
        help="also replay the recorded grids (on <prefix>/grid)",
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
    p.add_argument(
        "--odom-topic",
        default=ODOM_TOPIC,
        metavar="TOPIC",
        help=f"recorded topic of the odometry, nav_msgs/msg/Odometry (default {ODOM_TOPIC}); "
        "replayed on <prefix>/odom, with every stamp moved onto this clock",
    )


COMMAND = Command(
    prog="localmap replay",
    description="Republish a recording's laser scans and odometry on Zenoh at the recorded pace "
    "(Scan v1 on <prefix>/scan, Odometry v1 on <prefix>/odom; with --ros2 also the ROS 2 "
    "messages on the bridge keys), e.g. to run the mapper on it. Reads our recordings and "
    "rosbag2's bags (MCAP and sqlite3).",
    section="replay",
    options=OPTIONS,
    arguments=_arguments,
)


def _check_readable(path: Path) -> str | None:
    """A one-line reason if ``path`` cannot be replayed at all."""
    try:
        for _ in read_recording(path):
            return None
    except OSError as e:
        return f"cannot read {path}: {e.strerror}"
    except BagError as e:
        if e.messages == 0:
            return f"{path}: {e.reason}; nothing to replay"
        return None
    return f"{path} holds no messages; nothing to replay"


def _replay(inv: Invocation) -> int:
    ns, values, keys = inv.args, inv.settings, inv.keys
    path: Path = ns.bag
    reason = _check_readable(path)
    if reason is not None:
        raise Failed(reason)
    odometry = has_topic(path, ns.odom_topic)
    if not odometry:
        print(
            f"no odometry on {ns.odom_topic} in {path}: replaying the scans only, with their "
            "recorded stamps",
            file=sys.stderr,
            flush=True,
        )
    options = PlayOptions(
        rate=ns.rate,
        grids=ns.grids,
        ros2=bool(values["replay_ros2"]),
        ros2_namespace=values["ros2_namespace"],
        scan_topic=ns.scan_topic,
        grid_topic=ns.grid_topic,
        odom_topic=ns.odom_topic,
        odometry=odometry,
        values=PRESETS[ns.values],
    )
    stop = inv.stop
    player = Player(inv.session, keys, options)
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
        inv.close()
    parts = [f"{player.sent['scan']} scans"]
    if odometry:
        parts.append(f"{player.sent['odometry']} odometry")
    if ns.grids:
        parts.append(f"{player.sent['grid']} grids")
        if player.sent["costmap"]:
            parts.append(f"{player.sent['costmap']} costmaps")
    skipped = sum(player.skipped.values())
    if skipped:
        parts.append(f"{skipped} skipped")
    behind = (
        f" ({player.behind_s:.1f} s behind the recorded pace)" if player.behind_s >= 0.05 else ""
    )
    print(f"replayed {', '.join(parts)} in {time.monotonic() - start:.1f} s{behind}", flush=True)
    if damaged is not None:
        raise Failed(
            f"{path} is damaged after {damaged.messages} messages "
            f"({damaged.reason}); replayed the readable part"
        )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run(COMMAND, argv, _replay)


def _play(player: Player, path: Path, stop: threading.Event, *, loop: bool) -> BagError | None:
    """Play the file once, or until ``stop`` with ``loop``; the damage found, if any."""
    damaged: BagError | None = None
    while not stop.is_set():
        before = sum(player.sent.values())
        try:
            player.play(read_recording(path, player.topics), stop)
        except BagError as e:
            damaged = e
        except ScheduleError as e:
            damaged = BagError(e.reason, messages=e.messages)
        except OSError as e:
            damaged = BagError(f"cannot read it: {e.strerror}", messages=0)
        if not loop or sum(player.sent.values()) == before:  # nothing (more) to play
            break
    return damaged


if __name__ == "__main__":
    sys.exit(main())
