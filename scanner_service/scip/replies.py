"""Typed, frozen replies produced by the parser, with their echo parsed once."""

from __future__ import annotations

import re
from dataclasses import InitVar, dataclass, field

import numpy as np
import numpy.typing as npt

from scanner_service.errors import CommandRefused
from scanner_service.scip import status_codes

# GD/GS/GE/HD/HE echo start, end and cluster; MD/MS/ME/ND/NE add the scan interval and the
# scan count (URG-04LX spec, GD/MD command formats; docs/scip.md §5).
_GET_ECHO = re.compile(r"(G[DSE]|H[DE])(\d{4})(\d{4})(\d{2})")
_STREAM_ECHO = re.compile(r"(M[DSE]|N[DE])(\d{4})(\d{4})(\d{2})(\d)(\d{2})")


MAX_ECHOES = 3  # the echoes a multi-echo step reports at most (urg_c's URG_MAX_ECHO)


@dataclass(frozen=True, slots=True)
class ScanParams:
    """What a GD/GS/MD/MS/ME command asked for, as its echo states it."""

    start: int
    end: int
    cluster: int  # as sent: 00 and 01 both mean one step per value
    interval: int | None = None  # streams only
    count: int | None = None  # streams only: requested in the ack, remaining in each scan

    @property
    def values(self) -> int:
        """Values per scan: ceil((end − start + 1) / cluster)."""
        return -(-(self.end - self.start + 1) // max(1, self.cluster))


@dataclass(frozen=True, slots=True)
class Echo:
    """An echo line, split into command, scan parameters and the host's ``;tag``."""

    body: str  # the echo without its tag
    command: str  # "MD", "VV", "SCIP2.0"...
    tag: str | None
    scan: ScanParams | None  # for a well-formed scan command's echo


def parse_echo(text: str) -> Echo:
    body, sep, tag = text.partition(";")
    command = body if body.startswith("SCIP") else body[:2]
    scan: ScanParams | None = None
    m = _STREAM_ECHO.fullmatch(body) or _GET_ECHO.fullmatch(body)
    if m is not None:
        scan = ScanParams(*(int(g) for g in m.groups()[1:]))
    return Echo(body, command, tag if sep else None, scan)


@dataclass(frozen=True, slots=True)
class Reply:
    """Any reply: the echoed command line and the two-character status.

    ``parsed`` is the echo taken apart, once: by the parser (which passes ``echo_parsed``), or
    here for a reply built by hand.
    """

    echo: str
    status: str
    echo_parsed: InitVar[Echo | None] = field(default=None, kw_only=True)
    parsed: Echo = field(init=False, repr=False, compare=False)

    def __post_init__(self, echo_parsed: Echo | None) -> None:
        object.__setattr__(self, "parsed", echo_parsed or parse_echo(self.echo))

    @property
    def command(self) -> str:
        """The command this answers (``"MD"``, ``"VV"``, ``"SCIP2.0"``...)."""
        return self.parsed.command

    @property
    def tag(self) -> str | None:
        """The ``;string`` the host attached to its command, echoed back."""
        return self.parsed.tag

    @property
    def ok(self) -> bool:
        return status_codes.is_ok(self.command, self.status)

    @property
    def meaning(self) -> str:
        return status_codes.meaning(self.command, self.status)

    @property
    def outcome(self) -> status_codes.Outcome:
        """For a mode command (CR, HS...): set, already so, not supported or refused."""
        return status_codes.outcome(self.command, self.status)

    def raise_for_status(self) -> None:
        """Raise :class:`CommandRefused` unless the status is a success for this command."""
        if not self.ok:
            raise CommandRefused(self.command, self.status, self.meaning)

    def _scan(self) -> ScanParams:
        if self.parsed.scan is None:
            msg = f"{self.echo!r} is not a scan command's echo"
            raise ValueError(msg)
        return self.parsed.scan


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
        return self._scan().count or 0


@dataclass(frozen=True, slots=True, eq=False)
class ScanReply(Reply):
    """A distance scan: GD/GS/GE (status 00) or one MD/MS/ME stream message (status 99).
    ``intensities`` (GE, ME) holds each value's intensity, unitless, as the device sent it.
    A multi-echo scan (HD/HE, ND/NE; docs/scip.md §5.5) also has ``echoes``: each step's up to
    :data:`MAX_ECHOES` distances in the order sent (``values`` is the first column), 0 where
    a step had fewer, and ``echo_intensities`` alike with HE/NE.

    ``arrival_ns`` is the host time, as given to :meth:`ReplyParser.feed`, of the bytes that
    completed the timestamp line: the closest the host gets to when the device sent it.
    """

    timestamp_ms: int = 0
    values: npt.NDArray[np.uint32] = field(default_factory=lambda: np.zeros(0, np.uint32))
    intensities: npt.NDArray[np.uint32] | None = None
    arrival_ns: int | None = None
    echoes: npt.NDArray[np.uint32] | None = None  # (steps, MAX_ECHOES)
    echo_intensities: npt.NDArray[np.uint32] | None = None

    @property
    def start_step(self) -> int:
        return self._scan().start

    @property
    def end_step(self) -> int:
        return self._scan().end

    @property
    def cluster(self) -> int:
        return max(1, self._scan().cluster)

    @property
    def remaining(self) -> int | None:
        """Scans still to come in this stream (None for GD/GS)."""
        return self._scan().count
