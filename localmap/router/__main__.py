"""``localmap router``: a Zenoh router (default listen tcp/127.0.0.1:7447; ``-l`` to expose)."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from common.cli import Command, Failed, Invocation, run
from common.router import DEFAULT_LISTEN
from common.settings import SettingsError
from common.zenoh_setup import one_line
from localmap.router import run_router

COMMAND = Command(
    prog="localmap router",
    description="A Zenoh router in Python, for machines without zenohd. With no flags it "
    f"listens on {DEFAULT_LISTEN} only and scouts nothing; -l tcp/0.0.0.0:7447 exposes it to "
    "the network, -c FILE takes a zenohd-style config (TLS, access control).",
    section="router",
    zenoh_default=f"router, listening on {DEFAULT_LISTEN}",
)


def _route(inv: Invocation) -> int:
    opts = inv.zenoh_options
    if opts.mode not in (None, "router"):
        raise SettingsError(f"a router runs in router mode, not {opts.mode}")
    try:
        run_router(opts, inv.stop)
    except Exception as e:  # zenoh.open: port in use, bad TLS files, ...
        why = one_line(e)
        if "Address already in use" in why:
            listen = ", ".join(opts.listen) or DEFAULT_LISTEN
            why = f"{listen} is in use (another router? give -l with a free port)"
        raise Failed(why) from None
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run(COMMAND, argv, _route)


if __name__ == "__main__":
    sys.exit(main())
