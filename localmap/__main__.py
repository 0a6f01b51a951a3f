"""``localmap <command> [options]``: one entry point for every localmap tool.

Each command keeps its own ``__main__`` (and its own argparse); this only dispatches, so
``localmap scanner --port …`` and ``python -m scanner_service --port …`` are the same program.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Sequence

COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("localmap.demo.__main__", "emulator + scanner + mapper + web viewer, on loopback"),
    "scanner": ("scanner_service.__main__", "the scanner service"),
    "mapper": ("mapper_service.__main__", "the mapper service"),
    "router": ("localmap.router.__main__", "a Zenoh router, for machines without zenohd"),
    "emulator": ("scanner_service.emulator.__main__", "the URG-04LX emulator on a pty"),
    "view": ("localmap.viewer.__main__", "the live web viewer (grid, scan, status)"),
    "snapshot": ("localmap.snapshot.__main__", "write the latest map as PNG or map_saver PGM"),
    "status": ("localmap.status.__main__", "every service on the network, on one screen"),
    "certs": ("localmap.certs.__main__", "the robot CA and TLS certificates (secured profile)"),
    "record": ("localmap.record.__main__", "record scans and grids into an MCAP file (ros2)"),
    "replay": ("localmap.replay.__main__", "republish a recording's scans at the recorded pace"),
    "foxglove": ("localmap.foxglove.__main__", "serve scan, map and frames to the Foxglove app"),
}


def _usage() -> str:
    width = max(len(c) for c in COMMANDS)
    rows = "\n".join(f"  {c:<{width}}  {h}" for c, (_, h) in COMMANDS.items())
    return f"usage: localmap <command> [options]\n\ncommands:\n{rows}\n"


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help", "help"):
        sys.stdout.write(_usage())
        return 0
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        sys.stderr.write(f"localmap: unknown command {name!r}; try 'localmap --help'\n")
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    entry: Callable[[Sequence[str]], int] = module.main
    sys.argv[0] = f"localmap {name}"
    return int(entry(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
