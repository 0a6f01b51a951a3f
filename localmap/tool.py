"""What the ``localmap`` tools share on top of the command shell (:mod:`common.cli`): how a
tool is declared, and for the servers (the web viewer, the Foxglove bridge) where they listen,
what they do at start, and the one line a server that cannot listen exits with."""

from __future__ import annotations

import argparse
import logging
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

import zenoh

from common.cli import PREFIX, Command, Failed
from common.door import Door, server_doors
from common.keys import Keys
from common.ledger import SeqLedger, StreamLedger
from common.messages import Grid, MessageError, decode_grid, peek_seq
from common.router import LOOPBACK
from common.settings import Option, bind_address, tcp_port

# The servers' ports, one each, so both run on one robot (8765 is also Foxglove's habit).
VIEWER_PORT = 8765
FOXGLOVE_PORT = 8766

log = logging.getLogger("localmap")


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
        bind_address,
        LOOPBACK,
        f"address to serve {what} on; 0.0.0.0 exposes it to the network",
        metavar="ADDR",
    )


def port_option(name: str, default: int, what: str, **more: Any) -> Option:
    """A server's TCP port setting (0 asks the kernel for a free one)."""
    return Option(name, tcp_port, default, f"{what} (0 = any free port)", metavar="PORT", **more)


def cannot_serve(bind: str, port: int, why: str, port_flag: str) -> Failed:
    """The failure of a server that cannot listen on ``bind:port``; a port in use (the OS's
    "Address already in use") says which flag picks another."""
    if "in use" in why:
        why = f"the port is in use (try {port_flag} 0, or another port)"
    return Failed(f"cannot serve on {bind}:{port}: {why}")


@dataclass(frozen=True, kw_only=True)
class Serving:
    """Where a server of a localmap stack listens (loopback unless told), and how long it
    waits at start for the mapper's latest grid."""

    bind: str = LOOPBACK
    port: int = 0  # 0: any free port
    get_timeout: float = 2.0


class _Numbered(Protocol):
    @property
    def seq(self) -> int: ...


_M = TypeVar("_M", bound=_Numbered)


class StackServer:
    """What the web viewer and the Foxglove bridge share: one localmap stack read from Zenoh
    (its session and prefix) and served on an address of their own. At start they ask the
    mapper's queryable for its latest grid, so a first client has a map at once even while
    the mapper has nothing new to publish. Every input passes its door
    (:func:`server_doors`) before it is read."""

    def __init__(
        self, session: zenoh.Session, keys: Keys, serving: Serving, *, max_cells: int
    ) -> None:
        self._session = session
        self.keys = keys
        self.serving = serving
        self.bind = serving.bind
        self.port = serving.port  # the port bound, once serving (0 asks for any)
        # What came in on each stream (Zenoh's threads write it, the status reads it).
        self._ledger = SeqLedger()
        self._ledger_lock = threading.Lock()
        self._doors = {what: Door(limit) for what, limit in server_doors(max_cells).items()}

    def streams(self) -> dict[str, StreamLedger]:
        """The loss ledger of what this server received, for its status."""
        with self._ledger_lock:
            return self._ledger.snapshot()

    def _take_first_grid(self, grid: Grid) -> bool:
        """Show the queryable's grid; True if it was taken (else refused, counted)."""
        raise NotImplementedError

    def _reject(self, kind: str, detail: str) -> None:
        """Count a message refused for ``kind`` and log it, rate-limited."""
        raise NotImplementedError

    def _take_grid(self, grid: Grid, kind: str = "grid") -> bool:
        """Serve a grid, or (``kind`` costmap) the mapper's costmap; False if refused."""
        raise NotImplementedError

    def _admitted(self, what: str, sample: zenoh.Sample, *, ledger: bool = True) -> bool:
        """Whether the sample passes its door (``what``'s); one refused is counted by kind
        (``grid:too_large``) and, with ``ledger``, in the loss ledger, unread."""
        door = self._doors[what]
        if (kind := door.refusal(size := len(sample.payload))) is None:
            return True
        if ledger:
            stream = self.keys.stream_of(str(sample.key_expr))
            with self._ledger_lock:
                self._ledger.received(stream, None)
                self._ledger.lost(stream, kind)
        self._reject(f"{what}:{kind}", door.detail(size, sample.key_expr))
        return False

    def _decoded(self, what: str, decode: Callable[[bytes], _M], sample: zenoh.Sample) -> _M | None:
        """The sample's message, or None for one refused at its door or bad (counted and
        logged by kind); either way in the loss ledger, under the sample's key."""
        if not self._admitted(what, sample):
            return None
        stream = self.keys.stream_of(str(sample.key_expr))
        payload = sample.payload.to_bytes()
        try:
            message = decode(payload)
        except MessageError as e:
            with self._ledger_lock:
                self._ledger.received(stream, peek_seq(payload))
                self._ledger.lost(stream, "malformed")
            self._reject(f"{what}:{e.kind}", e.detail)
            return None
        with self._ledger_lock:
            self._ledger.received(stream, message.seq)
        return message

    def _on_grid(self, sample: zenoh.Sample) -> None:
        if (grid := self._decoded("grid", decode_grid, sample)) is not None:
            self._take_grid(grid)

    def _on_costmap(self, sample: zenoh.Sample) -> None:
        if (grid := self._decoded("costmap", decode_grid, sample)) is not None:
            self._take_grid(grid, "costmap")

    def _fetch_latest(self) -> None:
        key = self.keys.grid
        try:
            for reply in self._session.get(key, timeout=self.serving.get_timeout):
                if reply.ok is None:
                    continue
                most = self._doors["grid"].limit.max_bytes
                if (size := len(reply.ok.payload)) > most:
                    self._reject("grid:too_large", f"{size} bytes from {key}'s queryable")
                    return
                grid = decode_grid(reply.ok.payload.to_bytes())
                if self._take_first_grid(grid):
                    log.info("got grid %d from the %s queryable", grid.seq, key)
                return
        except MessageError as e:
            self._reject(f"grid:{e.kind}", f"from the {key} queryable: {e.detail}")
        except Exception as e:  # a closing session; the subscription still delivers
            log.debug("grid query failed: %s", e)
