"""Device-side reply bytes, used by the emulator: the parser's inverse."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import numpy.typing as npt

from scanner_service.scip.encoding import encode_array, encode_int, with_checksum

BLOCK = 64  # data characters per line


def encode_status_reply(echo: str, status: str) -> bytes:
    return echo.encode("ascii") + b"\n" + with_checksum(status.encode("ascii")) + b"\n\n"


def encode_info_reply(echo: str, status: str, fields: Mapping[str, str]) -> bytes:
    out = bytearray(echo.encode("ascii") + b"\n" + with_checksum(status.encode("ascii")) + b"\n")
    for key, value in fields.items():
        body = f"{key}:{value}".encode("latin-1")
        out += body + b";" + with_checksum(body)[-1:] + b"\n"
    out += b"\n"
    return bytes(out)


def encode_time_reply(echo: str, status: str, timestamp_ms: int) -> bytes:
    head = echo.encode("ascii") + b"\n" + with_checksum(status.encode("ascii")) + b"\n"
    return head + with_checksum(encode_int(timestamp_ms & 0xFFFFFF, 4)) + b"\n\n"


def encode_scan_reply(
    echo: str,
    status: str,
    timestamp_ms: int,
    values: npt.ArrayLike,
    width: int = 3,
    *,
    intensities: npt.ArrayLike | None = None,
) -> bytes:
    """A scan reply: echo, status, timestamp, then the values cut into 64-char lines. With
    ``intensities`` (ME, GE) each step is its distance then its intensity (docs/scip.md §5.4)."""
    if intensities is not None:
        values = np.column_stack((np.asarray(values), np.asarray(intensities))).ravel()
    data = encode_array(values, width)
    out = bytearray(echo.encode("ascii") + b"\n" + with_checksum(status.encode("ascii")) + b"\n")
    out += with_checksum(encode_int(timestamp_ms & 0xFFFFFF, 4)) + b"\n"
    for i in range(0, len(data), BLOCK):
        out += with_checksum(data[i : i + BLOCK]) + b"\n"
    out += b"\n"
    return bytes(out)
