"""``localmap snapshot``: write the latest local map as a PNG, or as a map_saver PGM + YAML."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from common.keys import DEFAULT_PREFIX, Keys
from common.settings import positive
from common.zenoh_setup import ZenohConfigError, add_zenoh_arguments, open_session, zenoh_options
from localmap.snapshot import NoGrid, fetch_grid, write_map_saver, write_png

PROG = "localmap snapshot"


def _scale(text: str) -> int:
    v = int(text)
    if not 1 <= v <= 64:
        msg = f"{text}: use 1 to 64 pixels per cell"
        raise argparse.ArgumentTypeError(msg)
    return v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Write the latest local map as a PNG in the viewer's palette, or as a ROS "
        "map_saver PGM + YAML pair.",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="PATH",
        help="output file (default map.png; with --pgm, map.pgm and map.yaml)",
    )
    p.add_argument(
        "--pgm", action="store_true", help="write a ROS map_saver PGM + YAML pair instead"
    )
    p.add_argument("--scale", type=_scale, default=1, help="PNG pixels per cell (default 1)")
    p.add_argument(
        "--timeout", type=positive, default=3.0, metavar="S", help="wait this long (default 3 s)"
    )
    p.add_argument(
        "--prefix", default=DEFAULT_PREFIX, help=f"key prefix (default {DEFAULT_PREFIX})"
    )
    add_zenoh_arguments(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    ns = parser.parse_args(argv)
    try:
        keys = Keys(ns.prefix)
        session = open_session(zenoh_options(ns))
    except (ZenohConfigError, ValueError) as e:
        parser.exit(2, f"{PROG}: error: {e}\n")
    out: Path = ns.out or Path("map.pgm" if ns.pgm else "map.png")
    try:
        grid = fetch_grid(session, keys, ns.timeout)
    except NoGrid as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    finally:
        session.close()
    try:
        written = write_map_saver(grid, out) if ns.pgm else (write_png(grid, out, ns.scale),)
    except OSError as e:
        print(f"{PROG}: error: cannot write {e.filename}: {e.strerror}", file=sys.stderr)
        return 1
    stale = " (stale: the mapper had no recent scan)" if grid.stale else ""
    files = " and ".join(str(p) for p in written)
    print(
        f"wrote {files}: grid {grid.seq}, {grid.width} x {grid.height} cells "
        f"of {grid.resolution:g} m{stale}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
