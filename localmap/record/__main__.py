"""``localmap record out.mcap``: record the scans, grids and odometry on the network until
Ctrl-C.

A progress line (messages, file size, duration) is redrawn on a terminal and printed once a
second otherwise. The summary line counts what was rejected (not a valid message), what was
dropped (the queue to the file is bounded: when messages come faster than it takes them, the
oldest waiting grids go first) and what never came (gaps in each stream's seq numbers: lost on
the way, or before its publisher could send it). Ctrl-C or SIGTERM finishes the file cleanly
(summary and footer). An existing file is kept unless ``--force``. Errors exit 1 with a
one-line reason; bad flags exit 2.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import IO

from common.cli import PREFIX, Command, Failed, Invocation, run
from common.settings import positive
from localmap.record import NAMESPACE_OPTION, Recorder
from localmap.record.bag import COSTMAP_TOPIC, GRID_TOPIC, ODOM_TOPIC, SCAN_TOPIC, BagWriter

FLUSH_EVERY = 1.0  # s between closed chunks: what a killed recorder can lose at most


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("out", type=Path, metavar="OUT.mcap", help="the file to write")
    p.add_argument("-f", "--force", action="store_true", help="overwrite OUT if it exists")
    p.add_argument(
        "--duration", type=positive, default=None, metavar="S", help="stop after S seconds"
    )


COMMAND = Command(
    prog="localmap record",
    description="Record the scans, grids and odometry on the network into an MCAP file (ros2 "
    f"profile: {SCAN_TOPIC} sensor_msgs/msg/LaserScan, {GRID_TOPIC} "
    f"nav_msgs/msg/OccupancyGrid, {ODOM_TOPIC} nav_msgs/msg/Odometry) until Ctrl-C. ros2 bag "
    "play, Foxglove and rosbags open it.",
    section="record",
    options=(PREFIX, NAMESPACE_OPTION),
    arguments=_arguments,
)


def _size(n: int) -> str:
    return f"{n / 1e6:.1f} MB" if n >= 100_000 else f"{n / 1e3:.1f} kB"


def _progress(w: BagWriter, elapsed: float) -> str:
    named = sorted(t for t in w.counts if t.startswith(SCAN_TOPIC + "/"))
    scans = "".join(f", {w.counts[t]} on {t}" for t in named)  # named scanners, by topic
    costmaps = f", {n} costmaps" if (n := w.counts[COSTMAP_TOPIC]) else ""
    odometry = f", {n} odometry" if (n := w.counts[ODOM_TOPIC]) else ""
    return (
        f"{w.counts[SCAN_TOPIC]} scans{scans}, {w.counts[GRID_TOPIC]} grids{costmaps}{odometry}, "
        f"{_size(w.file_bytes)}, {elapsed:.1f} s"
    )


def _open(path: Path, force: bool) -> IO[bytes]:
    try:
        return path.open("wb" if force else "xb")
    except FileExistsError:
        msg = f"{path} already exists (use --force to overwrite it)"
        raise OSError(msg) from None
    except OSError as e:
        msg = f"cannot write {path}: {e.strerror}"
        raise OSError(msg) from None


def _record(inv: Invocation) -> int:
    keys, ns = inv.keys, inv.args
    out: Path = ns.out
    if out.is_dir():
        raise Failed(f"{out} is a directory")
    try:
        stream = _open(out, ns.force)
    except OSError as e:
        raise Failed(str(e)) from None
    stop = inv.stop
    tty = sys.stderr.isatty()
    start = time.monotonic()
    failure = None
    try:
        # With --duration, waiting for a router counts against it; else wait as a service does.
        session = inv.open_session(wait=ns.duration)
        writer = BagWriter(stream)
        ns_ros = str(inv.settings["ros2_namespace"])
        recorder = Recorder(session, keys, writer, ros2_namespace=ns_ros)
        try:
            recorder.open()
            print(
                f"recording {keys.scan}, {keys.scan_all}, {keys.grid} and {keys.odom} into {out} "
                "(Ctrl-C to stop)",
                file=sys.stderr,
                flush=True,
            )
            start = time.monotonic()
            _loop(recorder, stop, start=start, duration=ns.duration, tty=tty)
        except OSError as e:
            failure = f"writing {out}: {e.strerror or e}"
        finally:
            recorder.close()
            inv.close()
        try:
            recorder.pump(0)  # what arrived before the subscribers went
            writer.close()
            os.fsync(stream.fileno())
        except OSError as e:
            failure = failure or f"writing {out}: {e.strerror or e}"
        if tty:
            sys.stderr.write("\n")
        rejected = sum(recorder.rejected.values())
        extra = f", {rejected} rejected" if rejected else ""
        if dropped := sum(recorder.dropped.values()):
            what = ", ".join(f"{n} on {t}" for t, n in sorted(recorder.dropped.items()))
            extra += f", {dropped} dropped (arriving faster than the file took them: {what})"
        if gaps := {k: v.gaps for k, v in sorted(recorder.streams().items()) if v.gaps}:
            what = ", ".join(f"{n} on {k}" for k, n in gaps.items())
            extra += f", {sum(gaps.values())} never came (gaps in the seq numbers: {what})"
        summary = f"wrote {out}: {_progress(writer, time.monotonic() - start)}{extra}"
        if failure is None and not any(writer.counts.values()):
            failure = (
                f"recorded nothing: no scan on {keys.scan} or {keys.scan_all} and no grid on "
                f"{keys.grid} "
                f"({inv.zenoh_options.describe()}); is the scanner running under prefix "
                f"{keys.prefix!r}? {out} holds an empty recording"
            )
    finally:
        try:
            stream.close()
        except OSError as e:
            failure = failure or f"writing {out}: {e.strerror or e}"
    if failure is not None:
        raise Failed(failure)
    print(summary, flush=True)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run(COMMAND, argv, _record)


def _loop(
    recorder: Recorder, stop: threading.Event, *, start: float, duration: float | None, tty: bool
) -> None:
    """Write what arrives until ``stop`` (or ``duration``), closing a chunk every second and
    showing the progress line."""
    writer = recorder.writer
    last_flush = last_progress = start
    every = 0.25 if tty else 1.0
    while not stop.is_set():
        if duration is not None and time.monotonic() - start >= duration:
            return
        recorder.pump(0.1)
        now = time.monotonic()
        if now - last_flush >= FLUSH_EVERY:
            writer.flush()
            last_flush = now
        if now - last_progress >= every:
            last_progress = now
            line = f"recording: {_progress(writer, now - start)}"
            sys.stderr.write(f"\r{line}\x1b[K" if tty else line + "\n")
            sys.stderr.flush()


if __name__ == "__main__":
    sys.exit(main())
