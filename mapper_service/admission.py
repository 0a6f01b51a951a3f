"""Which decoded scans the mapper refuses at the door, whatever their arrays: those whose
``seq`` or ``stamp_ns`` no consumer could take. A grid carries its scan's stamp and seq, and
every consumer refuses a grid whose integers are beyond int64 (``int_range``), so such a scan
would make grids no one accepts; a stamp before 1970 or more than :data:`MAX_AHEAD_NS` ahead
of this machine's clock is no time a scanner's clock can give (a recording replayed later is
in the past: accepted)."""

from __future__ import annotations

from common.messages import Scan

__all__ = ["INT64_MAX", "MAX_AHEAD_NS", "Refusal", "refusal"]

INT64_MAX = 2**63 - 1
MAX_AHEAD_NS = 24 * 3600 * 10**9  # a day: any clock offset between boards is far less
Refusal = tuple[str, str]  # why a scan is refused: a rejection kind and its detail


def refusal(scan: Scan, now_ns: int) -> Refusal | None:
    """Why ``scan`` is refused, or None."""
    if not 0 <= scan.seq <= INT64_MAX:
        return "int_range", f"seq {scan.seq} is not within 0..2^63-1"
    if not 0 <= scan.stamp_ns <= INT64_MAX:
        return "int_range", f"stamp_ns {scan.stamp_ns} is not within 0..2^63-1"
    if scan.stamp_ns > now_ns + MAX_AHEAD_NS:
        ahead = (scan.stamp_ns - now_ns) / 86400e9
        return "stamp_ahead", f"stamp_ns {scan.stamp_ns} is {ahead:.3g} days ahead of this clock"
    return None
