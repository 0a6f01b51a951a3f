"""The emulator's device state machine, world and faults, driven sans-I/O with a hand clock.

Every reply goes through the repo's own ``ReplyParser`` (which checks every checksum), so a
reply that would confuse the driver fails here. Byte-exact checks compare against literals
built by hand from docs/scip.md and the real fixtures, not against the codec's writer.
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scanner_service.emulator import (
    Box,
    Circle,
    DeviceConfig,
    Faults,
    Mover,
    Pose,
    ScipDevice,
    Wall,
    World,
    load_world,
)
from scanner_service.emulator.echoes import merge_clusters
from scanner_service.emulator.world import default_world, world_from_dict
from scanner_service.errors import ChecksumError, DataError, FramingError
from scanner_service.scip import (
    InfoReply,
    Reply,
    ReplyParser,
    ScanReply,
    StatusReply,
    StreamAck,
    TimeReply,
    parse_reply,
)
from tests.conftest import FIXTURES, ROOT
from tests.scip_support import parse_all

WRAP = 1 << 24


class Fixed:
    """A RangeSource that always reports the same values (steps 0..768)."""

    def __init__(self, values: dict[int, int] | None = None, default: int = 1000) -> None:
        self.values = np.full(769, default, dtype=np.int64)
        for step, v in (values or {}).items():
            self.values[step] = v

    def measure(
        self, t0: float, period: float, rng: np.random.Generator | None = None
    ) -> npt.NDArray[np.int64]:
        return self.values.copy()


class Host:
    """Drives a device the way a perfect I/O loop would, collecting parsed replies."""

    def __init__(self, device: ScipDevice) -> None:
        self.device = device
        self.parser = ReplyParser()
        self.raw = bytearray()
        self.now = 0.0

    def _parse(self, data: bytes) -> list[Reply]:
        self.raw += data
        self.parser.feed(data)
        out = []
        while (r := self.parser.next_reply()) is not None:
            out.append(r)
        return out

    def send(self, line: bytes | str, at: float | None = None) -> list[Reply]:
        """Send ``line`` (LF added to a str) at time ``at``; replies due by then."""
        if at is not None:
            self.now = at
        data = (line + "\n").encode() if isinstance(line, str) else line
        return self._parse(self.device.receive(data, self.now))

    def until(self, t: float) -> list[Reply]:
        """Advance to ``t``, polling at every deadline on the way."""
        out = bytearray()
        while (d := self.device.next_deadline()) is not None and d <= t:
            self.now = max(self.now, d)
            out += self.device.poll(self.now)
        self.now = t
        out += self.device.poll(t)
        return self._parse(bytes(out))

    def one(self, line: str, at: float | None = None) -> Reply:
        replies = self.send(line, at)
        assert len(replies) == 1, replies
        return replies[0]


def stamps_of(replies: list[Reply]) -> list[int]:
    """Timestamps of ``replies``, which must all be scans."""
    assert all(isinstance(r, ScanReply) for r in replies), replies
    return [r.timestamp_ms for r in replies if isinstance(r, ScanReply)]


def host(**kw: object) -> Host:
    kw.setdefault("qt_inflight", 0.0)
    kw.setdefault("noise", False)
    return Host(ScipDevice(DeviceConfig(**kw)))  # type: ignore[arg-type]


# --- identity and simple commands ---


def test_scip2_is_refused_as_already_in_2_0() -> None:
    d = ScipDevice()
    assert d.receive(b"SCIP2.0\n", 0.0) == b"SCIP2.0\n0Ee\n\n"


def test_pp_is_byte_exact() -> None:
    want = (
        b"PP\n00P\n"
        b"MODL:URG-04LX-UG01(Simple-URG)(Hokuyo Automatic Co.,Ltd.);N\n"
        b"DMIN:20;4\nDMAX:5600;_\nARES:1024;\\\nAMIN:44;7\nAMAX:725;o\nAFRT:384;6\nSCAN:600;e\n\n"
    )
    assert ScipDevice().receive(b"PP\n", 0.0) == want


def test_vv_values() -> None:
    r = host().one("VV")
    assert isinstance(r, InfoReply) and r.status == "00"
    assert r.fields["VEND"] == "Hokuyo Automatic Co.,Ltd."
    assert r.fields["PROD"] == "SOKUIKI Sensor URG-04LX-UG01(Simple-URG)"
    assert r.fields["FIRM"] == "3.4.03(17/Dec./2012)"
    assert r.fields["PROT"] == "SCIP 2.0"
    assert r.fields["SERI"] == "H1000001"
    assert list(r.fields) == ["VEND", "PROD", "FIRM", "PROT", "SERI"]
    other = host(serial="H1000002").one("VV")  # a second emulated scanner: its own serial
    assert isinstance(other, InfoReply) and other.fields["SERI"] == "H1000002"


def test_ii_reports_laser_and_hex_time() -> None:
    h = host(clock_start=0x6A5000)
    r = h.one("II", at=1.0)
    assert isinstance(r, InfoReply)
    assert r.fields["LASR"] == "OFF" and r.fields["MESM"] == "IDLE"
    assert r.fields["TIME"] == f"{0x6A5000 + 1000:06X}" == "6A53E8"
    assert r.fields["STAT"] == "Sensor works well."
    assert r.fields["MODL"] == "URG-04LX-UG01(Simple-URG)(Hokuyo Automatic Co.,Ltd.)"
    h.send("BM")
    r = h.one("II", at=2.5)
    assert isinstance(r, InfoReply)
    assert r.fields["LASR"] == "ON" and r.fields["TIME"] == f"{0x6A5000 + 2500:06X}"


def test_bm_then_already_on_then_qt() -> None:
    h = host()
    assert ScipDevice().receive(b"BM\n", 0.0) == b"BM\n00P\n\n"
    assert [r.status for r in h.send(b"BM\nBM\nQT\nBM\n")] == ["00", "02", "00", "00"]
    assert h.device.laser_on


def test_gd_with_laser_off_is_status_10() -> None:
    assert ScipDevice().receive(b"GD0044072501\n", 0.0) == b"GD0044072501\n10Q\n\n"


def test_gd_waits_for_the_scan_in_progress() -> None:
    h = host(period=0.1, clock_start=5000)
    h.send("BM", at=0.02)
    assert h.send("GD0044072501", at=0.05) == []
    assert h.device.next_deadline() == pytest.approx(0.1)
    (r,) = h.until(0.1)
    assert isinstance(r, ScanReply) and r.status == "00" and r.echo == "GD0044072501"
    assert r.timestamp_ms == 5000  # the counter at step 0 of the scan in progress
    assert len(r.values) == 682


def test_commands_behind_a_gd_are_answered_in_order() -> None:
    h = host()
    h.send("BM")
    assert h.send(b"GD0044072501\nQT\n", at=0.01) == []
    replies = h.until(0.1)
    assert [(r.command, r.status) for r in replies] == [("GD", "00"), ("QT", "00")]


# --- streams ---


def test_md_ack_then_counted_down_scans_then_laser_off() -> None:
    h = host(period=0.1)
    (ack,) = h.send("MD0044072501003", at=0.05)
    assert isinstance(ack, StreamAck) and ack.echo == "MD0044072501003" and ack.status == "00"
    assert h.raw == b"MD0044072501003\n00P\n\n"
    scans = h.until(1.0)
    assert [r.echo for r in scans] == ["MD0044072501002", "MD0044072501001", "MD0044072501000"]
    assert all(isinstance(r, ScanReply) and r.status == "99" for r in scans)
    assert stamps_of(scans) == [100, 200, 300]  # first scan started after MD
    assert h.device.next_deadline() is None and not h.device.laser_on
    r = h.one("II")
    assert isinstance(r, InfoReply) and r.fields["LASR"] == "OFF"


def test_md_interval_skips_scans() -> None:
    h = host(period=0.1)
    h.send("MD0044072502103", at=0.0)  # cluster 2, every second scan
    scans = h.until(2.0)
    assert stamps_of(scans) == [100, 300, 500]
    assert all(isinstance(r, ScanReply) and len(r.values) == 341 for r in scans)


def test_unlimited_stream_keeps_00_until_qt() -> None:
    h = host(period=0.01)
    h.send("MD0044072501000;live", at=0.0)
    scans = h.until(0.105)
    assert len(scans) == 9
    assert {r.echo for r in scans} == {"MD0044072501000;live"}
    (qt,) = h.send("QT", at=0.106)
    assert qt.status == "00" and h.device.next_deadline() is None
    assert h.until(1.0) == []


def test_qt_can_be_preceded_by_an_inflight_scan() -> None:
    h = host(period=0.01)
    h.send("MD0044072501000")
    h.until(0.05)
    h.device.faults.inflight_before_next_qt()
    replies = h.send("QT", at=0.055)
    assert [(r.command, r.status) for r in replies] == [("MD", "99"), ("QT", "00")]
    assert h.device.stats.snapshot().inflight_scans == 1


def test_qt_inflight_rate_is_seeded() -> None:
    def pattern(seed: int) -> list[int]:
        h = host(period=0.01, qt_inflight=0.5, seed=seed)
        counts = []
        for i in range(20):
            h.send("MD0044072501000", at=i * 1.0)
            h.until(i * 1.0 + 0.05)
            counts.append(len(h.send("QT")))
        return counts

    a = pattern(3)
    assert a == pattern(3) and set(a) == {1, 2}


def test_scans_sweep_in_real_time_and_stamp_step_zero() -> None:
    h = host(period=0.1, clock_start=1000)
    h.send("MD0044072501002", at=0.25)
    scans = h.until(1.0)
    assert stamps_of(scans) == [1300, 1400]


def test_counter_wraps_at_2_24() -> None:
    h = host(period=0.1, clock_start=WRAP - 250)
    h.send("MD0044072501005", at=0.0)
    stamps = stamps_of(h.until(1.0))
    assert stamps == [WRAP - 150, WRAP - 50, 50, 150, 250]
    assert all((b - a) % WRAP == 100 for a, b in itertools.pairwise(stamps))
    ii = h.one("II", at=1.0)  # the counter itself wraps, not just its 4-char encoding
    assert isinstance(ii, InfoReply) and ii.fields["TIME"] == f"{750:06X}"


def test_rs_resets_counter_and_stops_stream() -> None:
    h = host(period=0.1, clock_start=5_000_000)
    h.send("MD0044072501000", at=0.0)
    h.until(0.5)
    *scans, rs = h.send("RS", at=1.0)
    assert len(scans) == 5 and rs.status == "00"
    assert not h.device.laser_on and not h.device.streaming
    r = h.one("II", at=1.25)
    assert isinstance(r, InfoReply) and r.fields["TIME"] == "0000FA"  # 250 ms after RS


def test_gs_and_ms_use_two_characters() -> None:
    h = host(world=Fixed({384: 1234, 385: 5000, 386: 3}))
    h.send("BM")
    h.send("GS0384038601")
    (r,) = h.until(0.1)
    assert isinstance(r, ScanReply)
    assert list(r.values) == [1234, 0, 3]  # beyond 4095 cannot be sent in 2 characters
    assert b"GS0384038601\n00P\n" in h.raw


# --- time adjust ---


def test_tm_state_machine() -> None:
    h = host(clock_start=3_292_603)
    assert h.one("TM1").status == "04"
    assert h.one("TM2").status == "03"
    assert h.one("TM3").status == "01"
    assert h.one("TM0", at=0.5).status == "00"
    assert h.one("TM0").status == "02"
    for cmd in ("BM", "QT", "VV", "MD0044072501000", "SCIP2.0"):
        assert h.one(cmd).status == "0E", cmd  # refused while adjusting
    t1 = h.one("TM1", at=0.75)
    assert isinstance(t1, TimeReply) and t1.timestamp_ms == 3_292_603 + 750
    assert h.one("TM2").status == "00"
    assert h.one("BM").status == "00"


def test_tm0_stops_a_stream_and_turns_the_laser_off() -> None:
    h = host(period=0.01)
    h.send("MD0044072501000")
    h.until(0.03)
    assert h.one("TM0", at=0.035).status == "00"
    assert not h.device.laser_on and h.until(0.2) == []


# --- framing of host lines ---


def test_tags_are_echoed_and_checked() -> None:
    h = host()
    assert h.device.receive(b"BM;abc\n", 0.0) == b"BM;abc\n00P\n\n"
    r = h.one("VV;Tag 1.2_3+4@5")
    assert isinstance(r, InfoReply) and r.tag == "Tag 1.2_3+4@5"
    assert h.one("QT;" + "x" * 16).status == "00"
    assert h.one("QT;" + "x" * 17).status == "0G"
    assert h.one("QT;a/b").status == "0H"
    assert h.one("QT;caf\xe9").status == "0H"
    (ack,) = h.send("MD0044072501002;t7")
    assert ack.echo == "MD0044072501002;t7"
    assert [r.echo for r in h.until(1.0)] == ["MD0044072501001;t7", "MD0044072501000;t7"]


@pytest.mark.parametrize(
    ("line", "status"),
    [
        ("XX", "0E"),
        ("ME0044072501000", "0E"),
        ("HD0044072501000", "0E"),
        ("ND0044072501000", "0E"),
        ("GE0044072501", "0E"),
        ("BMX", "0F"),
        ("GD00440725", "0C"),
        ("GD004407250100", "0F"),
        ("GDx04407250 1", "0F"),
        ("GDx044072501", "01"),
        ("GD0044y72501", "02"),
        ("GD00440725zz", "03"),
        ("GD0044080001", "04"),
        ("GD0725004401", "05"),
        ("MD0044072501a00", "06"),
        ("MD00440725010x0", "07"),
        ("MD0044072501", "0C"),
        ("TM", "0C"),
        ("SS11520", "0C"),
        ("SS11520x", "01"),
        ("SS123456", "02"),
        ("SS019200", "03"),
        ("SS115200", "00"),
        ("CR00", "03"),
        ("CR05", "00"),
        ("CR11", "02"),
        ("HS1", "00"),
        ("HS0", "02"),
    ],
)
def test_malformed_and_unknown_commands(line: str, status: str) -> None:
    r = host().one(line)
    assert (r.echo, r.status) == (line, status)


def test_line_terminators_cr_lf_crlf_and_partial_lines() -> None:
    h = host()
    assert h.device.receive(b"B", 0.0) == b""
    assert h.device.receive(b"M\r", 0.0) == b"BM\n00P\n\n"  # replies always end LF
    assert [r.command for r in h.send(b"VV\r\nPP\rII\n")] == ["VV", "PP", "II"]
    assert [r.command for r in h.send(b"QT\r\n\r\nQT\n\n")] == ["QT", "QT"]


def test_wedge_after_unsupported_command() -> None:
    d = ScipDevice(DeviceConfig(), faults=Faults(wedge_on_unsupported=True))
    assert d.receive(b"ME0044072501000\n", 0.0) == b"ME0044072501000\n0Ee\n\n"
    assert d.wedged and d.receive(b"VV\nRS\n", 0.1) == b""
    assert ScipDevice().receive(b"ME0044072501000\nQT\n", 0.0).endswith(b"QT\n00P\n\n")


# --- initial states ---


def test_initial_streaming_sends_stale_scans_unasked() -> None:
    h = host(period=0.01, initial_state="streaming", stale_command="MD0044072501000;old")
    scans = h.until(0.035)
    assert [r.echo for r in scans] == ["MD0044072501000;old"] * 3
    assert h.send("QT")[-1].status == "00" and not h.device.streaming


def test_initial_time_adjust_refuses_until_tm2() -> None:
    h = host(initial_state="time_adjust")
    assert h.one("QT").status == "0E"
    assert h.one("TM2").status == "00"
    assert h.one("QT").status == "00"


def test_initial_scip1_needs_scip2_command() -> None:
    d = ScipDevice(DeviceConfig(initial_state="scip1"))
    assert d.receive(b"QT\n", 0.0) == b"QT\nE\n\n"
    out = d.receive(b"SCIP2.0\n", 0.0)
    assert out == b"SCIP2.0\n0\n\n"
    assert isinstance(parse_reply(out[:-2]), StatusReply)
    assert d.receive(b"BM\n", 0.0) == b"BM\n00P\n\n"


def test_config_is_validated() -> None:
    for bad in (
        {"period": 0.0},
        {"clock_start": WRAP},
        {"initial_state": "asleep"},
        {"qt_inflight": 1.5},
        {"stale_command": "GD0044072501"},
        {"serial": ""},
        {"serial": "H1;2"},  # ';' ends a SCIP info field
        {"serial": "H 1"},
        {"serial": "H" * 33},
    ):
        with pytest.raises(ValueError):
            DeviceConfig(**bad)


# --- data ---


def test_cluster_merging_takes_min_valid_distance() -> None:
    v = [100, 5, 200, 0, 0, 7, 300, 50, 60, 1000]
    assert list(merge_clusters(v, 3)) == [100, 0, 50, 1000]
    assert list(merge_clusters(v, 1)) == v
    assert list(merge_clusters([7, 6, 0], 2)) == [6, 0]
    h = host(world=Fixed(dict(zip(range(44, 54), v, strict=True))))
    h.send("BM")
    h.send("GD0044005303")
    (r,) = h.until(0.1)
    assert isinstance(r, ScanReply) and list(r.values) == [100, 0, 50, 1000]


def test_md_scan_is_byte_exact() -> None:
    h = host(world=Fixed({384: 20, 385: 5600, 386: 0, 387: 1234}), clock_start=16_777_000)
    h.send("MD0384038701001", at=0.0)  # the scan starting at t = 0.1 is sent at 0.2
    h.until(0.2)
    # ack, then: echo with remaining 00, 99b, time 16 777 100 ms, one data line + sum, LF LF
    want = b"MD0384038701001\n00P\n\nMD0384038701000\n99b\noolX" + b"R\n00D1GP0000CBa\n\n"
    assert bytes(h.raw) == want.replace(b"oolXR", _stamp(16_777_100))


def _stamp(ms: int) -> bytes:
    chars = bytes(((ms >> s) & 0x3F) + 0x30 for s in (18, 12, 6, 0))
    return chars + bytes(((sum(chars) & 0x3F) + 0x30,))


def test_gd_reproduces_the_real_fixture_byte_for_byte() -> None:
    real = (FIXTURES / "urg04lx_aist_gd_0044_0725_01.bin").read_bytes()
    parsed = parse_reply(real[:-2])
    assert isinstance(parsed, ScanReply)
    world = Fixed(dict(zip(range(44, 726), parsed.values.tolist(), strict=True)))
    h = host(world=world, clock_start=parsed.timestamp_ms)
    h.send("BM")
    h.raw.clear()
    h.send("GD0044072501", at=0.05)
    h.until(0.1)
    assert bytes(h.raw) == real and len(real) == 2134


FUZZ_COMMANDS = [
    *("VV", "PP", "II", "BM", "QT", "RS", "TM0", "TM1", "TM2", "SCIP2.0", "XX", "CR00", "HS1"),
    *("BM;bad/", "GD0044072501", "GS0100020004", "MD0044072501003", "MS0000076810000"),
]


@settings(max_examples=60, deadline=None)
@given(
    cmds=st.lists(
        st.sampled_from([*FUZZ_COMMANDS, "QT;" + "a" * 20, "MD0044072501000;t"]),
        max_size=12,
    ),
    chunk=st.integers(1, 40),
    gap=st.floats(0.0, 0.25),
)
def test_every_reply_parses(cmds: list[str], chunk: int, gap: float) -> None:
    """Whatever the host sends, in whatever pieces, every byte out is a valid reply."""
    d = ScipDevice(DeviceConfig(period=0.05, seed=1))
    p = ReplyParser()
    data = "".join(c + "\n" for c in cmds).encode()
    now, out = 0.0, bytearray()
    for i in range(0, len(data), chunk):
        now += gap
        out += d.receive(data[i : i + chunk], now)
    while (dl := d.next_deadline()) is not None and dl < now + 1.0:
        out += d.poll(dl)
    p.feed(bytes(out))
    answered = []
    while (r := p.next_reply()) is not None:
        if not (isinstance(r, ScanReply) and r.status == "99"):
            answered.append(r.echo)
    assert p.buffered == 0
    assert answered == cmds  # one reply per command, in order, stream scans aside


# --- world ---


def wall_world(**kw: object) -> World:
    return World(walls=(Wall(((2.0, -5.0), (2.0, 5.0))),), **kw)  # type: ignore[arg-type]


def test_wall_at_known_distance() -> None:
    v = wall_world().measure(0.0, 0.1)
    assert v[384] == 2000
    step30 = 384 + round(30 / (360 / 1024))  # 85 steps = 29.88°
    assert v[step30] == round(2000 / math.cos(math.radians(85 * 360 / 1024)))
    assert v[43] == 19 and v[726] == 19  # outside AMIN..AMAX


def test_pose_moves_the_scanner() -> None:
    assert wall_world(pose=Pose(0.5, 0.0, 0.0)).measure(0.0, 0.1)[384] == 1500
    turned = wall_world(pose=Pose(0.0, -1.0, math.pi / 2))  # now facing +y: wall to the right
    assert turned.measure(0.0, 0.1)[384 - 256] == 2000


def test_circles_and_rotated_boxes() -> None:
    assert World(circles=(Circle((3.0, 0.0), 0.5),)).measure(0, 0.1)[384] == 2500
    diamond = World(boxes=(Box((3.0, 0.0), (1.0, 1.0), math.radians(45)),))
    assert diamond.measure(0, 0.1)[384] == round(1000 * (3 - math.sqrt(0.5)))


def test_nothing_in_range_is_code_0() -> None:
    v = World(walls=(Wall(((6.0, -1.0), (6.0, 1.0))),)).measure(0, 0.1)
    assert v[384] == 0  # the wall at 6 m is beyond DMAX
    assert World().measure(0, 0.1)[384] == 0


def test_noise_stays_within_spec() -> None:
    rng = np.random.default_rng(7)
    world = World(
        walls=(Wall(((2.0, -5.0), (2.0, 5.0))),),
        circles=(Circle((-0.8, 0.0), 0.1),),
        optics=default_world().optics.__class__(dropout=0.0),
    )
    scans = np.array([world.measure(0, 0.1, rng) for _ in range(50)])
    assert np.all(np.abs(scans[:, 384] - 2000) <= 60) and np.std(scans[:, 384]) > 5
    behind = 384 + 512 - 1024  # -> angle -180°: the pillar at 0.7 m is outside the view
    assert behind < 44
    near = World(walls=(Wall(((0.5, -5.0), (0.5, 5.0))),), optics=world.optics)
    assert np.all(np.abs(np.array([near.measure(0, 0.1, rng)[384] for _ in range(50)]) - 500) <= 30)


def _step_towards(x: float, y: float) -> int:
    return 384 + round(math.degrees(math.atan2(y, x)) / (360 / 1024))


def test_default_world_doorway_gives_code_0() -> None:
    w = default_world()
    for t in (0.0, 3.0, 7.0):
        v = w.measure(t, 0.1)
        assert v[_step_towards(2.5, 3.0)] == 0
        assert v[_step_towards(1.0, 3.0)] > 20  # the wall beside it is in range


def test_default_world_dark_surface_gives_error_codes() -> None:
    w = default_world()
    exact = w.measure(0.0, 0.1)
    steps = range(_step_towards(0.5, -2.98), _step_towards(1.0, -2.98) + 1)
    assert {int(exact[s]) for s in steps} <= {6, 7} and len(steps) > 10
    assert exact[_step_towards(-0.5, -2.98)] > 2900  # plain wall beside the panel
    noisy = np.array([w.measure(t, 0.1, np.random.default_rng(1)) for t in (0.0, 0.1)])
    assert np.mean(noisy[:, list(steps)] < 20) > 0.5


def test_default_world_person_moves() -> None:
    w = default_world()
    s = _step_towards(1.0, 0.3)
    at0, at2 = w.measure(0.0, 0.1)[s], w.measure(2.0, 0.1)[s]
    assert 700 < at0 < 900  # the person at (1.0, 0.3), r = 0.2
    assert at2 > 3000  # gone: the beam reaches the far wall
    mover = w.movers[0]
    assert np.allclose(mover.position(2.0), (2.0, 0.3))
    assert np.allclose(mover.position(2.0 + 5.8 / 0.5), (2.0, 0.3))  # the loop repeats


def test_default_world_error_sprinkle_is_realistic() -> None:
    v = default_world().measure(0.0, 0.1, np.random.default_rng(0))[44:726]
    codes = v[v < 20]
    assert 30 < len(codes) < 150 and set(codes.tolist()) <= {0, 6, 7}
    assert {0, 6, 7} <= set(codes.tolist())


def test_world_file_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "room.json"
    path.write_text(json.dumps(default_world().to_dict()))
    loaded = load_world(path)
    assert np.array_equal(loaded.measure(1.5, 0.1), default_world().measure(1.5, 0.1))
    mover = Mover(((0.0, 1.0),), 0.3, 0.0)
    assert world_from_dict({"movers": [{"path": [[0, 1]], "radius": 0.3, "speed": 0}]}) == World(
        movers=(mover,)
    )


def test_documented_world_example_is_the_default_room() -> None:
    doc = (ROOT / "docs" / "emulator.md").read_text()
    block = doc.split("## World files", 1)[1].split("```json\n", 1)[1].split("```", 1)[0]
    example = world_from_dict(json.loads(block))
    legs = tuple(c for c in default_world().circles if c.radius == 0.025)
    assert len(legs) == 4
    with_legs = World(
        example.walls, example.boxes, legs + example.circles, example.movers, example.pose
    )
    assert np.array_equal(with_legs.measure(2.0, 0.1), default_world().measure(2.0, 0.1))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[1, 2]", "JSON object"),
        ("{", "invalid JSON"),
        ('{"walls": [{"closed": true}]}', "missing key"),
        ('{"circles": [{"center": [0, 0], "radius": -1}]}', "positive"),
        ('{"boxes": [{"center": [0], "size": [1, 1]}]}', "[x, y]"),
        ('{"wals": []}', "unknown world keys"),
    ],
)
def test_bad_world_files_say_why(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        load_world(path)


# --- faults ---


def stream_host(faults: Faults, n: int = 0, period: float = 0.01) -> Host:
    h = Host(ScipDevice(DeviceConfig(period=period, qt_inflight=0.0), faults=faults))
    h.send(f"MD0044072501{n:03d}", at=0.0)
    h.raw.clear()
    return h


def test_corrupt_next_scans_fail_their_checksum() -> None:
    faults = Faults()
    h = stream_host(faults, n=0)
    faults.corrupt_next(2)
    h.device.poll(0.0)
    data = h.device.poll(0.055)  # 4 scans: 0.02 .. 0.05
    good, bad = parse_all(data)
    assert len(bad) == 2 and all(isinstance(e, ChecksumError) for e in bad)
    assert len(good) == 2
    s = h.device.stats.snapshot()
    assert (s.scans_sent, s.clean_scans_sent, s.corrupted_scans) == (4, 2, 2)


def test_corrupt_rate_matches_clean_count() -> None:
    faults = Faults(corrupt_rate=0.3, seed=5)
    h = stream_host(faults)
    good, bad = parse_all(h.device.poll(1.015))
    s = h.device.stats.snapshot()
    assert s.scans_sent == 100 and 10 < s.corrupted_scans < 50
    assert len(good) == s.clean_scans_sent and len(bad) == s.corrupted_scans


def test_dropped_terminator_merges_two_replies() -> None:
    faults = Faults()
    h = stream_host(faults)
    faults.drop_terminator_next()
    data = h.device.poll(0.045)  # 3 scans (0.02, 0.03, 0.04), the first without its LF LF
    assert data.count(b"\n\n") == 2
    good, bad = parse_all(data)
    assert len(bad) == 1 and "MD0044072501000" in str(bad[0])  # the next echo, read as data
    assert [r.timestamp_ms for r in good if isinstance(r, ScanReply)] == [30]
    s = h.device.stats.snapshot()
    assert (s.scans_sent, s.clean_scans_sent, s.dropped_terminators) == (3, 1, 1)


def test_hardware_error_replaces_a_scan_and_stops_the_stream() -> None:
    faults = Faults()
    h = stream_host(faults, n=5)
    h.until(0.035)  # 2 scans
    faults.hardware_error_next("50")
    (err,) = h.until(0.045)
    assert (err.echo, err.status) == ("MD0044072501002", "50")
    assert bytes(h.raw).endswith(b"MD0044072501002\n50U\n\n")
    assert not h.device.streaming and not h.device.laser_on and h.until(1.0) == []
    assert h.device.stats.snapshot().errors_injected == 1
    with pytest.raises(ValueError):
        faults.hardware_error_next("00")


def test_stall_sends_a_partial_line_then_nothing() -> None:
    faults = Faults()
    h = stream_host(faults, period=0.1)
    faults.stall_next(0.5)
    part = h.device.poll(0.2)  # the first scan is due at 0.2
    assert part and not part.endswith(b"\n") and b"\n\n" not in part
    assert h.device.next_deadline() == pytest.approx(0.7)
    assert h.device.receive(b"II\n", 0.5) == b""  # frozen: nothing out, input waits
    rest = h.device.poll(0.7)
    good, bad = parse_all(part + rest)
    assert not bad and [r.command for r in good] == ["MD", "II"]
    later = h.until(0.95)  # scans due during the stall were lost; the stream goes on
    assert stamps_of(later) == [700, 800]
    assert h.device.stats.snapshot().stalls == 1


def test_stall_holds_everything_after_the_cut() -> None:
    faults = Faults()
    h = stream_host(faults, period=0.1)
    h.until(0.25)
    faults.inflight_before_next_qt()
    faults.stall_next(0.5)
    part = h.device.receive(b"QT\n", 0.25)  # the in-flight scan stalls; QT's reply waits
    assert b"QT" not in part and not part.endswith(b"\n\n")
    rest = h.device.poll(0.75)
    good, bad = parse_all(part + rest)
    assert not bad and [(r.command, r.status) for r in good] == [("MD", "99"), ("QT", "00")]


def test_laser_fault() -> None:
    d = ScipDevice(DeviceConfig(), faults=Faults(laser_fault=True))
    assert d.receive(b"BM\n", 0.0) == b"BM\n01Q\n\n"
    assert d.receive(b"GD0044072501\n", 0.0) == b"GD0044072501\n10Q\n\n"


def _sums_match(data: bytes) -> bool:
    """Whether every line of every scan reply but the echo carries a right check character."""
    lines = [ln for reply in data.split(b"\n\n") for ln in reply.split(b"\n")[1:]]
    return all((sum(ln[:-1]) & 0x3F) + 0x30 == ln[-1] for ln in lines)


@pytest.mark.parametrize("line", ["data", "timestamp"])
def test_bad_char_keeps_every_sum_right(line: str) -> None:
    faults = Faults()
    h = stream_host(faults)
    faults.bad_char_next(2, line=line)  # type: ignore[arg-type]
    data = h.device.poll(0.055)  # 4 scans: 0.02 .. 0.05
    assert _sums_match(data)
    good, bad = parse_all(data)
    assert len(good) == 2 and len(bad) == 2 and all(isinstance(e, DataError) for e in bad)
    stamps = [reply.split(b"\n")[2][:-1] for reply in data.split(b"\n\n") if reply]
    damaged = [any(not 0x30 <= c <= 0x6F for c in stamp) for stamp in stamps]
    assert damaged.count(True) == (2 if line == "timestamp" else 0)
    s = h.device.stats.snapshot()
    assert (s.scans_sent, s.clean_scans_sent, s.bad_char_scans, s.corrupted_scans) == (4, 2, 2, 0)
    with pytest.raises(ValueError):
        faults.bad_char_next(1, line="echo")  # type: ignore[arg-type]


def test_bad_char_scans_are_chosen_by_number() -> None:
    h = stream_host(Faults(bad_char_scans=[2, 4]))
    good, bad = parse_all(h.device.poll(0.065))  # scans 1..5
    assert [r.timestamp_ms for r in good if isinstance(r, ScanReply)] == [10, 30, 50]
    assert len(bad) == 2 and h.device.stats.snapshot().bad_char_scans == 2


def test_short_scan_has_right_sums_and_a_wrong_count() -> None:
    faults = Faults()
    h = stream_host(faults)
    faults.short_scan_next()
    data = h.device.poll(0.035)  # 2 scans
    assert _sums_match(data)
    good, bad = parse_all(data)
    assert len(good) == 1 and len(bad) == 1 and isinstance(bad[0], FramingError)
    assert "2043 data characters, expected 2046" in str(bad[0])
    assert h.device.stats.snapshot().short_scans == 1


def test_bad_pp_for_the_first_k_requests_then_sane() -> None:
    h = host()
    h.device.faults.bad_pp_next(2)
    replies = [h.one("PP") for _ in range(3)]
    assert all(isinstance(r, InfoReply) and r.status == "00" for r in replies)
    amax = [r.fields["AMAX"] for r in replies if isinstance(r, InfoReply)]
    assert amax == ["10000", "10000", "725"]
    assert b"AMAX:10000;" in h.raw  # a well-formed line: ParseReply checked its sum
    assert h.device.stats.snapshot().bad_pp_replies == 2
    d = ScipDevice(DeviceConfig(), faults=Faults(bad_pp=1))
    d.faults.bad_pp_next(1, DMIN="6000")
    first, second = (parse_reply(d.receive(b"PP\n", 0.0)[:-2]) for _ in range(2))
    assert isinstance(first, InfoReply) and first.fields["AMAX"] == "10000"
    assert isinstance(second, InfoReply) and second.fields["DMIN"] == "6000"
    assert second.fields["AMAX"] == "725"
