"""``python -m scanner_service --port PORT``: the only place that parses arguments."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from common.keys import DEFAULT_PREFIX, Keys
from common.lifecycle import setup_logging, stop_on_signals
from common.ros2 import ros2_options
from common.settings import Option, SettingsError, add_options, positive, resolve
from common.zenoh_setup import ZenohConfigError, add_zenoh_arguments, open_session, zenoh_options
from scanner_service.scan import parse_codes
from scanner_service.service import ScannerService, ScannerSettings


def _range(lo: int, hi: int) -> type[int]:
    def check(text: str) -> int:
        v = int(text)
        if not lo <= v <= hi:
            msg = f"{v} is not in {lo}..{hi}"
            raise ValueError(msg)
        return v

    return check  # type: ignore[return-value]


OPTIONS = (
    Option(
        "port",
        str,
        None,
        "scanner port: device, by-id link, pty or socket://host:port",
        flags=("-p", "--port"),
        metavar="URL",
    ),
    Option("prefix", str, DEFAULT_PREFIX, "key prefix"),
    Option("frame_id", str, "laser", "frame id of the scans"),
    Option(
        "no_echo_codes",
        parse_codes,
        "all",
        "URG error codes published as +inf (no echo); others become NaN",
        metavar="CODES",
    ),
    Option("cluster", _range(1, 99), 1, "merge this many adjacent steps into one value"),
    Option("skip", _range(0, 9), 0, "skip this many scans between transmitted scans"),
    Option("baudrate", int, 115200, "serial bit rate (ignored over USB)"),
    Option("status_every", positive, 10.0, "seconds between one-line status logs", metavar="S"),
    *ros2_options("scan"),
    Option("log_level", str, "info", "debug, info, warning or error"),
)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="localmap-scanner",
        description="Drive a Hokuyo URG-04LX over SCIP 2.0 and publish its scans on Zenoh.",
    )
    add_options(p, OPTIONS)
    add_zenoh_arguments(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    ns = parser.parse_args(argv)
    try:
        s = resolve(ns, OPTIONS, section="scanner")
        if not s["port"]:
            raise SettingsError("no scanner port: give --port (or LOCALMAP_PORT)")
        codes = s["no_echo_codes"]
        settings = ScannerSettings(
            port=s["port"],
            prefix=Keys(s["prefix"]).prefix,
            frame_id=s["frame_id"],
            no_echo_codes=parse_codes(codes) if isinstance(codes, str) else codes,
            cluster=s["cluster"],
            skip=s["skip"],
            baudrate=s["baudrate"],
            status_every=s["status_every"],
            ros2=not s["no_ros2"],
            ros2_namespace=s["ros2_namespace"],
        )
        setup_logging(s["log_level"], "scanner")
        session = open_session(zenoh_options(ns))
    except (SettingsError, ZenohConfigError, ValueError) as e:
        parser.exit(2, f"{parser.prog}: error: {e}\n")
    stop = stop_on_signals()
    try:
        ScannerService(settings, session).run(stop)
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
