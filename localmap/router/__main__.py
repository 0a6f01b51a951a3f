"""``localmap router``: a Zenoh router (default listen tcp/127.0.0.1:7447; ``-l`` to expose)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from common.lifecycle import stop_on_signals
from common.zenoh_setup import ZenohConfigError, add_zenoh_arguments, zenoh_options
from localmap.router import run_router


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="localmap router", description=__doc__)
    add_zenoh_arguments(p)
    ns = p.parse_args(argv)
    opts = zenoh_options(ns)
    if opts.mode not in (None, "router"):
        p.exit(2, f"{p.prog}: error: a router runs in router mode, not {opts.mode}\n")
    stop = stop_on_signals()
    try:
        run_router(opts, stop)
    except (ZenohConfigError, ValueError) as e:
        p.exit(2, f"{p.prog}: error: {e}\n")
    except Exception as e:  # zenoh.open: port in use, bad TLS files, ...
        p.exit(1, f"{p.prog}: error: {str(e).splitlines()[0] if str(e) else type(e).__name__}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
