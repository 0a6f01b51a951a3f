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
    ``intensities`` (ME, GE) each step is its distance then its intensity (docs/scip.md §5.4).
    2-D ``values`` (steps × echoes, -1 where a step has no more) make multi-echo data
    (HD/HE/ND/NE, §5.5): each further echo after an ``&``."""
    v = np.asarray(values)
    if v.ndim == 2:
        data = _multi_echo(v, None if intensities is None else np.asarray(intensities))
    elif intensities is not None:
        data = encode_array(np.column_stack((v, np.asarray(intensities))).ravel(), width)
    else:
        data = encode_array(v, width)
    out = bytearray(echo.encode("ascii") + b"\n" + with_checksum(status.encode("ascii")) + b"\n")
    out += with_checksum(encode_int(timestamp_ms & 0xFFFFFF, 4)) + b"\n"
    for i in range(0, len(data), BLOCK):
        out += with_checksum(data[i : i + BLOCK]) + b"\n"
    out += b"\n"
    return bytes(out)


def _multi_echo(values: npt.NDArray[np.int64], intensities: npt.NDArray[np.int64] | None) -> bytes:
    """Each step's echoes (columns; -1: none), the first bare, the others after an ``&``."""
    present = values >= 0
    present[:, 0] = True
    parts = [np.where(present, values, 0)[..., None]]
    if intensities is not None:
        parts.append(np.where(present, intensities, 0)[..., None])
    body = np.frombuffer(encode_array(np.concatenate(parts, axis=2).ravel(), 3), np.uint8)
    tokens = body.reshape(*values.shape, -1)
    amp = np.full((*values.shape, 1), ord("&"), np.uint8)
    tokens = np.concatenate((amp, tokens), axis=2)
    keep = np.broadcast_to(present[..., None], tokens.shape).copy()
    keep[:, 0, 0] = False  # the first echo has no '&'
    return tokens[keep].tobytes()
