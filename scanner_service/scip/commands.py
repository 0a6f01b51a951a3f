"""Command bytes for the host side. Only commands a URG-04LX supports are offered: no
intensity or multi-echo requests, which can wedge this model until it is power-cycled."""

from __future__ import annotations

import re

_TAG = re.compile(r"[A-Za-z0-9 ._+@]{0,16}")


def command(body: str, tag: str | None = None) -> bytes:
    """``body`` plus an optional ``;tag`` the device echoes back, terminated by LF."""
    if tag is not None:
        if not _TAG.fullmatch(tag):
            msg = f"tag {tag!r}: at most 16 of letters, digits, space and . _ + @"
            raise ValueError(msg)
        body = f"{body};{tag}"
    return body.encode("ascii") + b"\n"


def scan_params(start: int, end: int, cluster: int) -> str:
    if not (0 <= start <= end <= 9999):
        msg = f"steps {start}..{end} are not a valid range"
        raise ValueError(msg)
    if not 0 <= cluster <= 99:
        msg = f"cluster {cluster} is not 0..99"
        raise ValueError(msg)
    return f"{start:04d}{end:04d}{cluster:02d}"


def md(
    start: int,
    end: int,
    cluster: int = 1,
    interval: int = 0,
    scans: int = 0,
    *,
    two_char: bool = False,
    tag: str | None = None,
) -> bytes:
    """MD (3-char) or MS (2-char) stream request; ``scans=0`` streams until QT."""
    if not 0 <= interval <= 9:
        msg = f"scan interval {interval} is not 0..9"
        raise ValueError(msg)
    if not 0 <= scans <= 99:
        msg = f"scan count {scans} is not 0..99"
        raise ValueError(msg)
    name = "MS" if two_char else "MD"
    return command(f"{name}{scan_params(start, end, cluster)}{interval}{scans:02d}", tag)


def gd(start: int, end: int, cluster: int = 1, *, two_char: bool = False) -> bytes:
    """GD (3-char) or GS (2-char) single-scan request."""
    return command(("GS" if two_char else "GD") + scan_params(start, end, cluster))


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
