"""``localmap record out.mcap``: record the scans and grids on the network until Ctrl-C.

A progress line (messages, file size, duration) is redrawn on a terminal and printed once a
second otherwise. Ctrl-C or SIGTERM finishes the file cleanly (summary and footer). An existing
file is kept unless ``--force``. Errors exit 1 with a one-line reason; bad flags exit 2.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import IO

from common.keys import DEFAULT_PREFIX, Keys
from common.lifecycle import setup_logging, stop_on_signals
from common.settings import Option, SettingsError, add_options, positive, resolve
from common.zenoh_setup import ZenohConfigError, add_zenoh_arguments, open_session, zenoh_options
from localmap.record import Recorder
from localmap.record.bag import GRID_TOPIC, SCAN_TOPIC, BagWriter

PROG = "localmap record"
FLUSH_EVERY = 1.0  # s between closed chunks: what a killed recorder can lose at most
OPTIONS = (Option("prefix", str, DEFAULT_PREFIX, "key prefix"),)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Record the scans and grids on the network into an MCAP file (ros2 "
        f"profile: {SCAN_TOPIC} sensor_msgs/msg/LaserScan, {GRID_TOPIC} "
        "nav_msgs/msg/OccupancyGrid) until Ctrl-C. ros2 bag play, Foxglove and rosbags open it.",
    )
    p.add_argument("out", type=Path, metavar="OUT.mcap", help="the file to write")
    p.add_argument("-f", "--force", action="store_true", help="overwrite OUT if it exists")
    p.add_argument(
        "--duration", type=positive, default=None, metavar="S", help="stop after S seconds"
    )
    add_options(p, OPTIONS)
    add_zenoh_arguments(p)
    return p


def _size(n: int) -> str:
    return f"{n / 1e6:.1f} MB" if n >= 100_000 else f"{n / 1e3:.1f} kB"


def _progress(w: BagWriter, elapsed: float) -> str:
    return (
        f"{w.counts[SCAN_TOPIC]} scans, {w.counts[GRID_TOPIC]} grids, "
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


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    ns = parser.parse_args(argv)
    try:
        keys = Keys(resolve(ns, OPTIONS, section="record")["prefix"])
    except (SettingsError, ValueError) as e:
        parser.exit(2, f"{PROG}: error: {e}\n")
    setup_logging("info", "record")
    out: Path = ns.out
    if out.is_dir():
        print(f"{PROG}: error: {out} is a directory", file=sys.stderr)
        return 1
    try:
        session = open_session(zenoh_options(ns))
    except ZenohConfigError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    try:
        stream = _open(out, ns.force)
    except OSError as e:
        session.close()
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    stop = stop_on_signals()
    tty = sys.stderr.isatty()
    start = time.monotonic()
    failure = None
    try:
        writer = BagWriter(stream)
        recorder = Recorder(session, keys, writer)
        try:
            recorder.open()
            print(
                f"recording {keys.scan} and {keys.grid} into {out} (Ctrl-C to stop)",
                file=sys.stderr,
                flush=True,
            )
            start = time.monotonic()
            _loop(recorder, stop, start=start, duration=ns.duration, tty=tty)
        except OSError as e:
            failure = f"writing {out}: {e.strerror or e}"
        finally:
            recorder.close()
            with contextlib.suppress(Exception):
                session.close()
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
        summary = f"wrote {out}: {_progress(writer, time.monotonic() - start)}{extra}"
    finally:
        try:
            stream.close()
        except OSError as e:
            failure = failure or f"writing {out}: {e.strerror or e}"
    if failure is not None:
        print(f"{PROG}: error: {failure}", file=sys.stderr)
        return 1
    print(summary, flush=True)
    return 0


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
