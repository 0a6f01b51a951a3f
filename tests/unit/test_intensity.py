"""Intensities, sans-I/O: the codec's ME/GE replies (the real UTM-30LX scan, hand-built and
fuzzed ones), the emulator's intensity model and its ME per model, and Scan v1's optional
``intensities`` from a reply to the wire and back."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.messages import DeviceInfo, MessageError, Scan, decode_scan, encode_scan
from scanner_service.emulator import DeviceConfig, ScipDevice, Wall, World
from scanner_service.emulator.echoes import (
    DARK,
    PEAK,
    intensity,
    merge_clusters,
    merge_with_intensities,
)
from scanner_service.emulator.faults import Faults
from scanner_service.emulator.models import MODELS
from scanner_service.geometry import Geometry
from scanner_service.scip import ScanReply, commands, decode_int, encode_scan_reply
from scanner_service.scip.encoding import verify
from tests.conftest import FIXTURES
from tests.golden import golden_scan
from tests.scip_support import parse_all, parsed_in_two, replies_of
from tests.support.messages import scan_of
from tests.unit.test_emulator_models import host

REAL_ME = FIXTURES / "utm30lx_aist_me_scan_status99.bin"


def _by_hand(reply: bytes) -> tuple[list[int], list[int]]:
    """Distances and intensities of an ME reply, decoded one line and one value at a time
    (no NumPy): every data line's sum checked, then 3 + 3 characters per step."""
    lines = reply.rstrip(b"\n").split(b"\n")[3:]  # after echo, status and timestamp
    chars = b"".join(verify(line, "data") for line in lines)
    values = [decode_int(chars[i : i + 3]) for i in range(0, len(chars), 3)]
    return values[0::2], values[1::2]


def test_the_real_me_scan_decodes_value_for_value() -> None:
    data = REAL_ME.read_bytes()
    (scan,) = replies_of(data)
    assert isinstance(scan, ScanReply) and scan.intensities is not None
    distances, strengths = _by_hand(data)
    assert scan.values.tolist() == distances
    assert scan.intensities.tolist() == strengths
    # what the emulator's model is shaped on (echoes.py): 137..16219, median about 2400
    assert (min(strengths), max(strengths)) == (137, 16219)
    assert 2000 < np.median(strengths) < 3000


@settings(max_examples=150, deadline=None)
@given(
    st.integers(0, 1080),
    st.integers(0, 300),
    st.integers(1, 4),
    st.data(),
)
def test_me_and_ge_round_trip_through_writer_and_parser(
    start: int, span: int, cluster: int, data: st.DataObject
) -> None:
    end = min(1080, start + span)
    n = -(-(end - start + 1) // cluster)
    values = data.draw(st.lists(st.integers(0, (1 << 18) - 1), min_size=n, max_size=n))
    strengths = data.draw(st.lists(st.integers(0, (1 << 18) - 1), min_size=n, max_size=n))
    for echo in (
        f"ME{start:04d}{end:04d}{cluster:02d}000;lm1",
        f"GE{start:04d}{end:04d}{cluster:02d}",
    ):
        status = "99" if echo[0] == "M" else "00"
        reply = encode_scan_reply(echo, status, 77, values, intensities=strengths)
        cut = data.draw(st.integers(1, max(1, len(reply) - 1)))
        scan = parsed_in_two(reply, cut)
        assert isinstance(scan, ScanReply) and scan.intensities is not None
        assert scan.values.tolist() == values
        assert scan.intensities.tolist() == strengths
        assert (scan.start_step, scan.end_step, scan.cluster) == (start, end, cluster)


def test_an_me_reply_one_intensity_short_is_a_framing_error() -> None:
    good = encode_scan_reply("ME0000000900000", "99", 5, [100] * 10, intensities=[7] * 10)
    short = encode_scan_reply("ME0000000900000", "99", 5, [100] * 19, width=3)  # 57 chars
    assert len(parse_all(good)[0]) == 1
    got, bad = parse_all(short)
    assert not got and len(bad) == 1


_ME = encode_scan_reply("ME0000004000000", "99", 5, list(range(20, 61)), intensities=[9] * 41)


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_fuzz_mutated_me_bytes_give_replies_or_protocol_errors(data: st.DataObject) -> None:
    buf = bytearray(REAL_ME.read_bytes()[:1500] + _ME)
    for _ in range(data.draw(st.integers(1, 8))):
        i = data.draw(st.integers(0, len(buf) - 1))
        buf[i] = data.draw(st.integers(0, 255))
    parse_all(bytes(buf))  # anything but a ProtocolError fails the test


def test_me_command_bytes() -> None:
    assert commands.md(0, 1080, intensity=True) == b"ME0000108001000\n"
    assert commands.md(0, 1080, 2, 1, 0, intensity=True, tag="lm4") == b"ME0000108002100;lm4\n"
    with pytest.raises(ValueError, match="3-character"):
        commands.md(0, 1080, two_char=True, intensity=True)


# --- the emulator --------------------------------------------------------------------------


def test_the_model_falls_with_range_darkness_and_incidence() -> None:
    d = np.array([0.3, 0.7, 1.0, 2.0, 4.0, 8.0, math.inf])
    plain = intensity(d, np.zeros(7, bool), np.ones(7))
    assert plain[-1] == 0  # nothing hit
    assert plain[2] == PEAK
    assert plain[0] < plain[1] and list(plain[2:6]) == sorted(plain[2:6], reverse=True)
    # the real scan's medians (echoes.py): 2560 at 1-2 m, 2370 at 2-4 m, 1880 at 4-8 m
    assert 2200 < plain[3] < 2900 and 1800 < plain[4] < 2500 and 1400 < plain[5] < 2100
    dark = intensity(d, np.ones(7, bool), np.ones(7))
    np.testing.assert_allclose(dark[:-1], plain[:-1] * DARK, atol=1)
    grazing = intensity(d, np.zeros(7, bool), np.full(7, 0.1))
    assert (grazing[:-1] < plain[:-1]).all()


def test_a_cluster_reports_the_intensity_of_the_step_it_reports() -> None:
    v = [500, 300, 6, 0, 7, 2000]
    i = [10, 20, 30, 40, 50, 60]
    values, strengths = merge_with_intensities(v, i, 2)
    assert values.tolist() == merge_clusters(v, 2).tolist() == [300, 0, 2000]
    assert strengths.tolist() == [20, 40, 60]


def _ahead(model: str, world: World, line: str) -> ScanReply:
    cfg = DeviceConfig(model=model, qt_inflight=0.0, noise=False, world=world)
    d = ScipDevice(cfg)
    d.receive(b"BM\n", 0.0)
    out = d.receive(line.encode() + b"\n", 0.0) + d.poll(1.0)
    scans = [r for r in replies_of(out) if isinstance(r, ScanReply)]
    assert scans, out[:200]
    return scans[0]


@pytest.mark.parametrize("name", [n for n, m in MODELS.items() if "ME" not in m.lacks])
def test_every_model_with_me_streams_intensities_from_its_world(name: str) -> None:
    sweep = MODELS[name].sweep
    wall = World(walls=(Wall(((2.0, -9.0), (2.0, 9.0))),))
    me = _ahead(name, wall, f"ME{sweep.amin:04d}{sweep.amax:04d}01001")
    md = _ahead(name, wall, f"MD{sweep.amin:04d}{sweep.amax:04d}01001")
    assert me.intensities is not None and md.intensities is None
    assert me.values.tolist() == md.values.tolist()  # the same distances either way
    front = sweep.afrt - sweep.amin
    assert me.values[front] == 2000
    assert me.intensities[front] == intensity(np.array([2.0]), np.zeros(1, bool), np.ones(1))[0]
    # along the wall the beams meet it ever more obliquely: the intensity falls off both ways
    side = front + sweep.ares // 8  # 45° to the left
    assert 0 < me.intensities[side] < me.intensities[front]
    ge = _ahead(name, wall, f"GE{sweep.afrt:04d}{sweep.afrt:04d}01")
    assert ge.intensities is not None and ge.intensities.tolist() == [me.intensities[front]]


@pytest.mark.parametrize("name", [n for n, m in MODELS.items() if "ME" in m.lacks])
def test_the_urg_04lx_family_has_no_me(name: str) -> None:
    h = host(name)
    if MODELS[name].scip1_at_boot:
        h.send("SCIP2.0")
    assert h.one("ME0044072501000").status == "0E"
    assert h.one("GE0044072501").status == "0E"
    wedged = ScipDevice(DeviceConfig(model=name), faults=Faults(wedge_on_unsupported=True))
    wedged.receive(b"SCIP2.0\n", 0.0)
    wedged.receive(b"ME0044072501000\n", 0.0)
    assert wedged.wedged


def test_noise_spreads_intensities_but_not_the_md_stream() -> None:
    """With noise on, an ME stream's intensities vary scan to scan; an MD stream's values are
    what they were before ME existed (the noise generator is not drawn for intensities)."""
    cfg = DeviceConfig(model="UST-10LX", qt_inflight=0.0, seed=3)
    a, b = ScipDevice(cfg), ScipDevice(cfg)
    md = a.receive(b"MD0000108001002\n", 0.0) + a.poll(0.1)
    me = b.receive(b"ME0000108001002\n", 0.0) + b.poll(0.1)
    md_scans = [r for r in replies_of(md) if isinstance(r, ScanReply)]
    me_scans = [r for r in replies_of(me) if isinstance(r, ScanReply)]
    assert md_scans[0].values.tolist() == me_scans[0].values.tolist()
    i0, i1 = (s.intensities for s in me_scans)
    assert i0 is not None and i1 is not None and (i0 != i1).any()


# --- Scan v1 -------------------------------------------------------------------------------

_UST_PP = {
    "MODL": "UST-10LX",
    "DMIN": "20",
    "DMAX": "30000",
    "ARES": "1440",
    "AMIN": "0",
    "AMAX": "1080",
    "AFRT": "540",
    "SCAN": "2400",
}


def ust_scan(reply: ScanReply, echo: str = "first") -> Scan:
    """``reply`` as a UST-10LX's scanner service makes it a Scan v1."""
    geometry, device = Geometry.from_pp(_UST_PP), DeviceInfo()
    return scan_of(reply, geometry, device, echo)


def test_a_scans_intensities_reach_scan_v1_and_back_value_for_value() -> None:
    strengths = np.array([0, 137, 2400, 16219, (1 << 18) - 1], np.int64)
    wire = encode_scan_reply(
        "ME0540054401000", "99", 9, [20, 1000, 2500, 6, 29999], intensities=strengths
    )
    (reply,) = replies_of(wire)
    assert isinstance(reply, ScanReply)
    scan = ust_scan(reply)
    assert scan.intensities.dtype == np.float32
    back = decode_scan(encode_scan(scan))
    assert back.intensities.tolist() == strengths.tolist()  # float32 holds 18 bits exactly
    assert back.ranges.tolist() == scan.ranges.tolist()


def test_a_scan_without_intensities_sends_no_field_and_decodes_with_none() -> None:
    plain = golden_scan()
    assert b"intensities" not in encode_scan(plain)
    assert decode_scan(encode_scan(plain)).intensities.size == 0


def test_intensities_of_the_wrong_length_are_refused() -> None:
    import dataclasses

    bad = dataclasses.replace(golden_scan(), intensities=np.ones(3, np.float32))
    with pytest.raises(MessageError) as e:
        decode_scan(encode_scan(bad))
    assert e.value.kind == "array_size"
