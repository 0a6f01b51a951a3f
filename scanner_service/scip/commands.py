"""Command bytes for the host side. ME (distances and intensities) is offered for the models
that have it; the driver never sends it to a URG-04LX, which it can wedge until power-cycled
(docs/scip.md §5.2, §5.4)."""

from __future__ import annotations

import re

_TAG = re.compile(r"[A-Za-z0-9 ._+@]{0,16}")
# Field widths of the GD/MD requests (URG-04LX spec, GD/MD command formats; docs/scip.md §5):
# steps are 4 decimal digits, the cluster and the scan count 2, the scan interval 1.
MAX_STEP = 9999
MAX_CLUSTER = 99
MAX_INTERVAL = 9
MAX_SCANS = 99
# CR: 00 the default speed, 01..10 ten slower levels, 99 back to the initial speed (URG-04LX
# spec, CR command; scip.md §5).
MAX_MOTOR_LEVEL = 10
MOTOR_RESET = 99


def check_range(what: str, value: int, high: int) -> int:
    """``value`` if it is in 0..``high``; otherwise a ``ValueError`` naming ``what``."""
    if not 0 <= value <= high:
        msg = f"{what} {value} is not 0..{high}"
        raise ValueError(msg)
    return value


def command(body: str, tag: str | None = None) -> bytes:
    """``body`` plus an optional ``;tag`` the device echoes back, terminated by LF."""
    if tag is not None:
        if not _TAG.fullmatch(tag):
            msg = f"tag {tag!r}: at most 16 of letters, digits, space and . _ + @"
            raise ValueError(msg)
        body = f"{body};{tag}"
    return body.encode("ascii") + b"\n"


def scan_params(start: int, end: int, cluster: int) -> str:
    if not (0 <= start <= end <= MAX_STEP):
        msg = f"steps {start}..{end} are not a valid range"
        raise ValueError(msg)
    check_range("cluster", cluster, MAX_CLUSTER)
    return f"{start:04d}{end:04d}{cluster:02d}"


def md(
    start: int,
    end: int,
    cluster: int = 1,
    interval: int = 0,
    scans: int = 0,
    *,
    two_char: bool = False,
    intensity: bool = False,
    multi_echo: bool = False,
    tag: str | None = None,
) -> bytes:
    """MD (3-char), MS (2-char) or, with ``intensity``, ME (3-char distance and intensity)
    stream request, ND/NE with ``multi_echo`` (every echo); ``scans=0`` streams until QT."""
    check_range("scan interval", interval, MAX_INTERVAL)
    check_range("scan count", scans, MAX_SCANS)
    if (intensity or multi_echo) and two_char:
        msg = "ME, ND and NE have 3-character values only"
        raise ValueError(msg)
    head = "N" if multi_echo else "M"
    name = head + ("E" if intensity else "S" if two_char else "D")
    return command(f"{name}{scan_params(start, end, cluster)}{interval}{scans:02d}", tag)


def gd(start: int, end: int, cluster: int = 1, *, two_char: bool = False) -> bytes:
    """GD (3-char) or GS (2-char) single-scan request."""
    return command(("GS" if two_char else "GD") + scan_params(start, end, cluster))


def cr(level: int) -> bytes:
    """CR: the motor speed level (00 default, 01..10 slower, 99 the initial speed)."""
    if level != MOTOR_RESET:
        check_range("motor speed level", level, MAX_MOTOR_LEVEL)
    return command(f"CR{level:02d}")


def hs(on: bool) -> bytes:
    """HS1 (high sensitivity) or HS0 (normal); URG-04LX firmware 3.2.00 and later."""
    return command(f"HS{int(on)}")


SCIP2 = command("SCIP2.0")
VV = command("VV")
PP = command("PP")
II = command("II")
BM = command("BM")
QT = command("QT")
RS = command("RS")
TM0 = command("TM0")
TM1 = command("TM1")
TM2 = command("TM2")
