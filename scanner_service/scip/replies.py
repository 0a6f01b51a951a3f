"""Typed, frozen replies produced by the parser."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from scanner_service.errors import StatusError
from scanner_service.scip import status as _status


@dataclass(frozen=True, slots=True)
class Reply:
    """Any reply: the echoed command line and the two-character status."""

    echo: str
    status: str

    @property
    def command(self) -> str:
        """The command this answers (``"MD"``, ``"VV"``, ``"SCIP2.0"``...)."""
        body = self.echo.split(";", 1)[0]
        return body if body.startswith("SCIP") else body[:2]

    @property
    def tag(self) -> str | None:
        """The ``;string`` the host attached to its command, echoed back."""
        return self.echo.split(";", 1)[1] if ";" in self.echo else None

    @property
    def ok(self) -> bool:
        return _status.is_ok(self.command, self.status)

    @property
    def meaning(self) -> str:
        return _status.meaning(self.command, self.status)

    def raise_for_status(self) -> None:
        """Raise :class:`StatusError` unless the status is a success for this command."""
        if not self.ok:
            raise StatusError(self.command, self.status, self.meaning)


@dataclass(frozen=True, slots=True)
class StatusReply(Reply):
    """A reply that carries only a status (BM, QT, RS, TM0/TM2, SS, CR, errors...)."""


@dataclass(frozen=True, slots=True)
class InfoReply(Reply):
    """VV, PP or II: ``KEY:value`` lines, in order."""

    fields: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class TimeReply(Reply):
    """TM1: the device's 24-bit millisecond counter."""

    timestamp_ms: int = 0


@dataclass(frozen=True, slots=True)
class StreamAck(Reply):
    """The first reply to MD/MS: status 00 and no data; the echo holds the requested count."""

    @property
    def scans_requested(self) -> int:
        return _echo_int(self.echo, 13, 15)


@dataclass(frozen=True, slots=True, eq=False)
class ScanReply(Reply):
    """A distance scan: GD/GS (status 00) or one MD/MS/ME stream message (status 99)."""

    timestamp_ms: int = 0
    values: npt.NDArray[np.uint32] = field(default_factory=lambda: np.zeros(0, np.uint32))
    intensities: npt.NDArray[np.uint32] | None = None

    @property
    def start_step(self) -> int:
        return _echo_int(self.echo, 2, 6)

    @property
    def end_step(self) -> int:
        return _echo_int(self.echo, 6, 10)

    @property
    def cluster(self) -> int:
        return max(1, _echo_int(self.echo, 10, 12))

    @property
    def remaining(self) -> int | None:
        """Scans still to come in this stream (None for GD/GS)."""
        return _echo_int(self.echo, 13, 15) if self.command[:1] == "M" else None


def _echo_int(echo: str, a: int, b: int) -> int:
    return int(echo.split(";", 1)[0][a:b])
