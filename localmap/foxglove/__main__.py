"""``localmap foxglove``: serve the live scan, map and frames to the Foxglove app."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from common.cli import LOG_LEVEL, PREFIX, Command, Failed, Invocation, run
from common.settings import Option, SettingsError, non_negative, tcp_port

# Not the web viewer's 8765 (also Foxglove's habitual port): both run on one robot.
DEFAULT_PORT = 8766
NO_SDK = "the Foxglove SDK is not installed: pip install 'localmap[foxglove]'"

OPTIONS = (
    PREFIX,
    Option(
        "bind",
        str,
        "127.0.0.1",
        "address to serve on; 0.0.0.0 exposes it to the network",
        metavar="ADDR",
    ),
    # Named apart from the scanner's serial --port (LOCALMAP_PORT, a top-level "port" key).
    Option(
        "foxglove_port",
        tcp_port,
        DEFAULT_PORT,
        "WebSocket port (0 = any free port)",
        flags=("--port", "--foxglove-port"),
        metavar="PORT",
    ),
    Option(
        "grid_rate",
        non_negative,
        0.0,
        "send at most this many grids a second, the newest each time (0 = every grid: "
        "10 Hz, 450 kB each for the default 300 x 300 grid)",
        metavar="HZ",
    ),
    LOG_LEVEL,
)

COMMAND = Command(
    prog="localmap foxglove",
    description="Serve the live scan, map and frames over the Foxglove WebSocket protocol, "
    "for the Foxglove app (no ROS needed).",
    section="foxglove",
    options=OPTIONS,
)


def _serve(inv: Invocation) -> int:
    try:  # the SDK is an optional extra: imported only when the command runs
        from localmap.foxglove.bridge import (  # noqa: PLC0415
            CannotServe,
            FoxgloveBridge,
            FoxgloveServing,
        )
    except ImportError as e:
        if (e.name or "").split(".")[0] == "foxglove":
            raise SettingsError(NO_SDK) from None
        raise
    bind, port = str(inv.settings["bind"]), int(inv.settings["foxglove_port"])
    rate = float(inv.settings["grid_rate"])
    serving = FoxgloveServing(bind=bind, port=port, grid_rate=rate)
    bridge = FoxgloveBridge(inv.session, inv.keys, serving)
    try:
        bridge.run(inv.stop)
    except CannotServe as e:
        why = str(e)
        if "in use" in why:
            why = "the port is in use (try --port 0, or another port)"
        raise Failed(f"cannot serve on {bind}:{port}: {why}") from None
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run(COMMAND, argv, _serve)


if __name__ == "__main__":
    sys.exit(main())
