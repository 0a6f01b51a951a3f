"""``localmap demo``: emulator + scanner service + live scan figures."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from localmap.demo import run_demo


def _positive(text: str) -> float:
    v = float(text)
    if not v > 0:
        msg = f"{text} is not a positive number of seconds"
        raise argparse.ArgumentTypeError(msg)
    return v


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="localmap-demo", description=__doc__)
    p.add_argument("--duration", type=_positive, help="stop after this many seconds")
    ns = p.parse_args(argv)
    return run_demo(ns.duration)


if __name__ == "__main__":
    sys.exit(main())
