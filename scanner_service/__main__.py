"""``python -m scanner_service --port PORT``: the only place that parses arguments."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from common.cli import LOG_LEVEL, PREFIX, Command, Invocation, run
from common.keys import scanner_name
from common.ros2.options import ros2_options, ros2_output
from common.ros2.rmw_zenoh import ros_name
from common.settings import Option, SettingsError, int_in, positive
from scanner_service.scan import parse_codes
from scanner_service.service import ScannerService, ScannerSettings


def _name(text: str) -> str:
    return scanner_name(text) if text else ""


OPTIONS = (
    Option(
        "port",
        str,
        None,
        "scanner port: device, by-id link, pty or socket://host:port",
        flags=("-p", "--port"),
        metavar="URL",
    ),
    PREFIX,
    Option(
        "name",
        _name,
        "",
        "one of several scanners: publish on PREFIX/scan/NAME, report as scanner.NAME",
    ),
    Option("frame_id", str, "", "frame id of the scans: laser, or NAME_laser with --name"),
    Option(
        "no_echo_codes",
        parse_codes,
        "all",
        "URG error codes published as +inf (no echo); others become NaN",
        metavar="CODES",
    ),
    Option("cluster", int_in(1, 99), 1, "merge this many adjacent steps into one value"),
    Option("skip", int_in(0, 9), 0, "skip this many scans between transmitted scans"),
    # The URG-04LX's RS-232 rates (SCIP 2.0 SS command); over USB the value is ignored.
    Option(
        "baudrate", int_in(1200, 1_000_000, "bit/s"), 115200, "serial bit rate (ignored over USB)"
    ),
    Option("status_every", positive, 10.0, "seconds between one-line status logs", metavar="S"),
    *ros2_options("scan", node="localmap_scanner (localmap_scanner_NAME with --name)"),
    LOG_LEVEL,
)

COMMAND = Command(
    prog="localmap-scanner",
    description="Drive a Hokuyo URG-04LX over SCIP 2.0 and publish its scans on Zenoh.",
    section="scanner",
    options=OPTIONS,
)


def _serve(inv: Invocation) -> int:
    s = inv.settings
    if not s["port"]:
        raise SettingsError("no scanner port: give --port (or LOCALMAP_PORT)")
    name = s["name"]
    ros2 = ros2_output(s, node=f"localmap_scanner_{ros_name(name)}" if name else "localmap_scanner")
    settings = ScannerSettings(
        port=s["port"],
        prefix=inv.keys.prefix,
        name=name,
        frame_id=s["frame_id"] or (f"{name}_laser" if name else "laser"),
        no_echo_codes=s["no_echo_codes"],
        cluster=s["cluster"],
        skip=s["skip"],
        baudrate=s["baudrate"],
        status_every=s["status_every"],
        ros2=ros2.bridge,
        ros2_namespace=ros2.namespace,
        rmw_zenoh=ros2.rmw_zenoh,
    )
    ScannerService(settings, inv.session).run(inv.stop)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run(COMMAND, argv, _serve)


if __name__ == "__main__":
    sys.exit(main())
