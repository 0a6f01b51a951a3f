"""Parsing helpers shared by the codec, emulator and pty tests."""

from __future__ import annotations

from scanner_service.errors import ProtocolError
from scanner_service.scip import Reply, ReplyParser


def parse_all(
    data: bytes, parser: ReplyParser | None = None
) -> tuple[list[Reply], list[ProtocolError]]:
    """Feed ``data`` and take out everything complete: the replies and the errors, in order."""
    p = parser if parser is not None else ReplyParser()
    p.feed(data)
    good: list[Reply] = []
    bad: list[ProtocolError] = []
    while True:
        try:
            r = p.next_reply()
        except ProtocolError as e:
            bad.append(e)
            continue
        if r is None:
            return good, bad
        good.append(r)


def replies_of(data: bytes) -> list[Reply]:
    """The replies ``data`` holds; raises the first error, and nothing may be left over."""
    p = ReplyParser()
    good, bad = parse_all(data, p)
    if bad:
        raise bad[0]
    assert p.buffered == 0
    return good


def parsed_in_two(data: bytes, cut: int) -> Reply | None:
    """The first reply of ``data`` fed to one parser in two pieces, cut at ``cut``."""
    p = ReplyParser()
    p.feed(data[:cut])
    p.feed(data[cut:])
    return p.next_reply()
