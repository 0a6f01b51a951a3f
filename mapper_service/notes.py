"""What the mapper's sans-I/O parts want logged: a :class:`Note` is returned, and the service
writes it through its rate-limited log (one line per ``key`` a while), so the core reads no
clock and writes nothing."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Note"]


@dataclass(frozen=True, slots=True)
class Note:
    """One log line: its rate-limit key, level, %-format and arguments."""

    key: str
    level: int
    msg: str
    args: tuple[object, ...] = ()
