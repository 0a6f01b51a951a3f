"""``localmap demo``: an emulated scanner, the scanner service, the mapper and the live web
viewer, on loopback; prints the viewer's URL and opens a browser."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from common.settings import positive
from localmap.demo import DEFAULT_HTTP_PORT, run_demo


def _port(text: str) -> int:
    v = int(text)
    if not 0 <= v <= 65535:
        msg = f"{text} is not a TCP port (0..65535; 0 = any free port)"
        raise argparse.ArgumentTypeError(msg)
    return v


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="localmap demo",
        description="Run an emulated URG-04LX, the scanner service, the mapper and the live web "
        "viewer on loopback; print the viewer's URL and open a browser.",
    )
    p.add_argument("--duration", type=positive, help="stop after this many seconds")
    p.add_argument(
        "--http-port",
        type=_port,
        default=DEFAULT_HTTP_PORT,
        metavar="PORT",
        help=f"viewer port on 127.0.0.1 (default {DEFAULT_HTTP_PORT}; 0 = any free port)",
    )
    p.add_argument("--no-browser", action="store_true", help="do not open a web browser")
    ns = p.parse_args(argv)
    return run_demo(ns.duration, http_port=ns.http_port, browser=not ns.no_browser)


if __name__ == "__main__":
    sys.exit(main())
