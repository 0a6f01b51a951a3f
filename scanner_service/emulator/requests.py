"""The host's side of the conversation, parsed: command lines cut from the byte stream, and the
GD/GS/MD/MS parameters with the status code that refuses each kind of bad one (docs/scip.md
§5). Pure functions and plain records: the device (:mod:`.device`) decides what to answer."""

from __future__ import annotations

from dataclasses import dataclass

from scanner_service.emulator.world import STEPS

LAST_STEP = STEPS - 1  # 768, at +135°

# The SCIP 2.0 commands the device answers, each by its method of ScipDevice (GS is GD with
# 2-character values, GE with intensities, HD/HE with every echo; MS, ME, ND and NE likewise
# MD); any other command, or one
# the model lacks (models.py), gets status 0E.
HANDLERS = {
    "VV": "_vv",
    "PP": "_pp",
    "II": "_ii",
    "BM": "_bm",
    "QT": "_qt",
    "RS": "_rs",
    "TM": "_tm_cmd",
    "SS": "_ss",
    "CR": "_cr",
    "HS": "_hs_cmd",
    "GD": "_gd",
    "GS": "_gd",
    "MD": "_md",
    "MS": "_md",
    "GE": "_gd",
    "ME": "_md",
    "HD": "_gd",
    "HE": "_gd",
    "ND": "_md",
    "NE": "_md",
}


class LineSplitter:
    """Cuts host bytes into command lines at LF, CR or CR LF (the host may use any)."""

    MAX_LINE = 1024  # a runaway line is cut, as a small device buffer would

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[bytes]:
        """Complete lines in ``data`` (without terminators); keeps the rest for later.

        CR and LF both end a line and empty lines are dropped, so CR LF is one terminator."""
        lines: list[bytes] = []
        for b in data:
            if b in (0x0A, 0x0D):
                if self._buf:
                    lines.append(bytes(self._buf))
                self._buf.clear()
            elif len(self._buf) < self.MAX_LINE:
                self._buf.append(b)
        return lines


@dataclass(frozen=True, slots=True)
class Request:
    """Parsed GD/GS/GE/MD/MS/ME parameters."""

    head: str
    start: int
    end: int
    cluster: int
    interval: int = 0
    scans: int = 0

    @property
    def width(self) -> int:
        return 2 if self.head[1] == "S" else 3

    @property
    def intensity(self) -> bool:
        """GE, ME, HE, NE: each step's intensity after its distance (docs/scip.md §5.4)."""
        return self.head[1] == "E"

    @property
    def multi_echo(self) -> bool:
        """HD/HE, ND/NE: each step's further echoes after an ``&`` (docs/scip.md §5.5)."""
        return self.head[0] in "HN"


@dataclass(slots=True)
class Stream:
    req: Request
    params: str  # start, end, cluster and interval as sent (11 characters)
    tag: str  # ";tag" as sent, or ""
    remaining: int
    next_scan: int

    def echo(self) -> str:
        """The echo of each scan: the request with the REMAINING count (00 stays 00)."""
        return f"{self.req.head}{self.params}{self.remaining:02d}{self.tag}"


@dataclass(frozen=True, slots=True)
class PendingScan:
    req: Request
    echo: str
    scan: int


def all_digits(s: str) -> bool:
    return s.isascii() and s.isdigit()


def parse_request(head: str, params: str, n: int, last_step: int = LAST_STEP) -> Request | str:
    """GD/GS (``n`` = 10) or MD/MS (13) parameters, or the status code that refuses them."""
    if len(params) != n:
        return "0C" if len(params) < n else "0F"
    fields = [params[0:4], params[4:8], params[8:10], params[10:11], params[11:13]]
    for code, f in zip(("01", "02", "03", "06", "07"), fields, strict=True):
        if f and not all_digits(f):
            return code
    start, end = int(fields[0]), int(fields[1])
    if end > last_step:
        return "04"
    if end < start:
        return "05"
    cluster = max(1, int(fields[2]))
    if n == 10:
        return Request(head, start, end, cluster)
    return Request(head, start, end, cluster, int(fields[3]), int(fields[4]))
