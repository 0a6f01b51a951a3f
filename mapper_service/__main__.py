"""``python -m mapper_service``: the only place that parses arguments."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from common.lifecycle import setup_logging, stop_on_signals
from common.settings import SettingsError, add_options, resolve
from common.zenoh_setup import ZenohConfigError, add_zenoh_arguments, open_session, zenoh_options
from mapper_service.config import OPTIONS, settings_from
from mapper_service.service import MapperService


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="localmap-mapper",
        description="Turn each laser scan on Zenoh into a local occupancy grid, and publish it.",
    )
    add_options(p, OPTIONS)
    add_zenoh_arguments(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    ns = parser.parse_args(argv)
    try:
        values = resolve(ns, OPTIONS, section="mapper")
        settings = settings_from(values)
        setup_logging(str(values["log_level"]), "mapper")
        session = open_session(zenoh_options(ns))
    except (SettingsError, ZenohConfigError, ValueError) as e:
        parser.exit(2, f"{parser.prog}: error: {e}\n")
    stop = stop_on_signals()
    try:
        MapperService(settings, session).run(stop)
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
