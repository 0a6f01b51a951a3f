"""Sans-I/O SCIP 2.0 reply parser: feed it bytes (and the time they came), take typed replies out.

Replies end with an empty line (LF LF). The parser never reads or writes a port, so the driver,
the emulator's tests and the fuzzer all drive the same object. It is also the only framer: as it
cuts the byte stream into replies it notes the host time at which each reply's timestamp line
was complete, which is what the driver's clock filter needs.
"""

from __future__ import annotations

import collections
import re
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from scanner_service.errors import ChecksumError, FramingError
from scanner_service.scip import replies
from scanner_service.scip.encoding import CHAR_BASE, SIX_BITS, decode_chars, decode_int, verify
from scanner_service.scip.replies import Echo, Reply, ScanReply
from scanner_service.scip.status_codes import STREAMS

# Longest legal reply: a full 1081-step ME scan is ~6.7 kB; leave room for larger models.
MAX_REPLY = 64 * 1024
# The timestamp is a scan reply's third line: echo, status, timestamp, data (docs/scip.md §2).
STAMP_LINE = 3
# Devices cut data into 64 characters plus a check character per line (docs/scip.md §2).
DATA_LINE = 64
_FULL_LINE = DATA_LINE + 2  # with the check character and the LF
_LF = 0x0A
_ECHO = re.compile(rb"[\x20-\x7e]+")
_INFO = frozenset({"VV", "PP", "II"})
_WIDTH = {"GD": 3, "GS": 2, "GE": 3, "MD": 3, "MS": 2, "ME": 3, "HD": 3, "HE": 3, "ND": 3, "NE": 3}
_WITH_INTENSITY = frozenset({"GE", "ME", "HE", "NE"})  # a distance then an intensity (§5.4)
_MULTI_ECHO = frozenset({"HD", "HE", "ND", "NE"})  # further echoes after '&' (§5.5)
_AMP = 0x26


@dataclass(frozen=True, slots=True)
class _Block:
    data: bytes  # the reply without its final LF LF
    arrival_ns: int | None  # when its timestamp line was complete
    error: str = ""  # framing failed before the block was complete


class ReplyParser:
    """Frame a byte stream into replies. ``feed`` bytes, then call ``next_reply`` until None.

    A reply that fails its checks raises from ``next_reply``; the bad block has already been
    consumed, so the next call carries on with the following reply (resynchronisation).
    """

    def __init__(self) -> None:
        self._buf = bytearray()  # the reply being received
        self._lines = 0  # complete lines in it
        self._stamp: int | None = None
        self._ready: collections.deque[_Block] = collections.deque()

    def feed(self, data: bytes, now_ns: int | None = None) -> None:
        """Take bytes that arrived at host time ``now_ns`` (any clock; None if unknown)."""
        buf, i, n = self._buf, 0, len(data)
        while i < n:
            if not buf:  # between replies: skip stray blank lines
                while i < n and data[i] == _LF:
                    i += 1
                if i == n:
                    break
                end = data.find(b"\n\n", i)
                if end >= 0:  # a whole reply in this chunk (the usual case): one copy of it
                    lines = data.count(b"\n", i, end) + 1
                    stamp = now_ns if lines >= STAMP_LINE else None
                    block = data[i:end]
                    self._ready.append(_Block(bytes(block), stamp, ""))
                    i = end + 2
                    continue
            if buf[-1:] == b"\n" and data[i] == _LF:  # an empty line ends the reply
                self._complete(bytes(buf[:-1]))
                i += 1
                continue
            if self._lines >= STAMP_LINE:  # stamp noted: only the end of the reply matters
                end = data.find(b"\n\n", i)
                if end < 0:
                    buf += data[i:]
                    break
                buf += data[i : end + 1]
                self._complete(bytes(buf[:-1]))
                i = end + 2
                continue
            j = data.find(b"\n", i)
            if j < 0:
                buf += data[i:]
                break
            buf += data[i : j + 1]
            self._lines += 1
            if self._lines == STAMP_LINE:
                self._stamp = now_ns
            i = j + 1
        if len(buf) > MAX_REPLY:
            self._complete(b"", f"no end of reply within {MAX_REPLY} bytes")

    def _complete(self, block: bytes, error: str = "") -> None:
        self._ready.append(_Block(block, self._stamp, error))
        self._buf.clear()
        self._lines = 0
        self._stamp = None

    def clear(self) -> None:
        """Forget buffered bytes (after a reconnect or a drain)."""
        self._buf.clear()
        self._lines = 0
        self._stamp = None
        self._ready.clear()

    @property
    def buffered(self) -> int:
        """Bytes held: complete replies not yet taken and the one being received."""
        return len(self._buf) + sum(len(b.data) for b in self._ready)

    def next_reply(self) -> Reply | None:
        """The next complete reply, or None if more bytes are needed."""
        if not self._ready:
            return None
        block = self._ready.popleft()
        if block.error:
            raise FramingError(block.error)
        return parse_reply(block.data, block.arrival_ns)


def parse_reply(block: bytes, arrival_ns: int | None = None) -> Reply:
    """Parse one reply (without its final LF LF); ``arrival_ns`` goes into a scan reply."""
    lines = block.split(b"\n")
    echo_b = lines[0]
    if not _ECHO.fullmatch(echo_b):
        msg = f"bad echo line {echo_b[:40]!r}"
        raise FramingError(msg)
    echo = echo_b.decode("ascii")
    head = replies.parse_echo(echo)
    if len(lines) < 2:
        msg = f"{echo}: reply has no status line"
        raise FramingError(msg)
    status_line, payload = lines[1], lines[2:]
    if head.command.startswith("SCIP") and len(status_line) == 1:
        old_status = status_line.decode("latin-1")  # a SCIP 1.1-style answer
        return replies.StatusReply(echo, old_status, echo_parsed=head)
    if len(status_line) != 3:
        msg = f"{echo}: bad status line {status_line!r}"
        raise FramingError(msg)
    status = verify(status_line, "status").decode("latin-1")
    if head.command in _INFO and payload:
        return replies.InfoReply(echo, status, _parse_info(echo, payload), echo_parsed=head)
    if head.body == "TM1" and payload:
        if len(payload) != 1:
            msg = f"{echo}: bad TM1 payload"
            raise FramingError(msg)
        return replies.TimeReply(echo, status, _timestamp(echo, payload[0]), echo_parsed=head)
    if head.scan is not None and payload:
        return _parse_scan(echo, status, head, payload, arrival_ns)
    if payload:
        msg = f"{echo}: status {status} reply carries unexpected data"
        raise FramingError(msg)
    if head.scan is not None and head.command.startswith(STREAMS) and status == "00":
        return replies.StreamAck(echo, status, echo_parsed=head)
    return replies.StatusReply(echo, status, echo_parsed=head)


def _timestamp(echo: str, line: bytes) -> int:
    """A 4-character timestamp and its check character (docs/scip.md §8)."""
    if len(line) != 5:
        msg = f"{echo}: bad timestamp line {line!r}"
        raise FramingError(msg)
    return decode_int(verify(line, "timestamp"))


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
    loop would cost more than the decoding itself. Full lines are one (n, 66) view; anything
    else takes the general path.
    """
    arr = np.frombuffer(lines, dtype=np.uint8)
    nfull = arr.size // _FULL_LINE
    tail = lines[nfull * _FULL_LINE :]
    if nfull and (not tail or (len(tail) >= 3 and tail.find(b"\n") == len(tail) - 1)):
        full = arr[: nfull * _FULL_LINE].reshape(nfull, _FULL_LINE)
        if (full[:, -1] == _LF).all():
            sums = (full[:, :DATA_LINE].sum(axis=1, dtype=np.int64) & SIX_BITS) + CHAR_BASE
            if not np.array_equal(sums, full[:, DATA_LINE]):
                i = int(np.flatnonzero(sums != full[:, DATA_LINE])[0])
                bad = lines[i * _FULL_LINE : (i + 1) * _FULL_LINE - 1]
                msg = f"data checksum mismatch in line {i + 1}: {bad!r}"
                raise ChecksumError(msg)
            if not tail:
                return full[:, :DATA_LINE].ravel()
            body = verify(tail[:-1], "data")
            return np.concatenate((full[:, :DATA_LINE].ravel(), np.frombuffer(body, np.uint8)))
    ends = np.flatnonzero(arr == _LF)
    starts = np.empty_like(ends)
    starts[0] = 0
    starts[1:] = ends[:-1] + 1
    lengths = ends - starts
    if lengths.min() < 2 or lengths.max() > DATA_LINE + 1:
        msg = f"{echo}: data line of {int(lengths.max())} bytes (lost end of reply?)"
        raise FramingError(msg)
    csum = np.zeros(arr.size + 1, dtype=np.int64)
    np.cumsum(arr, out=csum[1:])
    sums = ((csum[ends - 1] - csum[starts]) & SIX_BITS) + CHAR_BASE
    bad_lines = np.flatnonzero(sums != arr[ends - 1])
    if bad_lines.size:
        i = int(bad_lines[0])
        msg = f"data checksum mismatch in line {i + 1}: {lines[starts[i] : ends[i]][:70]!r}"
        raise ChecksumError(msg)
    keep = np.ones(arr.size, dtype=bool)
    keep[ends] = False
    keep[ends - 1] = False
    return arr[keep]


def _parse_scan(
    echo: str,
    status: str,
    head: Echo,
    payload: list[bytes],
    arrival_ns: int | None,
) -> ScanReply:
    params = head.scan
    assert params is not None
    stamp = _timestamp(echo, payload[0])
    data = _checked_data(echo, b"\n".join(payload[1:]) + b"\n")
    if params.end < params.start:
        msg = f"{echo}: end step before start step"
        raise FramingError(msg)
    per_step = 2 if head.command in _WITH_INTENSITY else 1
    width = _WIDTH[head.command]
    if head.command in _MULTI_ECHO:
        echoes, strengths = _multi_echo(echo, params, data, per_step)
        first = None if strengths is None else np.ascontiguousarray(strengths[:, 0])
        return ScanReply(
            echo,
            status,
            stamp,
            np.ascontiguousarray(echoes[:, 0]),
            first,
            arrival_ns,
            echoes,
            strengths,
            echo_parsed=head,
        )
    want = params.values * per_step * width
    if data.size != want:
        msg = f"{echo}: {data.size} data characters, expected {want}"
        raise FramingError(msg)
    values = decode_chars(data, width)
    if per_step == 2:
        distances = np.ascontiguousarray(values[0::2])
        return ScanReply(echo, status, stamp, distances, values[1::2], arrival_ns, echo_parsed=head)
    return ScanReply(echo, status, stamp, values, None, arrival_ns, echo_parsed=head)


def _multi_echo(
    echo: str, params: replies.ScanParams, data: npt.NDArray[np.uint8], per_step: int
) -> tuple[npt.NDArray[np.uint32], npt.NDArray[np.uint32] | None]:
    """HD/HE/ND/NE data: each step's first echo, then each further one after an ``&``, every
    echo a 3-character distance (and intensity with HE/NE), at most MAX_ECHOES a step. The
    distances and the intensities (HE/NE) as steps × MAX_ECHOES, 0 where a step has fewer."""
    group = 3 * per_step
    amp = data == _AMP
    kept = np.flatnonzero(~amp)
    if kept.size % group:
        msg = f"{echo}: {kept.size} data characters is not a whole number of {group}-char echoes"
        raise FramingError(msg)
    starts = kept[::group]  # where each echo begins in the data
    further = np.zeros(starts.size, dtype=bool)
    further[1:] = amp[starts[1:] - 1]
    marks = np.flatnonzero(amp)
    # every '&' stands right before an echo (none first, none doubled, none inside one)
    if marks.size != int(further.sum()) or (starts.size and amp[starts[0] - 1 : starts[0]].any()):
        msg = f"{echo}: misplaced '&' in multi-echo data"
        raise FramingError(msg)
    step = np.cumsum(~further) - 1
    steps = int(step[-1]) + 1 if step.size else 0
    if steps != params.values:
        msg = f"{echo}: {steps} steps of echoes, expected {params.values}"
        raise FramingError(msg)
    first = np.flatnonzero(~further)
    rank = np.arange(step.size) - first[step]
    if rank.size and rank.max() >= replies.MAX_ECHOES:
        msg = f"{echo}: a step with more than {replies.MAX_ECHOES} echoes"
        raise FramingError(msg)
    values = decode_chars(data[~amp], 3).reshape(-1, per_step)
    table = np.zeros((params.values, replies.MAX_ECHOES, per_step), dtype=np.uint32)
    table[step, rank] = values
    distances = np.ascontiguousarray(table[:, :, 0])
    return distances, np.ascontiguousarray(table[:, :, 1]) if per_step == 2 else None
