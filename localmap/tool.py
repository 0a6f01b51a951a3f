"""What the ``localmap`` tools share on top of the command shell (:mod:`common.cli`): how a
tool is declared, and the one line a server that cannot listen exits with."""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence

from common.cli import PREFIX, Command, Failed
from common.settings import Option


def tool(
    name: str,
    description: str,
    *,
    options: Sequence[Option] = (PREFIX,),
    arguments: Callable[[argparse.ArgumentParser], None] | None = None,
    section: str | None = None,
) -> Command:
    """``localmap NAME``: its settings under ``[NAME]`` in the settings file (or ``section``),
    ``--prefix`` unless ``options`` says otherwise, and the shared Zenoh flags."""
    return Command(
        prog=f"localmap {name}",
        description=description,
        section=section or name,
        options=options,
        arguments=arguments,
    )


def bind_option(what: str) -> Option:
    """``--bind ADDR`` (``LOCALMAP_BIND``) for a server: loopback unless told."""
    return Option(
        "bind",
        str,
        "127.0.0.1",
        f"address to serve {what} on; 0.0.0.0 exposes it to the network",
        metavar="ADDR",
    )


def cannot_serve(bind: str, port: int, why: str, port_flag: str) -> Failed:
    """The failure of a server that cannot listen on ``bind:port``; a port in use (the OS's
    "Address already in use") says which flag picks another."""
    if "in use" in why:
        why = f"the port is in use (try {port_flag} 0, or another port)"
    return Failed(f"cannot serve on {bind}:{port}: {why}")
