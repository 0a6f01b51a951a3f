"""The admit stage (the first of :data:`mapper_service.core.STAGES`): which scan payloads the
mapper maps at all. :class:`Admission` refuses, each with a rejection kind and its detail: a
payload that is no scan (decoding's ``MessageError`` kind), a scanner's scan after its token
went, integers no consumer could take (:func:`refusal`), more beams than ``--max-beams``, and a
scan too costly now (its traversal table is not built while cheap scans keep coming).

Integers: those whose ``seq`` or ``stamp_ns`` no consumer could take. A grid carries its
scan's stamp and seq, and every consumer refuses a grid whose integers are beyond int64
(``int_range``), so such a scan would make grids no one accepts; a stamp before 1970 or more
than :data:`MAX_AHEAD_NS` ahead of this machine's clock is no time a scanner's clock can give
(a recording replayed later is in the past: accepted)."""

from __future__ import annotations

from collections.abc import Iterable

from common.messages import MessageError, Scan, decode_scan

__all__ = ["INT64_MAX", "MAX_AHEAD_NS", "Admission", "Refusal", "refusal"]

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


class Admission:
    """The door of one mapper: scanners ``names``, at most ``max_beams`` beams a scan, a costly
    scan mapped only once no cheap one went through for ``timeout_ns``. Not thread-safe: the
    mapping thread owns it."""

    def __init__(self, names: Iterable[str], *, max_beams: int, timeout_ns: int) -> None:
        self.max_beams = max_beams
        self.timeout_ns = timeout_ns
        self._alive: dict[str, bool | None] = dict.fromkeys(names)  # None: no token seen
        self._last_cached_at: dict[str, int] = {}  # per scanner: its last cheap scan mapped

    def token(self, source: str, present: bool) -> None:
        self._alive[source] = present

    def admit(self, payload: bytes, source: str, wall_ns: int) -> Scan | Refusal:
        """The scan in ``payload`` of scanner ``source`` (judged at ``wall_ns``, UNIX ns), or
        why it is refused.

        A scanner whose token went stays out until its token is back: its scan sent before may
        arrive after the token's deletion (declarations go ahead of data) and must not bring it
        back nor turn the stale grid fresh (no token ever: never judged by one).
        """
        if self._alive[source] is False:
            who = source or "the scanner"
            return "scanner_gone", f"a scan of {who} after its token went"
        try:
            scan = decode_scan(payload)
        except MessageError as e:
            return e.kind, e.detail
        if (why := refusal(scan, wall_ns)) is not None:
            return why
        n = int(scan.ranges.size)
        if n > self.max_beams:
            return "too_many_beams", f"{n} beams (limit {self.max_beams}: --max-beams)"
        return scan

    def affordable(self, scan: Scan, cached: bool, source: str, at_ns: int) -> Refusal | None:
        """Why this scan, arrived at ``at_ns``, is not worth its cost now, or None.

        A scan whose traversal table is cached costs a millisecond or so; one that needs
        tracing (a new angle set, new limits, or a table too large to keep) costs up to seconds,
        and while it is traced the scans arriving meanwhile are replaced in the mailbox. So it
        is mapped only when no scan with a cached table went through within the stale timeout:
        a scanner that changes its angles (or the first scan) waits at most that long, while a
        flood of costly scans from another source never starves the usual one. With several
        named scanners, each is judged on its own scans (a first scan from the rear is not
        refused for the front's cached ones).
        """
        if cached:
            return None
        last = self._last_cached_at.get(source)
        if last is not None and at_ns - last < self.timeout_ns:  # (at its arrival)
            why = (
                f"scan {scan.seq}: {scan.ranges.size} beams whose traversal is not cached, "
                "while scans with a cached one keep arriving"
            )
            return "too_costly", why
        return None

    def mapped_cheap(self, source: str, at_ns: int) -> None:
        """A scan of ``source`` whose table is cached was mapped at ``at_ns``."""
        self._last_cached_at[source] = at_ns
