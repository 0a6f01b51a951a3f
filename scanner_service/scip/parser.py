"""Sans-I/O SCIP 2.0 reply parser: feed it bytes, take typed replies out.

Replies end with an empty line (LF LF). The parser never reads or writes a port, so the driver,
the emulator's tests and the fuzzer all drive the same object.
"""

from __future__ import annotations

import re

import numpy as np
import numpy.typing as npt

from scanner_service.errors import ChecksumError, FramingError, ProtocolError
from scanner_service.scip.encoding import decode_chars, decode_int, verify
from scanner_service.scip.replies import (
    InfoReply,
    Reply,
    ScanReply,
    StatusReply,
    StreamAck,
    TimeReply,
)

# Longest legal reply: a full 1081-step ME scan is ~6.7 kB; leave room for larger models.
MAX_REPLY = 64 * 1024
_ECHO = re.compile(rb"[\x20-\x7e]+")
_SCAN_ECHO = re.compile(rb"(G[DS]|M[DSE])(\d{4})(\d{4})(\d{2})(\d)?(\d{2})?(;.*)?")
_INFO = frozenset({"VV", "PP", "II"})
_WIDTH = {"GD": 3, "GS": 2, "MD": 3, "MS": 2, "ME": 3}


class ReplyParser:
    """Frame a byte stream into replies. ``feed`` bytes, then call ``next_reply`` until None.

    A reply that fails its checks raises from ``next_reply``; the bad block has already been
    consumed, so the next call carries on with the following reply (resynchronisation).
    """

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> None:
        self._buf += data

    def clear(self) -> None:
        """Forget buffered bytes (after a reconnect or a drain)."""
        self._buf.clear()

    @property
    def buffered(self) -> int:
        return len(self._buf)

    def next_reply(self) -> Reply | None:
        """The next complete reply, or None if more bytes are needed."""
        while self._buf[:1] == b"\n":  # stray blank lines between replies
            del self._buf[:1]
        end = self._buf.find(b"\n\n")
        if end < 0:
            if len(self._buf) > MAX_REPLY:
                self._buf.clear()
                msg = f"no end of reply within {MAX_REPLY} bytes"
                raise FramingError(msg)
            return None
        block = bytes(self._buf[:end])
        del self._buf[: end + 2]
        return parse_reply(block)


def parse_reply(block: bytes) -> Reply:
    """Parse one reply (without its final LF LF)."""
    lines = block.split(b"\n")
    echo_b = lines[0]
    if not _ECHO.fullmatch(echo_b):
        msg = f"bad echo line {echo_b[:40]!r}"
        raise FramingError(msg)
    echo = echo_b.decode("ascii")
    if len(lines) < 2:
        msg = f"{echo}: reply has no status line"
        raise FramingError(msg)
    status_line, payload = lines[1], lines[2:]
    if echo.startswith("SCIP") and len(status_line) == 1:
        return StatusReply(echo, status_line.decode("latin-1"))  # SCIP 1.1-style answer
    if len(status_line) != 3:
        msg = f"{echo}: bad status line {status_line!r}"
        raise FramingError(msg)
    status = verify(status_line, "status").decode("latin-1")
    head = echo[:2]
    if head in _INFO and payload:
        return InfoReply(echo, status, _parse_info(echo, payload))
    if echo.startswith("TM1") and payload:
        if len(payload) != 1 or len(payload[0]) != 5:
            msg = f"{echo}: bad TM1 payload"
            raise FramingError(msg)
        return TimeReply(echo, status, decode_int(verify(payload[0], "timestamp")))
    scan = _SCAN_ECHO.fullmatch(echo_b)
    if scan is not None and payload:
        return _parse_scan(echo, status, scan, payload)
    if payload:
        msg = f"{echo}: status {status} reply carries unexpected data"
        raise FramingError(msg)
    if scan is not None and head[0] == "M" and status == "00":
        return StreamAck(echo, status)
    return StatusReply(echo, status)


def _parse_info(echo: str, payload: list[bytes]) -> dict[str, str]:
    fields: dict[str, str] = {}
    for line in payload:
        # The check character covers KEY:value only; the ';' before it is excluded.
        if len(line) < 3 or line[-2:-1] != b";":
            msg = f"{echo}: bad info line {line[:40]!r}"
            raise FramingError(msg)
        body = verify(line[:-2] + line[-1:], "info")
        key, sep, value = body.decode("latin-1").partition(":")
        if not sep:
            msg = f"{echo}: info line without ':' {line[:40]!r}"
            raise FramingError(msg)
        fields[key] = value
    return fields


def _checked_data(echo: str, lines: bytes) -> npt.NDArray[np.uint8]:
    """Check every data line's sum and return the data characters, sums and LFs removed.

    Done with NumPy over the whole block: a 682-beam scan has 32 lines, and a per-line Python
    loop would cost more than the decoding itself. Devices cut data into 64-character lines, so
    the full lines are one (n, 66) view; anything else takes the general path.
    """
    arr = np.frombuffer(lines, dtype=np.uint8)
    nfull = arr.size // 66
    tail = lines[nfull * 66 :]
    if nfull and (not tail or (len(tail) >= 3 and tail.find(b"\n") == len(tail) - 1)):
        full = arr[: nfull * 66].reshape(nfull, 66)
        if (full[:, 65] == 0x0A).all():
            sums = (full[:, :64].sum(axis=1, dtype=np.int64) & 0x3F) + 0x30
            if not np.array_equal(sums, full[:, 64]):
                i = int(np.flatnonzero(sums != full[:, 64])[0])
                msg = f"data checksum mismatch in line {i + 1}: {lines[i * 66 : i * 66 + 65]!r}"
                raise ChecksumError(msg)
            if not tail:
                return full[:, :64].ravel()
            body = verify(tail[:-1], "data")
            return np.concatenate((full[:, :64].ravel(), np.frombuffer(body, dtype=np.uint8)))
    ends = np.flatnonzero(arr == 0x0A)
    starts = np.empty_like(ends)
    starts[0] = 0
    starts[1:] = ends[:-1] + 1
    lengths = ends - starts
    if lengths.min() < 2 or lengths.max() > 65:
        msg = f"{echo}: data line of {int(lengths.max())} bytes (lost end of reply?)"
        raise FramingError(msg)
    csum = np.zeros(arr.size + 1, dtype=np.int64)
    np.cumsum(arr, out=csum[1:])
    sums = ((csum[ends - 1] - csum[starts]) & 0x3F) + 0x30
    bad = np.flatnonzero(sums != arr[ends - 1])
    if bad.size:
        i = int(bad[0])
        msg = f"data checksum mismatch in line {i + 1}: {lines[starts[i] : ends[i]][:70]!r}"
        raise ChecksumError(msg)
    keep = np.ones(arr.size, dtype=bool)
    keep[ends] = False
    keep[ends - 1] = False
    return arr[keep]


def _parse_scan(echo: str, status: str, m: re.Match[bytes], payload: list[bytes]) -> ScanReply:
    head = echo[:2]
    if (head[0] == "M") != (m.group(5) is not None and m.group(6) is not None):
        msg = f"{echo}: malformed scan echo"
        raise FramingError(msg)
    if len(payload[0]) != 5:
        msg = f"{echo}: bad timestamp line {payload[0]!r}"
        raise FramingError(msg)
    stamp = decode_int(verify(payload[0], "timestamp"))
    data = _checked_data(echo, b"\n".join(payload[1:]) + b"\n")
    start, end, cluster = int(m.group(2)), int(m.group(3)), max(1, int(m.group(4)))
    if end < start:
        msg = f"{echo}: end step before start step"
        raise FramingError(msg)
    steps = -(-(end - start + 1) // cluster)
    per_step = 2 if head == "ME" else 1
    width = _WIDTH[head]
    if data.size != steps * per_step * width:
        msg = f"{echo}: {data.size} data characters, expected {steps * per_step * width}"
        raise FramingError(msg)
    values = decode_chars(data, width)
    if head == "ME":
        return ScanReply(echo, status, stamp, np.ascontiguousarray(values[0::2]), values[1::2])
    return ScanReply(echo, status, stamp, values)


__all__ = ["ProtocolError", "ReplyParser", "parse_reply"]
