"""The SDK's own WebSocket server, behind the front: read-only, on a private loopback
address, with a short per-connection queue."""

from __future__ import annotations

import logging
import secrets
import sys
import threading

import foxglove
from foxglove.websocket import ServerListener, WebSocketServer

from common.keys import MAX_SCANNERS
from localmap.scanner_slots import MAX_CONFIGURED

__all__ = [
    "BACKLOG",
    "CONTROL_BURST",
    "CannotServe",
    "PrivateServer",
    "private_address",
    "start_server",
]

log = logging.getLogger("localmap.foxglove")

# Messages the SDK queues per client. Its control queue (advertisements, withdrawals, status)
# is the same size, and when it is full the SDK disconnects the client: so it must hold the
# largest burst the bridge makes, every scanner slot's channel withdrawn and another advertised
# at once (the mapper's scanners and MAX_SCANNERS others), and the banner. A burst of nine new
# scanners at once disconnected every client when it was 8 (found in CI). On the data side the
# queue fills only while the front is behind reading it (the front bounds each client's
# queue in bytes): at most BACKLOG messages per client, 18 MB of the default 300 x 300 grids.
CONTROL_BURST = 2 * (MAX_CONFIGURED + MAX_SCANNERS) + 1
BACKLOG = CONTROL_BURST + 7


def private_address() -> str:
    """Where the SDK's server listens: on Linux a random address of 127.0.0.0/8 (all of it is
    loopback), so a web page scanning 127.0.0.1's ports for a WebSocket without the front's
    Host and Origin checks does not find it; elsewhere 127.0.0.1."""
    if not sys.platform.startswith("linux"):
        return "127.0.0.1"
    a, b, c = (secrets.randbelow(254) + 1 for _ in range(3))
    return f"127.{a}.{b}.{c}"


def start_server(
    *,
    bind: str,
    port: int,
    name: str,
    context: foxglove.Context,
    listener: ServerListener | None = None,
    backlog: int = BACKLOG,
) -> WebSocketServer:
    """The SDK's WebSocket server on ``bind:port`` (0: a free port), read-only: no capability
    is advertised, so a client can subscribe and nothing else (no publishing, parameters or
    services). Raises RuntimeError when it cannot bind."""
    return foxglove.start_server(
        name=name,
        host=bind,
        port=port,
        capabilities=[],
        server_listener=listener,
        context=context,
        message_backlog_size=backlog,
    )


class CannotServe(RuntimeError):
    """The server could not bind its address (the SDK's reason as the message)."""


class PrivateServer:
    """The SDK's server on a private address, started again when its listener has died:
    the SDK ends its accept loop for good when the process runs out of descriptors (found
    on loopback: a local user can reach the private port too). Existing clients of the old
    one are dropped (the app reconnects through the front)."""

    def __init__(
        self, *, name: str, context: foxglove.Context, listener: ServerListener, backlog: int
    ) -> None:
        self._args = (name, context, listener, backlog)
        self._lock = threading.Lock()
        self.restarts = 0
        self.server, self.address = self._start()

    def _start(self) -> tuple[WebSocketServer, tuple[str, int]]:
        name, context, listener, backlog = self._args
        address = private_address()
        try:
            server = start_server(
                bind=address,
                port=0,
                name=name,
                context=context,
                listener=listener,
                backlog=backlog,
            )
        except RuntimeError as e:  # the SDK's "FoxgloveError: Failed to bind port: ..."
            raise CannotServe(str(e).removeprefix("FoxgloveError: ")) from None
        return server, (address, server.port)

    def restart(self, dead: tuple[str, int]) -> tuple[str, int]:
        """A new server in place of the one at ``dead`` (unless that is done already); its
        address. Raises CannotServe if it cannot start (still out of descriptors)."""
        with self._lock:
            if self.address != dead:
                return self.address
            old = self.server
            self.server, self.address = self._start()
            self.restarts += 1
        log.warning("the SDK's server stopped accepting; started a new one")
        threading.Thread(target=old.stop, name="foxglove-stop", daemon=True).start()
        return self.address

    def stop(self, wait: float) -> None:
        """Stop, waiting at most ``wait`` s (the front has dropped every client already)."""
        stopper = threading.Thread(target=self.server.stop, name="foxglove-stop", daemon=True)
        stopper.start()
        stopper.join(wait)
