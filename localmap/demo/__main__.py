"""``localmap demo``: an emulated scanner, the scanner service, the mapper and the live web
viewer, on loopback; prints the viewer's URL and opens a browser."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from common.cli import Command, Invocation, run
from common.settings import InvalidValue, choice, int_in, positive, tcp_port
from localmap.demo import DEFAULT_HTTP_PORT, DRIVE_MEMORY_S, model_lines, run_demo
from scanner_service.emulator.drive import DRIVES
from scanner_service.emulator.models import DEFAULT_MODEL, MODELS, model_named

LIST = ""  # --model with no name: list the models


def _model(text: str) -> str:
    if text == LIST:
        return LIST
    try:
        return model_named(text).name
    except ValueError as e:
        raise InvalidValue(str(e)) from None


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=positive, help="stop after this many seconds")
    p.add_argument(
        "--http-port",
        type=tcp_port,
        default=DEFAULT_HTTP_PORT,
        metavar="PORT",
        help=f"viewer port on 127.0.0.1 (default {DEFAULT_HTTP_PORT}; 0 = any free port)",
    )
    p.add_argument("--no-browser", action="store_true", help="do not open a web browser")
    p.add_argument(
        "--scanners",
        type=int_in(1, 2),
        default=1,
        metavar="N",
        help="1 (default), or 2: front and rear scanners fused into one map",
    )
    p.add_argument(
        "--drive",
        nargs="?",
        const="loop",
        type=choice(*DRIVES),
        metavar="PATTERN",
        help="the robot drives: " + ", ".join(DRIVES) + " (default with no PATTERN: loop), "
        f"with odometry, and the mapper remembers {DRIVE_MEMORY_S:g} s of what it saw",
    )
    p.add_argument(
        "--model",
        nargs="?",
        const=LIST,
        default=DEFAULT_MODEL,
        type=_model,
        metavar="MODEL",
        help=f"the Hokuyo to emulate (default {DEFAULT_MODEL}): " + ", ".join(MODELS) + "; "
        "an Ethernet model on loopback TCP; with no MODEL, list them and how each connects",
    )


COMMAND = Command(
    prog="localmap demo",
    description="Run an emulated Hokuyo, the scanner service, the mapper and the live web "
    "viewer on loopback; print the viewer's URL and open a browser.",
    section="demo",
    zenoh=False,
    arguments=_arguments,
)


def _demo(inv: Invocation) -> int:
    ns = inv.args
    if ns.model == LIST:
        print("\n".join(model_lines()))
        return 0
    return run_demo(
        inv.stop,
        ns.duration,
        http_port=ns.http_port,
        browser=not ns.no_browser,
        scanners=ns.scanners,
        drive=ns.drive,
        model=ns.model,
    )


def main(argv: Sequence[str] | None = None) -> int:
    return run(COMMAND, argv, _demo)


if __name__ == "__main__":
    sys.exit(main())
