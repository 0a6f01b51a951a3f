"""``localmap view``: the live web viewer for any localmap network."""

from __future__ import annotations

import errno
import sys
from collections.abc import Sequence

from common.cli import LOG_LEVEL, PREFIX, Command, Failed, Invocation, run
from common.settings import Option, tcp_port
from localmap.viewer.hosts import host_names
from localmap.viewer.server import Viewer
from localmap.viewer.server import run as serve

OPTIONS = (
    PREFIX,
    Option(
        "bind",
        str,
        "127.0.0.1",
        "address to serve the page on; 0.0.0.0 exposes it to the network",
        metavar="ADDR",
    ),
    Option("http_port", tcp_port, 8765, "HTTP port (0 = any free port)", metavar="PORT"),
    Option(
        "allow_host",
        host_names,
        "",
        "host names the page may be opened by, besides loopback names, the bound address and "
        "IP addresses (comma-separated, e.g. robot.local)",
        metavar="NAME",
    ),
    LOG_LEVEL,
)

COMMAND = Command(
    prog="localmap view",
    description="Serve a live view of the local map (grid, scan, status) to a web browser.",
    section="viewer",
    options=OPTIONS,
)


def _serve(inv: Invocation) -> int:
    bind, port = str(inv.settings["bind"]), int(inv.settings["http_port"])
    try:
        allow = tuple(inv.settings["allow_host"])
        viewer = Viewer(inv.session, inv.keys, bind=bind, port=port, allow_hosts=allow)
        serve(viewer, inv.stop)
    except OSError as e:
        if e.errno == errno.EADDRINUSE:
            why = "the port is in use (try --http-port 0, or another port)"
        else:
            why = e.strerror or str(e)
        raise Failed(f"cannot serve on {bind}:{port}: {why}") from None
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run(COMMAND, argv, _serve)


if __name__ == "__main__":
    sys.exit(main())
