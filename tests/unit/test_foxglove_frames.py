"""What the Foxglove front reads of the traffic it relays (localmap/foxglove/frames.py): the
request head, WebSocket frame headers, the (un)subscriptions a client asks for, and the
per-client outbox bounded in bytes."""

from __future__ import annotations

import json
import struct

import pytest

from localmap.foxglove import frames
from localmap.foxglove.frames import FrameError, Outbox, Unit


def _frame(opcode: int, payload: bytes, *, fin: bool = True, mask: bytes = b"") -> bytes:
    n = len(payload)
    first = bytes([(0x80 if fin else 0) | opcode])
    m = 0x80 if mask else 0
    if n < 126:
        length = bytes([m | n])
    elif n < 1 << 16:
        length = bytes([m | 126]) + struct.pack(">H", n)
    else:
        length = bytes([m | 127]) + struct.pack(">Q", n)
    body = bytes(b ^ mask[i % 4] for i, b in enumerate(payload)) if mask else payload
    return first + length + mask + body


@pytest.mark.parametrize("n", [0, 125, 126, 65535, 65536])
@pytest.mark.parametrize("mask", [b"", b"\x01\x02\x03\x04"])
def test_frame_headers_of_every_length_form(n: int, mask: bytes) -> None:
    raw = _frame(0x2, b"x" * n, mask=mask)
    h = frames.frame_length(raw, 1 << 20)
    assert h is not None
    assert h.start == frames.header_size(raw[:2]) and (h.size, h.mask, h.fin) == (n, mask, True)
    assert h.total == len(raw)
    assert frames.frame_length(raw[: h.start - 1], 1 << 20) is None  # not all there yet
    with pytest.raises(FrameError):
        frames.frame_length(raw, n - 1) if n else frames.frame_length(_frame(2, b"ab"), 1)


def test_subscriptions_are_counted_through_the_mask() -> None:
    sub = {
        "op": "subscribe",
        "subscriptions": [{"id": 1, "channelId": 3}, {"id": 2, "channelId": 4}],
    }
    cases = [
        (sub, 2),
        ({"op": "unsubscribe", "subscriptionIds": [1, 2, 3]}, 3),
        ({"op": "subscribe", "subscriptions": "many"}, 0),
        ({"op": "advertise", "channels": []}, 0),
        ([1, 2], 0),
    ]
    for message, n in cases:
        raw = _frame(0x1, json.dumps(message).encode(), mask=b"\x9a\x0b\x33\x70")
        h = frames.frame_length(raw, 1 << 16)
        assert h is not None
        assert frames.subscription_ops(h, raw[h.start :]) == n, message
    raw = _frame(0x1, b"{not json", mask=b"\x01\x01\x01\x01")
    h = frames.frame_length(raw, 1 << 16)
    assert h is not None and frames.subscription_ops(h, raw[h.start :]) == 0


def test_only_a_whole_message_data_frame_is_droppable() -> None:
    data = bytes([0x01]) + struct.pack("<IQ", 7, 0) + b"payload"
    for raw, want in (
        (_frame(0x2, data), 7),
        (_frame(0x2, data, fin=False), None),  # a fragment
        (_frame(0x2, bytes([0x02]) + data[1:]), None),  # Time, not Message Data
        (_frame(0x1, b'{"op":"status"}'), None),
    ):
        h = frames.frame_length(raw, 1 << 16)
        assert h is not None and frames.data_channel(h, raw[h.start :]) == want


def test_the_request_head() -> None:
    raw = b"GET / HTTP/1.1\r\nHost: a:1\r\norigin: http://x\r\nORIGIN: y\r\n\r\n"
    head = frames.parse_head(raw)
    assert head.get_all("host") == ["a:1"] and head.get_all("origin") == ["http://x", "y"]
    for bad in (b"POST / HTTP/1.1\r\n\r\n", b"GET / HTTP/1.1\r\nno colon\r\n\r\n"):
        with pytest.raises(FrameError):
            frames.parse_head(bad)


def _data(channel: int, size: int) -> Unit:
    return Unit([b"d" * size], size, channel)


def test_the_outbox_drops_superseded_messages_first_and_keeps_the_newest() -> None:
    box = Outbox(1000)
    assert box.put(Unit([b"c" * 100], 100, None))  # an advertisement: never dropped
    assert box.put(_data(1, 400))  # grid 1
    assert box.put(_data(2, 50))  # a scan
    assert box.put(_data(1, 400))  # grid 2: 950 bytes, all kept
    assert (len(box), box.dropped) == (4, 0)
    assert box.put(_data(1, 400))  # grid 3: grid 1 is superseded and goes first
    assert (box.size, box.dropped) == (950, 1)
    assert box.put(_data(3, 900))  # bigger than what is left: all data but it goes
    kept = [box.get() for _ in range(len(box))]
    assert [(u.channel, u.size) for u in kept if u is not None] == [(None, 100), (3, 900)]
    assert box.size == 0 and box.get() is None


def test_past_the_limit_the_heaviest_subscription_loses_its_oldest_first() -> None:
    """A flood of large messages on one subscription (a 21 MB costmap each) while the client
    is behind: the costmaps go, oldest first, never the grid's and the scan's newest."""
    box = Outbox(1000)
    for _ in range(3):
        assert box.put(_data(9, 5000))  # a costmap bigger than the whole limit
        assert box.put(_data(1, 400))  # the grid
        assert box.put(_data(2, 50))  # a scan
    kept = [(u.channel, u.size) for u in (box.get() for _ in range(len(box))) if u is not None]
    assert kept == [(2, 50), (1, 400), (2, 50)]  # the costmaps went for the grid and scans
    assert box.dropped == 6  # the three costmaps; two grids and a scan superseded by newer ones
    assert box.put(_data(9, 5000)) and box.put(_data(9, 5000))  # costmap after costmap
    kept = [(u.channel, u.size) for u in (box.get() for _ in range(len(box))) if u is not None]
    assert kept == [(9, 5000)]


def test_a_client_whose_control_messages_alone_pass_the_limit_is_given_up() -> None:
    box = Outbox(300)
    assert box.put(Unit([b"c" * 200], 200, None))
    assert not box.put(Unit([b"c" * 200], 200, None))
