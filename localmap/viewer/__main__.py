"""``localmap view``: the live web viewer for any localmap network."""

from __future__ import annotations

import argparse
import errno
import sys
from collections.abc import Sequence

from common.keys import DEFAULT_PREFIX, Keys
from common.lifecycle import setup_logging
from common.settings import Option, SettingsError, add_options, resolve
from common.zenoh_setup import ZenohConfigError, add_zenoh_arguments, open_session, zenoh_options
from localmap.viewer.server import Viewer, run

PROG = "localmap view"


def _port(text: str) -> int:
    v = int(text)
    if not 0 <= v <= 65535:
        msg = f"{text} is not a TCP port (0..65535; 0 = any free port)"
        raise ValueError(msg)
    return v


OPTIONS = (
    Option("prefix", str, DEFAULT_PREFIX, "key prefix"),
    Option(
        "bind",
        str,
        "127.0.0.1",
        "address to serve the page on; 0.0.0.0 exposes it to the network",
        metavar="ADDR",
    ),
    Option("http_port", _port, 8765, "HTTP port (0 = any free port)", metavar="PORT"),
    Option("log_level", str, "info", "debug, info, warning or error"),
)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Serve a live view of the local map (grid, scan, status) to a web browser.",
    )
    add_options(p, OPTIONS)
    add_zenoh_arguments(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    ns = parser.parse_args(argv)
    try:
        values = resolve(ns, OPTIONS, section="viewer")
        keys = Keys(str(values["prefix"]))
        setup_logging(str(values["log_level"]), "viewer")
        session = open_session(zenoh_options(ns))
    except (SettingsError, ZenohConfigError, ValueError) as e:
        parser.exit(2, f"{parser.prog}: error: {e}\n")
    bind, port = str(values["bind"]), int(values["http_port"])
    try:
        run(Viewer(session, keys, bind=bind, port=port))
    except OSError as e:
        if e.errno == errno.EADDRINUSE:
            why = "the port is in use (try --http-port 0, or another port)"
        else:
            why = e.strerror or str(e)
        print(f"{PROG}: error: cannot serve on {bind}:{port}: {why}", file=sys.stderr)
        return 1
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
