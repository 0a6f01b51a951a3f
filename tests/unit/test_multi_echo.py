"""Multi-echo, sans-I/O: the codec's HD/HE/ND/NE replies (each further echo after an ``&``)
round-tripped, refused when malformed and fuzzed; the emulator's echoes at an edge, per
model; the stream command the knobs pick, ``--echo``'s choice into ``ranges`` and every echo
into Scan v1's optional ``echo_ranges``."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.messages import MessageError, decode_scan, encode_scan
from scanner_service.emulator import Box, DeviceConfig, ScipDevice, Wall, World
from scanner_service.emulator.echoes import ECHOES, multi_echo
from scanner_service.emulator.models import MODELS
from scanner_service.errors import FramingError
from scanner_service.knobs import Knobs, stream_command
from scanner_service.scan import ALL_CODES, to_ranges
from scanner_service.scip import ScanReply, commands, encode_scan_reply
from scanner_service.scip.encoding import with_checksum
from tests.golden import golden_scan
from tests.scip_support import parse_all, parsed_in_two, replies_of
from tests.unit.test_intensity import ust_scan

_VALUE = st.integers(0, (1 << 18) - 1)


@st.composite
def echo_table(draw: st.DrawFn, n: int) -> np.ndarray:
    """``n`` steps of 1..3 echoes each (-1 past a step's last)."""
    out = np.full((n, ECHOES), -1, np.int64)
    for i in range(n):
        k = draw(st.integers(1, ECHOES))
        out[i, :k] = draw(st.lists(_VALUE, min_size=k, max_size=k))
    return out


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 1080), st.integers(0, 200), st.integers(1, 3), st.data())
def test_multi_echo_replies_round_trip(
    start: int, span: int, cluster: int, data: st.DataObject
) -> None:
    end = min(1080, start + span)
    n = -(-(end - start + 1) // cluster)
    echoes = data.draw(echo_table(n))
    power = np.where(
        echoes >= 0, data.draw(st.integers(0, 5000)) + np.arange(n * 3).reshape(n, 3), 0
    )
    present = echoes >= 0
    for head in ("ND", "NE", "HD", "HE"):
        stream = head[0] == "N"
        echo = f"{head}{start:04d}{end:04d}{cluster:02d}" + ("000" if stream else "")
        strengths = power if head[1] == "E" else None
        reply = encode_scan_reply(echo, "99" if stream else "00", 3, echoes, intensities=strengths)
        cut = data.draw(st.integers(1, max(1, len(reply) - 1)))
        scan = parsed_in_two(reply, cut)
        assert isinstance(scan, ScanReply) and scan.echoes is not None
        np.testing.assert_array_equal(scan.echoes, np.where(present, echoes, 0))
        assert scan.values.tolist() == echoes[:, 0].tolist()
        if strengths is None:
            assert scan.echo_intensities is None and scan.intensities is None
        else:
            assert scan.echo_intensities is not None and scan.intensities is not None
            np.testing.assert_array_equal(scan.echo_intensities, np.where(present, power, 0))
            assert scan.intensities.tolist() == power[:, 0].tolist()


@pytest.mark.parametrize(
    "data",
    [
        b"&00100A",  # '&' first
        b"00100A&&00C",  # doubled
        b"00100A&",  # trailing
        b"00&100A",  # inside a value
        b"00100A&00B&00C&00D",  # four echoes of one step
        b"00100A00B",  # three steps, two asked
    ],
)
def test_malformed_multi_echo_data_is_a_framing_error(data: bytes) -> None:
    stamp = b"0000" + bytes((0x30 + (sum(b"0000") & 0x3F),))
    reply = b"ND0000000101000\n99b\n" + stamp + b"\n" + with_checksum(data) + b"\n\n"
    got, bad = parse_all(reply)
    assert not got and len(bad) == 1 and isinstance(bad[0], FramingError), (got, bad)


def test_a_well_formed_one_of_the_same_shape_parses() -> None:
    stamp = b"0000" + bytes((0x30 + (sum(b"0000") & 0x3F),))
    reply = b"ND0000000101000\n99b\n" + stamp + b"\n" + with_checksum(b"00100A&00B&00C") + b"\n\n"
    (scan,) = replies_of(reply)
    assert isinstance(scan, ScanReply) and scan.echoes is not None
    assert scan.echoes.tolist() == [[1, 0, 0], [17, 18, 19]]  # 001, then 00A &00B &00C


_ND = encode_scan_reply("ND0000000500000", "99", 5, np.array([[100, 200, 300], [6, -1, -1]] * 3))


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_fuzz_mutated_multi_echo_bytes_give_replies_or_protocol_errors(data: st.DataObject) -> None:
    buf = bytearray(_ND * 3)
    for _ in range(data.draw(st.integers(1, 8))):
        i = data.draw(st.integers(0, len(buf) - 1))
        buf[i] = data.draw(st.sampled_from([0x26, 0x0A, 0x30, data.draw(st.integers(0, 255))]))
    parse_all(bytes(buf))  # anything but a ProtocolError fails the test


# --- the emulator --------------------------------------------------------------------------


def test_a_spot_past_an_edge_returns_the_farther_surface_as_a_later_echo() -> None:
    v = np.array([1000, 1000, 3000, 3000, 1000, 6, 2000])
    i = np.array([100, 100, 300, 300, 100, 0, 200])
    echoes, power = multi_echo(v, i)
    assert echoes[:, 0].tolist() == v.tolist()  # the first echo is MD's value
    assert echoes[1].tolist() == [1000, 3000, -1] and power[1].tolist() == [100, 150, 0]
    assert echoes[4].tolist() == [1000, 3000, -1]  # the left neighbour's, this time
    assert (echoes[[0, 2, 3, 5, 6], 1:] == -1).all()  # no farther neighbour, or an error code


def test_three_echoes_where_both_neighbours_are_farther() -> None:
    echoes, _ = multi_echo(np.array([4000, 1000, 2500]), np.array([9, 9, 9]))
    assert echoes[1].tolist() == [1000, 2500, 4000]  # nearest first


WITH_ND = [n for n, m in MODELS.items() if "ND" not in m.lacks]


@pytest.mark.parametrize("name", WITH_ND)
def test_every_multi_echo_model_sends_the_edges_further_echoes(name: str) -> None:
    sweep = MODELS[name].sweep
    world = World(walls=(Wall(((4.0, -9.0), (4.0, 9.0))),), boxes=(Box((1.5, 0.0), (0.3, 0.3)),))
    cfg = DeviceConfig(model=name, qt_inflight=0.0, noise=False, world=world)
    out = {}
    for head in ("MD", "NE"):
        d = ScipDevice(cfg)
        data = d.receive(f"{head}{sweep.amin:04d}{sweep.amax:04d}01001\n".encode(), 0.0)
        (scan,) = [r for r in replies_of(data + d.poll(1.0)) if isinstance(r, ScanReply)]
        out[head] = scan
    ne = out["NE"]
    assert ne.echoes is not None and ne.echo_intensities is not None
    assert ne.values.tolist() == out["MD"].values.tolist()
    edges = np.flatnonzero(ne.echoes[:, 1])
    assert 2 <= edges.size <= 8  # the box's two sides, a step or two each
    assert set(ne.echoes[edges, 1].tolist()) <= set(range(3950, 4300))  # the wall behind it
    assert (ne.echo_intensities[edges, 1] > 0).all()


@pytest.mark.parametrize("name", [n for n, m in MODELS.items() if "ND" in m.lacks])
def test_models_without_multi_echo_answer_0e(name: str) -> None:
    d = ScipDevice(DeviceConfig(model=name, initial_state="idle"))
    d.receive(b"SCIP2.0\n", 0.0)
    assert d.receive(b"ND0044072501000\n", 0.0) == b"ND0044072501000\n0Ee\n\n"


# --- the scanner's choice of echo, and Scan v1 ----------------------------------------------


def test_the_knobs_pick_the_stream_command() -> None:
    assert Knobs().extras == {"intensity": False, "multi-echo": False}
    assert Knobs(echo="last").extras == {"intensity": False, "multi-echo": True}
    assert Knobs(echo="strongest").extras == {"intensity": True, "multi-echo": True}
    assert Knobs(intensity=True, multi_echo=True).extras == {"intensity": True, "multi-echo": True}
    names = {
        (i, m): stream_command(intensity=i, multi_echo=m)
        for i in (False, True)
        for m in (False, True)
    }
    assert names == {
        (False, False): "MD",
        (True, False): "ME",
        (False, True): "ND",
        (True, True): "NE",
    }
    assert commands.md(0, 1080, multi_echo=True, intensity=True) == b"NE0000108001000\n"
    with pytest.raises(ValueError, match="choose one of first, last, strongest"):
        Knobs(echo="loudest")


def _ne_reply() -> ScanReply:
    echoes = np.array([[1000, 3000, -1], [6, -1, -1], [1500, 2500, 4000]])
    power = np.array([[100, 900, 0], [0, 0, 0], [300, 200, 100]])
    (r,) = replies_of(encode_scan_reply("NE0000000200000", "99", 3, echoes, intensities=power))
    assert isinstance(r, ScanReply)
    return r


@pytest.mark.parametrize(
    ("echo", "want", "power"),
    [
        ("first", [1000, 6, 1500], [100, 0, 300]),
        ("last", [3000, 6, 4000], [900, 0, 100]),
        ("strongest", [3000, 6, 1500], [900, 0, 300]),
    ],
)
def test_the_chosen_echo_goes_into_ranges_and_every_echo_into_echo_ranges(
    echo: str, want: list[int], power: list[int]
) -> None:
    scan = ust_scan(_ne_reply(), echo)
    assert scan.raw.tolist() == want and scan.intensities.tolist() == power
    np.testing.assert_array_equal(scan.ranges, to_ranges(np.array(want, np.uint32), 20, ALL_CODES))
    back = decode_scan(encode_scan(scan))
    assert back.echo == echo
    rows = back.echo_ranges.reshape(-1, ECHOES).tolist()
    m = np.float32(0.001)
    assert rows[0][:2] == [1000 * m, 3000 * m] and math.isnan(rows[0][2])
    assert rows[1][0] == math.inf and all(math.isnan(x) for x in rows[1][1:])
    assert rows[2] == [1500 * m, 2500 * m, 4000 * m]
    strengths = back.echo_intensities.reshape(-1, ECHOES)
    assert strengths[2].tolist() == [300, 200, 100] and math.isnan(strengths[0, 2])


def test_echo_fields_of_the_wrong_length_are_refused_and_absent_ones_not_sent() -> None:
    plain = golden_scan()
    assert b"echo" not in encode_scan(plain)
    assert decode_scan(encode_scan(plain)).echo_ranges.size == 0
    bad = dataclasses.replace(plain, echo_ranges=np.ones(plain.ranges.size * 2, np.float32))
    with pytest.raises(MessageError) as e:
        decode_scan(encode_scan(bad))
    assert e.value.kind == "array_size"
