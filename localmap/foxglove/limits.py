"""What one client of ``localmap foxglove`` may cost: the front's limits and their defaults,
declared once (``__main__``'s options take their defaults from here; no SDK needed)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["FOXGLOVE_ORIGINS", "MIB", "FrontLimits"]

MIB = 1 << 20
MAX_CLIENTS = 16
HANDSHAKE_TIMEOUT = 5.0  # s from accept to the SDK's answer
SEND_BUFFER = MIB  # bytes queued per client (two default grids, with scans)
SEND_STALL = 10.0  # s a client may take nothing that waits for it before it is let go
SUB_RATE = 10.0  # (un)subscriptions a second per client, sustained
SUB_BURST = 50  # and at once
# s a client may hold no subscription before a new client, at the cap, may take its place
IDLE_GRACE = 5.0
# The Foxglove web app's origin, the one allowed by default (docs/foxglove.md).
FOXGLOVE_ORIGINS = ("https://app.foxglove.dev",)


@dataclass(frozen=True, slots=True)
class FrontLimits:
    max_clients: int = MAX_CLIENTS
    handshake_timeout: float = HANDSHAKE_TIMEOUT
    send_buffer: int = SEND_BUFFER  # bytes
    sub_rate: float = SUB_RATE
    sub_burst: int = SUB_BURST
    send_stall: float = SEND_STALL
    idle_grace: float = IDLE_GRACE


DEFAULTS = FrontLimits()
