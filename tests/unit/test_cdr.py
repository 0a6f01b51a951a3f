"""Our CDR encoder and decoder against an independent implementation: rosbags' serializer.

Every case is compared byte for byte (ours == rosbags') and decoded both ways (rosbags reads
ours, we read rosbags'). The edge cases are the ones that break hand-written CDR: frame ids of
every length modulo 8 (the padding before OccupancyGrid's first float64 moves with them), empty
sequences, +inf/NaN ranges, non-square grids, big-endian input and truncated input. Messages are
built and compared through their one declaration (tests/ros2_support.py), for every type we
produce: LaserScan, OccupancyGrid and TFMessage.
"""

from __future__ import annotations

import contextlib
import math
import struct
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_typestore

from common.messages import CellValues
from common.ros2 import messages as msgs
from common.ros2.cdr import CdrError, CdrReader, CdrWriter, deserialize, serialize
from common.ros2.conversions import (
    SCAN_FIELDS,
    beam_angles,
    grid_from_occupancy_grid,
    laser_scan_from_scan,
    occupancy_grid_from_grid,
    scan_from_laser_scan,
)
from common.ros2.schema import msgdef
from tests.golden import golden_grid, golden_scan_intensity, urg_scan
from tests.ros2_support import (
    assert_same,
    check_laser_scan,
    check_occupancy_grid,
    messages,
    to_rosbags,
)

TS = get_typestore(Stores.ROS2_JAZZY)

FRAMES = ["", "l", "ab", "map", "base", "laser", "laser_", "laser_l", "laser_li", "laser_lin"]


def rosbags_bytes(msg: Any, *, little_endian: bool = True) -> bytes:
    return bytes(TS.serialize_cdr(to_rosbags(msg, TS), msg.TYPE, little_endian=little_endian))


def check(m: Any) -> bytes:
    """Ours == rosbags' bytes; rosbags decodes ours; we decode ours back to the same."""
    ours = serialize(m)
    assert ours == rosbags_bytes(m)
    assert_same(m, TS.deserialize_cdr(ours, m.TYPE))
    back = deserialize(type(m), ours)
    assert_same(back, m)
    assert serialize(back) == ours
    return ours


SCAN_STAMP = msgs.Time(1, 2)
GRID_STAMP = msgs.Time(1_700_000_000, 999_999_999)


def some_scan(
    frame_id: str = "laser", n: int = 5, stamp: msgs.Time = SCAN_STAMP, **kw: Any
) -> msgs.LaserScan:
    limits = (-2.0862138, 2.0923498, 2 * math.pi / 1024, 0.1 / 1024, 0.1, 0.02, 5.6)
    fields: dict[str, Any] = {
        **dict(zip(SCAN_FIELDS, limits, strict=True)),
        "ranges": np.linspace(0.1, 5.0, n, dtype=np.float32),
        **kw,
    }
    return msgs.LaserScan(header=msgs.Header(stamp, frame_id), **fields)


def some_grid(
    frame_id: str = "map",
    width: int = 2,
    height: int = 3,
    *,
    stamp: msgs.Time = GRID_STAMP,
    resolution: float = 0.04,
    data: Any = None,
) -> msgs.OccupancyGrid:
    cells = (np.arange(width * height) % 102 - 1).astype(np.int8) if data is None else data
    info = msgs.MapMetaData(
        stamp, resolution, width, height, msgs.Pose(msgs.Point(-6.0, -6.0, 0.0))
    )
    return msgs.OccupancyGrid(header=msgs.Header(stamp, frame_id), info=info, data=cells)


def some_tf(frame_id: str = "base_link", child: str = "laser", n: int = 1) -> msgs.TFMessage:
    t = msgs.Transform(msgs.Vector3(0.2, -0.05, 0.1))
    return msgs.TFMessage(
        tuple(
            msgs.TransformStamped(msgs.Header(msgs.Time(5, 6), frame_id), child * (i + 1), t)
            for i in range(n)
        )
    )


# --- fixed cases -------------------------------------------------------------------------------


def test_research_examples_have_the_documented_sizes() -> None:
    """The two worked examples of the research notes: 80 and 110 bytes, header 00 01 00 00."""
    scan = check(some_scan("laser", 5))
    assert len(scan) == 80 and scan[:4] == b"\x00\x01\x00\x00"
    grid = check(some_grid("map", 2, 3))
    assert len(grid) == 110
    # body offset 36 → 4 zero bytes → the first float64 at body offset 40
    assert grid[4 + 36 : 4 + 40] == b"\x00" * 4
    assert struct.unpack_from("<d", grid, 4 + 40)[0] == -6.0


@pytest.mark.parametrize("frame_id", FRAMES)
@pytest.mark.parametrize("n", [0, 1, 3, 682])
def test_laser_scan_matches_rosbags_for_every_alignment(frame_id: str, n: int) -> None:
    check(some_scan(frame_id, n))


@pytest.mark.parametrize("frame_id", FRAMES)
@pytest.mark.parametrize(("width", "height"), [(1, 1), (2, 3), (7, 5), (300, 300), (13, 1)])
def test_occupancy_grid_matches_rosbags_for_every_alignment(
    frame_id: str, width: int, height: int
) -> None:
    check(some_grid(frame_id, width, height))


@pytest.mark.parametrize("frame_id", FRAMES)
@pytest.mark.parametrize("n", [0, 1, 3])
def test_tf_message_matches_rosbags_for_every_alignment(frame_id: str, n: int) -> None:
    check(some_tf(frame_id, "laser_" + frame_id, n))


def test_rep117_ranges_and_intensities() -> None:
    ranges = np.array([np.inf, np.nan, -np.inf, 0.0, 5.6, 1e-30, 3.4e38], np.float32)
    check(some_scan(ranges=ranges))
    check(some_scan(ranges=ranges, intensities=np.arange(7, dtype=np.float32)))
    check(some_scan(ranges=np.zeros(0, np.float32), intensities=np.ones(3, np.float32)))
    # NaN in the scalar fields too
    check(some_scan(angle_min=math.nan, range_max=math.inf, scan_time=-0.0))


def test_unicode_frame_ids_and_extreme_stamps() -> None:
    check(some_scan("λaser_ø", 4, stamp=msgs.Time(-(2**31), 0)))
    check(some_grid("kärta", 3, 2, stamp=msgs.Time(2**31 - 1, 2**32 - 1)))


def test_big_endian_input_decodes() -> None:
    for m in (some_scan("laser_", 9, intensities=np.ones(9, np.float32)), some_grid("abc", 4, 3)):
        be = rosbags_bytes(m, little_endian=False)
        assert be[:2] == b"\x00\x00"
        assert_same(deserialize(type(m), be), m)


@pytest.mark.parametrize("m", [some_scan("laser", 6), some_grid("m", 3, 2), some_tf(n=2)])
def test_every_truncation_is_a_cdr_error(m: Any) -> None:
    payload = serialize(m)
    for cut in range(len(payload)):
        with pytest.raises(CdrError):
            deserialize(type(m), payload[:cut])


def test_bad_payloads_are_cdr_errors() -> None:
    good = serialize(some_scan())
    with pytest.raises(CdrError, match="not plain CDR"):
        deserialize(msgs.LaserScan, b"\x00\x03\x00\x00" + good[4:])  # PL_CDR / XCDR2 is not ours
    with pytest.raises(CdrError, match="left over"):
        deserialize(msgs.LaserScan, good + bytes(8))
    huge = bytearray(good)
    struct.pack_into("<I", huge, 12, 2**31)  # frame_id length far beyond the buffer
    with pytest.raises(CdrError, match=r"header\.frame_id at byte 16 needs"):
        deserialize(msgs.LaserScan, bytes(huge))
    with pytest.raises(CdrError):
        serialize(some_scan(stamp=msgs.Time(2**31, 0)))  # sec beyond int32
    with pytest.raises(CdrError):
        serialize(some_scan("a\x00b"))
    with pytest.raises(CdrError):
        serialize(some_scan(range_max=1e39))  # beyond float32


def test_trailing_alignment_padding_is_accepted() -> None:
    good = serialize(some_grid("m", 3, 1))
    assert deserialize(msgs.OccupancyGrid, good + b"\x00\x00\x00").info.width == 3


def test_writer_reader_primitives_round_trip() -> None:
    w = CdrWriter()
    w.string("x")
    w.float64(1.5)
    w.int32(-7)
    w.sequence(np.array([1, 2], np.int8), "i1")
    w.sequence(np.array([0.5], np.float32), "<f4")
    data = w.getvalue()
    # body: len 2, "x\0" ends at 6, 2 pad bytes, float64 8..16, int32 16..20, count 20..24,
    # 2 bytes, 2 pad bytes, count 28..32, float32 32..36
    assert data[4:12] == b"\x02\x00\x00\x00x\x00\x00\x00" and len(data) == 4 + 36
    assert data[4 + 26 : 4 + 28] == b"\x00\x00"
    r = CdrReader(data)
    assert r.string() == "x" and r.float64() == 1.5 and r.int32() == -7
    assert r.sequence("i1").tolist() == [1, 2]
    assert r.sequence("f4").tolist() == [0.5]
    r.finish()


@pytest.mark.parametrize("store", ["ROS2_HUMBLE", "ROS2_IRON", "ROS2_JAZZY", "ROS2_KILTED"])
@pytest.mark.parametrize("cls", msgs.MESSAGE_TYPES)
def test_message_definitions_are_rosbags_own(store: str, cls: type[Any]) -> None:
    other = get_typestore(getattr(Stores, store))
    assert msgdef(cls) == other.generate_msgdef(cls.TYPE, ros_version=2)[0]


# --- from our messages -------------------------------------------------------------------------


def full_scan(seed: int) -> Any:
    """A whole URG-04LX scan (682 beams) with no-echo (+inf) and invalid (NaN) readings."""
    ranges = np.random.default_rng(seed).uniform(0.02, 5.6, 682).astype(np.float32)
    ranges[::7], ranges[::11] = np.inf, np.nan
    ranges[:4] = [5.6, 0.02, np.inf, np.nan]
    return urg_scan(ranges, seq=seed, stamp_ns=1_700_000_123_456_789_012)


def test_scan_v1_becomes_the_same_laser_scan() -> None:
    scan = full_scan(0)
    ros: Any = TS.deserialize_cdr(serialize(laser_scan_from_scan(scan)), msgs.LaserScan.TYPE)
    assert (ros.header.stamp.sec, ros.header.stamp.nanosec) == (1_700_000_123, 456_789_012)
    check_laser_scan(ros, scan)  # +inf and NaN kept, bit for bit; no intensities
    assert len(ros.intensities) == 0


def test_grid_v1_becomes_the_same_occupancy_grid() -> None:
    grid = replace(golden_grid(), frame_id="base_link", stamp_ns=1_700_000_000_000_000_001)
    ros: Any = TS.deserialize_cdr(
        serialize(occupancy_grid_from_grid(grid)), msgs.OccupancyGrid.TYPE
    )
    assert (ros.header.stamp.sec, ros.header.stamp.nanosec) == (1_700_000_000, 1)
    check_occupancy_grid(ros, grid)  # the stamp also as map_load_time, the origin pose, cells
    assert (ros.info.width, ros.info.height) == (4, 3) and ros.data.tolist() == grid.data.tolist()


def test_time_from_ns() -> None:
    assert msgs.Time.from_ns(1_500_000_000) == msgs.Time(1, 500_000_000)
    assert msgs.Time.from_ns(-1) == msgs.Time(-1, 999_999_999)  # ROS's normalised negative time
    assert msgs.Time.from_ns(-1).ns == -1


# --- generated cases ---------------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(msgs.MESSAGE_TYPES).flatmap(messages))
def test_fuzz_every_message_type_equals_rosbags(m: Any) -> None:
    check(m)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200), st.sampled_from(msgs.MESSAGE_TYPES))
def test_fuzz_garbage_decodes_or_raises_cdr_error(data: bytes, cls: type[Any]) -> None:
    for payload in (data, b"\x00\x01\x00\x00" + data):
        with contextlib.suppress(CdrError):
            deserialize(cls, payload)


# --- back to Scan v1 / Grid v1 (replay) ----------------------------------------------------------


@pytest.mark.parametrize(("ares", "afrt"), [(1024, 384), (1440, 540), (2880, 1140)])
@pytest.mark.parametrize("cluster", [1, 2, 3, 7, 64, 99])
@pytest.mark.parametrize("start", [0, 1, 44, 45, 383, 385])
def test_beam_angles_give_back_the_scanners_own_angles(
    ares: int, afrt: int, cluster: int, start: int
) -> None:
    from scanner_service.geometry import _angles

    count = (1080 - start) // cluster + 1
    original = _angles(afrt, ares, start, count, cluster)
    rebuilt = beam_angles(float(original[0]), cluster * 2.0 * math.pi / ares, count)
    assert rebuilt.dtype == np.float32
    np.testing.assert_array_equal(rebuilt, original)  # bit for bit, not just close


@settings(max_examples=200, deadline=None)
@given(
    st.floats(-4, 4, width=32),
    st.floats(2**-13, 2**-3, width=32) | st.floats(-(2**-3), -(2**-13), width=32),
    st.integers(0, 2000),
)
def test_beam_angles_are_angle_min_plus_i_increment(a0: float, inc: float, n: int) -> None:
    """Whatever lattice is found (or none), the angles are the ROS formula to float32 precision."""
    got = beam_angles(a0, inc, n).astype(np.float64)
    want = a0 + np.arange(n) * inc
    assert got.size == n
    if n:
        assert got[0] == np.float32(a0)
        tol = np.abs(np.spacing(np.float32(want))) * 2 + np.arange(n) * abs(inc) * 2**-23
        assert (np.abs(got - want) <= tol).all()


def test_scan_from_laser_scan_round_trip() -> None:
    scan = full_scan(7)
    back = scan_from_laser_scan(
        deserialize(msgs.LaserScan, serialize(laser_scan_from_scan(scan))), seq=0
    )
    assert back.stamp_ns == scan.stamp_ns and back.frame_id == "laser" and back.seq == 0
    np.testing.assert_array_equal(back.angles, scan.angles)
    np.testing.assert_array_equal(back.ranges, scan.ranges)
    assert (back.angle_min, back.angle_max) == (scan.angle_min, scan.angle_max)
    # float32 on the wire, the decimal they were on the way back: thresholds behave the same
    assert (back.range_min, back.range_max, back.scan_time) == (0.02, 5.6, 0.1)
    assert back.raw.size == 0 and back.device.model == ""


def test_intensities_become_the_laser_scans_and_come_back_value_for_value() -> None:
    """Scan v1's intensities (golden_scan_intensity: 18-bit device values) in the LaserScan,
    as rosbags reads it, and back in the Scan a replay makes of it; none stays none."""
    scan = golden_scan_intensity()
    payload = serialize(laser_scan_from_scan(scan))
    ros: Any = TS.deserialize_cdr(payload, msgs.LaserScan.TYPE)
    check_laser_scan(ros, scan)
    assert ros.intensities.tolist() == scan.intensities.tolist()
    back = scan_from_laser_scan(deserialize(msgs.LaserScan, payload), seq=0)
    assert back.intensities.tolist() == scan.intensities.tolist()
    odd = replace(laser_scan_from_scan(scan), intensities=np.ones(3, np.float32))
    assert scan_from_laser_scan(odd, seq=0).intensities.size == 0  # not one per range: dropped


def test_grid_from_occupancy_grid() -> None:
    m = some_grid("laser", 4, 3, resolution=0.04)
    g = grid_from_occupancy_grid(deserialize(msgs.OccupancyGrid, serialize(m)), seq=2)
    assert (g.width, g.height, g.resolution, g.position) == (4, 3, 0.04, (-6.0, -6.0, 0.0))
    assert g.stamp_ns == m.header.stamp.ns and g.seq == 2 and g.values == CellValues()
    np.testing.assert_array_equal(g.data, m.data)
    with pytest.raises(ValueError, match="cells for"):
        grid_from_occupancy_grid(some_grid(width=4, height=3, data=np.zeros(5, np.int8)), seq=0)
    with pytest.raises(ValueError, match="grid size"):
        grid_from_occupancy_grid(some_grid(width=0, height=3, data=np.zeros(0, np.int8)), seq=0)
