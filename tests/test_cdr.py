"""Our CDR encoder and decoder against an independent implementation: rosbags' serializer.

Every case is compared byte for byte (ours == rosbags') and decoded both ways (rosbags reads
ours, we read rosbags'). The edge cases are the ones that break hand-written CDR: frame ids of
every length modulo 8 (the padding before OccupancyGrid's first float64 moves with them), empty
sequences, +inf/NaN ranges, non-square grids, big-endian input and truncated input.
"""

from __future__ import annotations

import contextlib
import math
import struct
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_typestore

from common.cdr import CdrError, CdrReader, CdrWriter
from common.messages import CellValues, Grid, Scan
from common.ros2 import (
    LASER_SCAN,
    LASER_SCAN_MSGDEF,
    OCCUPANCY_GRID,
    OCCUPANCY_GRID_MSGDEF,
    LaserScan,
    OccupancyGrid,
    Time,
    beam_angles,
    decode_laser_scan,
    decode_occupancy_grid,
    encode_laser_scan,
    encode_occupancy_grid,
    grid_from_occupancy_grid,
    laser_scan_from_scan,
    occupancy_grid_from_grid,
    scan_from_laser_scan,
)

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types

FRAMES = ["", "l", "ab", "map", "base", "laser", "laser_", "laser_l", "laser_li", "laser_lin"]


# --- building the same message on both sides ------------------------------------------------


def ros_header(stamp: Time, frame_id: str) -> Any:
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=stamp.sec, nanosec=stamp.nanosec),
        frame_id=frame_id,
    )


def ros_scan(m: LaserScan) -> Any:
    return T[LASER_SCAN](
        header=ros_header(m.stamp, m.frame_id),
        angle_min=m.angle_min,
        angle_max=m.angle_max,
        angle_increment=m.angle_increment,
        time_increment=m.time_increment,
        scan_time=m.scan_time,
        range_min=m.range_min,
        range_max=m.range_max,
        ranges=np.asarray(m.ranges, np.float32),
        intensities=np.asarray(m.intensities, np.float32),
    )


def ros_grid(m: OccupancyGrid) -> Any:
    return T[OCCUPANCY_GRID](
        header=ros_header(m.stamp, m.frame_id),
        info=T["nav_msgs/msg/MapMetaData"](
            map_load_time=T["builtin_interfaces/msg/Time"](
                sec=m.map_load_time.sec, nanosec=m.map_load_time.nanosec
            ),
            resolution=m.resolution,
            width=m.width,
            height=m.height,
            origin=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](
                    x=m.position[0], y=m.position[1], z=m.position[2]
                ),
                orientation=T["geometry_msgs/msg/Quaternion"](
                    x=m.orientation[0], y=m.orientation[1], z=m.orientation[2], w=m.orientation[3]
                ),
            ),
        ),
        data=np.asarray(m.data, np.int8),
    )


def rosbags_bytes(msg: Any, typename: str, *, little_endian: bool = True) -> bytes:
    return bytes(TS.serialize_cdr(msg, typename, little_endian=little_endian))


def same_f32(a: float, b: float) -> bool:
    """Equal as float32 (NaN equals NaN)."""
    x, y = np.float32(a), np.float32(b)
    return bool(x == y or (np.isnan(x) and np.isnan(y)))


def assert_scan_equal(ours: LaserScan, theirs: Any) -> None:
    assert theirs.header.stamp.sec == ours.stamp.sec
    assert theirs.header.stamp.nanosec == ours.stamp.nanosec
    assert theirs.header.frame_id == ours.frame_id
    for name in (
        "angle_min",
        "angle_max",
        "angle_increment",
        "time_increment",
        "scan_time",
        "range_min",
        "range_max",
    ):
        assert same_f32(getattr(theirs, name), getattr(ours, name)), name
    np.testing.assert_array_equal(theirs.ranges, np.asarray(ours.ranges, np.float32))
    np.testing.assert_array_equal(theirs.intensities, np.asarray(ours.intensities, np.float32))


def assert_grid_equal(ours: OccupancyGrid, theirs: Any) -> None:
    assert (theirs.header.stamp.sec, theirs.header.stamp.nanosec) == (
        ours.stamp.sec,
        ours.stamp.nanosec,
    )
    assert theirs.header.frame_id == ours.frame_id
    info = theirs.info
    assert (info.map_load_time.sec, info.map_load_time.nanosec) == (
        ours.map_load_time.sec,
        ours.map_load_time.nanosec,
    )
    assert same_f32(info.resolution, ours.resolution)
    assert (info.width, info.height) == (ours.width, ours.height)
    p, o = info.origin.position, info.origin.orientation
    assert (p.x, p.y, p.z) == ours.position
    assert (o.x, o.y, o.z, o.w) == ours.orientation
    np.testing.assert_array_equal(theirs.data, ours.data)


def check_scan(m: LaserScan) -> bytes:
    ours = encode_laser_scan(m)
    assert ours == rosbags_bytes(ros_scan(m), LASER_SCAN)
    assert_scan_equal(m, TS.deserialize_cdr(ours, LASER_SCAN))
    back = decode_laser_scan(ours)
    assert_scan_equal(back, ros_scan(m))
    assert encode_laser_scan(back) == ours
    return ours


def check_grid(m: OccupancyGrid) -> bytes:
    ours = encode_occupancy_grid(m)
    assert ours == rosbags_bytes(ros_grid(m), OCCUPANCY_GRID)
    assert_grid_equal(m, TS.deserialize_cdr(ours, OCCUPANCY_GRID))
    back = decode_occupancy_grid(ours)
    assert_grid_equal(back, ros_grid(m))
    assert encode_occupancy_grid(back) == ours
    return ours


def some_scan(frame_id: str = "laser", n: int = 5, **kw: Any) -> LaserScan:
    fields: dict[str, Any] = {
        "stamp": Time(1, 2),
        "frame_id": frame_id,
        "angle_min": -2.0862138,
        "angle_max": 2.0923498,
        "angle_increment": 2 * math.pi / 1024,
        "time_increment": 0.1 / 1024,
        "scan_time": 0.1,
        "range_min": 0.02,
        "range_max": 5.6,
        "ranges": np.linspace(0.1, 5.0, n, dtype=np.float32),
    }
    fields.update(kw)
    return LaserScan(**fields)


def some_grid(frame_id: str = "map", width: int = 2, height: int = 3, **kw: Any) -> OccupancyGrid:
    fields: dict[str, Any] = {
        "stamp": Time(1_700_000_000, 999_999_999),
        "frame_id": frame_id,
        "map_load_time": Time(1_700_000_000, 999_999_999),
        "resolution": 0.04,
        "width": width,
        "height": height,
        "position": (-6.0, -6.0, 0.0),
        "orientation": (0.0, 0.0, 0.0, 1.0),
        "data": (np.arange(width * height) % 102 - 1).astype(np.int8),
    }
    fields.update(kw)
    return OccupancyGrid(**fields)


# --- fixed cases -------------------------------------------------------------------------------


def test_research_examples_have_the_documented_sizes() -> None:
    """The two worked examples of the research notes: 80 and 110 bytes, header 00 01 00 00."""
    scan = check_scan(some_scan("laser", 5))
    assert len(scan) == 80 and scan[:4] == b"\x00\x01\x00\x00"
    grid = check_grid(some_grid("map", 2, 3))
    assert len(grid) == 110
    # body offset 36 → 4 zero bytes → the first float64 at body offset 40
    assert grid[4 + 36 : 4 + 40] == b"\x00" * 4
    assert struct.unpack_from("<d", grid, 4 + 40)[0] == -6.0


@pytest.mark.parametrize("frame_id", FRAMES)
@pytest.mark.parametrize("n", [0, 1, 3, 682])
def test_laser_scan_matches_rosbags_for_every_alignment(frame_id: str, n: int) -> None:
    check_scan(some_scan(frame_id, n))


@pytest.mark.parametrize("frame_id", FRAMES)
@pytest.mark.parametrize(("width", "height"), [(1, 1), (2, 3), (7, 5), (300, 300), (13, 1)])
def test_occupancy_grid_matches_rosbags_for_every_alignment(
    frame_id: str, width: int, height: int
) -> None:
    check_grid(some_grid(frame_id, width, height))


def test_rep117_ranges_and_intensities() -> None:
    ranges = np.array([np.inf, np.nan, -np.inf, 0.0, 5.6, 1e-30, 3.4e38], np.float32)
    check_scan(some_scan(ranges=ranges))
    check_scan(some_scan(ranges=ranges, intensities=np.arange(7, dtype=np.float32)))
    check_scan(some_scan(ranges=np.zeros(0, np.float32), intensities=np.ones(3, np.float32)))
    # NaN in the scalar fields too
    check_scan(some_scan(angle_min=math.nan, range_max=math.inf, scan_time=-0.0))


def test_unicode_frame_ids_and_extreme_stamps() -> None:
    check_scan(some_scan("λaser_ø", 4, stamp=Time(-(2**31), 0)))
    check_grid(some_grid("kärta", 3, 2, stamp=Time(2**31 - 1, 2**32 - 1)))


def test_big_endian_input_decodes() -> None:
    m = some_scan("laser_", 9, intensities=np.ones(9, np.float32))
    be = rosbags_bytes(ros_scan(m), LASER_SCAN, little_endian=False)
    assert be[:2] == b"\x00\x00"
    assert_scan_equal(decode_laser_scan(be), ros_scan(m))
    g = some_grid("abc", 4, 3)
    be = rosbags_bytes(ros_grid(g), OCCUPANCY_GRID, little_endian=False)
    assert_grid_equal(decode_occupancy_grid(be), ros_grid(g))


def test_every_truncation_is_a_cdr_error() -> None:
    for payload, decode in (
        (encode_laser_scan(some_scan("laser", 6)), decode_laser_scan),
        (encode_occupancy_grid(some_grid("m", 3, 2)), decode_occupancy_grid),
    ):
        for cut in range(len(payload)):
            with pytest.raises(CdrError):
                decode(payload[:cut])


def test_bad_payloads_are_cdr_errors() -> None:
    good = encode_laser_scan(some_scan())
    with pytest.raises(CdrError, match="not plain CDR"):
        decode_laser_scan(b"\x00\x03\x00\x00" + good[4:])  # PL_CDR / XCDR2 is not ours
    with pytest.raises(CdrError, match="left over"):
        decode_laser_scan(good + bytes(8))
    huge = bytearray(good)
    struct.pack_into("<I", huge, 12, 2**31)  # frame_id length far beyond the buffer
    with pytest.raises(CdrError, match="needs"):
        decode_laser_scan(bytes(huge))
    with pytest.raises(CdrError):
        encode_laser_scan(some_scan(stamp=Time(2**31, 0)))  # sec beyond int32
    with pytest.raises(CdrError):
        encode_laser_scan(some_scan("a\x00b"))
    with pytest.raises(CdrError):
        encode_laser_scan(some_scan(range_max=1e39))  # beyond float32


def test_trailing_alignment_padding_is_accepted() -> None:
    good = encode_occupancy_grid(some_grid("m", 3, 1))
    assert decode_occupancy_grid(good + b"\x00\x00\x00").width == 3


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


def test_message_definitions_are_rosbags_own() -> None:
    assert TS.generate_msgdef(LASER_SCAN, ros_version=2)[0] == LASER_SCAN_MSGDEF
    assert TS.generate_msgdef(OCCUPANCY_GRID, ros_version=2)[0] == OCCUPANCY_GRID_MSGDEF
    for store in ("ROS2_HUMBLE", "ROS2_IRON", "ROS2_KILTED"):
        other = get_typestore(getattr(Stores, store))
        assert other.generate_msgdef(LASER_SCAN, ros_version=2)[0] == LASER_SCAN_MSGDEF
        assert other.generate_msgdef(OCCUPANCY_GRID, ros_version=2)[0] == OCCUPANCY_GRID_MSGDEF


# --- from our messages -------------------------------------------------------------------------


def test_scan_v1_becomes_the_same_laser_scan() -> None:
    angles = ((np.arange(44, 726) - 384) * (2 * np.pi / 1024)).astype(np.float32)
    ranges = np.random.default_rng(0).uniform(0.02, 5.6, angles.size).astype(np.float32)
    ranges[::7], ranges[::11] = np.inf, np.nan
    scan = Scan(
        seq=3,
        stamp_ns=1_700_000_123_456_789_012,
        frame_id="laser",
        angle_min=float(angles[0]),
        angle_max=float(angles[-1]),
        angle_increment=2 * math.pi / 1024,
        time_increment=0.1 / 1024,
        scan_time=0.1,
        range_min=0.02,
        range_max=5.6,
        ranges=ranges,
        angles=angles,
    )
    payload = encode_laser_scan(laser_scan_from_scan(scan))
    ros = TS.deserialize_cdr(payload, LASER_SCAN)
    assert (ros.header.stamp.sec, ros.header.stamp.nanosec) == (1_700_000_123, 456_789_012)
    assert ros.header.frame_id == "laser"
    assert ros.angle_min == angles[0] and ros.angle_max == angles[-1]
    assert same_f32(ros.angle_increment, scan.angle_increment)
    assert same_f32(ros.range_max, 5.6) and same_f32(ros.scan_time, 0.1)
    np.testing.assert_array_equal(ros.ranges, ranges)  # +inf and NaN kept, bit for bit
    assert ros.intensities.size == 0


def test_grid_v1_becomes_the_same_occupancy_grid() -> None:
    data = np.random.default_rng(1).integers(-1, 101, 7 * 5).astype(np.int8)
    grid = Grid(
        seq=9,
        stamp_ns=1_700_000_000_000_000_001,
        frame_id="base_link",
        resolution=0.04,
        width=7,
        height=5,
        position=(-0.14, -0.1, 0.0),
        data=data,
        scan_seq=4,
    )
    ros = TS.deserialize_cdr(encode_occupancy_grid(occupancy_grid_from_grid(grid)), OCCUPANCY_GRID)
    assert (ros.header.stamp.sec, ros.header.stamp.nanosec) == (1_700_000_000, 1)
    assert ros.info.map_load_time == ros.header.stamp
    assert ros.header.frame_id == "base_link"
    assert (ros.info.width, ros.info.height) == (7, 5) and same_f32(ros.info.resolution, 0.04)
    p, o = ros.info.origin.position, ros.info.origin.orientation
    assert (p.x, p.y, p.z, o.x, o.y, o.z, o.w) == (-0.14, -0.1, 0.0, 0.0, 0.0, 0.0, 1.0)
    np.testing.assert_array_equal(ros.data, data)


def test_time_from_ns() -> None:
    assert Time.from_ns(1_500_000_000) == Time(1, 500_000_000)
    assert Time.from_ns(-1) == Time(-1, 999_999_999)  # ROS's normalised negative time
    assert Time.from_ns(-1).ns == -1


# --- generated cases ---------------------------------------------------------------------------

f32s = st.floats(width=32, allow_nan=True, allow_infinity=True)
f64s = st.floats(allow_nan=False, allow_infinity=True)
frames = st.text(max_size=24).filter(lambda s: "\x00" not in s)
times = st.builds(Time, st.integers(-(2**31), 2**31 - 1), st.integers(0, 2**32 - 1))


def f32_arrays(max_size: int) -> st.SearchStrategy[np.ndarray]:
    return st.lists(f32s, max_size=max_size).map(lambda xs: np.array(xs, np.float32))


scans = st.builds(
    LaserScan,
    stamp=times,
    frame_id=frames,
    angle_min=f32s,
    angle_max=f32s,
    angle_increment=f32s,
    time_increment=f32s,
    scan_time=f32s,
    range_min=f32s,
    range_max=f32s,
    ranges=f32_arrays(40),
    intensities=f32_arrays(5),
)


@st.composite
def grids(draw: st.DrawFn) -> OccupancyGrid:
    w, h = draw(st.integers(1, 9)), draw(st.integers(1, 9))
    cells = draw(st.lists(st.integers(-128, 127), min_size=w * h, max_size=w * h))
    return OccupancyGrid(
        stamp=draw(times),
        frame_id=draw(frames),
        map_load_time=draw(times),
        resolution=draw(f32s),
        width=w,
        height=h,
        position=(draw(f64s), draw(f64s), draw(f64s)),
        orientation=(draw(f64s), draw(f64s), draw(f64s), draw(f64s)),
        data=np.array(cells, np.int8),
    )


@settings(max_examples=200, deadline=None)
@given(scans)
def test_fuzz_laser_scan_equals_rosbags(m: LaserScan) -> None:
    check_scan(m)


@settings(max_examples=200, deadline=None)
@given(grids())
def test_fuzz_occupancy_grid_equals_rosbags(m: OccupancyGrid) -> None:
    check_grid(m)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200), st.sampled_from([decode_laser_scan, decode_occupancy_grid]))
def test_fuzz_garbage_decodes_or_raises_cdr_error(data: bytes, decode: Any) -> None:
    for payload in (data, b"\x00\x01\x00\x00" + data):
        with contextlib.suppress(CdrError):
            decode(payload)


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
    angles = ((np.arange(44, 726) - 384) * (2 * np.pi / 1024)).astype(np.float32)
    ranges = np.random.default_rng(3).uniform(0.02, 5.6, angles.size).astype(np.float32)
    ranges[:5] = [np.inf, np.nan, 5.6, 0.02, np.inf]
    scan = Scan(
        seq=7,
        stamp_ns=1_700_000_000_123_456_789,
        frame_id="laser",
        angle_min=float(angles[0]),
        angle_max=float(angles[-1]),
        angle_increment=2 * math.pi / 1024,
        time_increment=0.1 / 1024,
        scan_time=0.1,
        range_min=0.02,
        range_max=5.6,
        ranges=ranges,
        angles=angles,
    )
    back = scan_from_laser_scan(
        decode_laser_scan(encode_laser_scan(laser_scan_from_scan(scan))), seq=0
    )
    assert back.stamp_ns == scan.stamp_ns and back.frame_id == "laser" and back.seq == 0
    np.testing.assert_array_equal(back.angles, angles)
    np.testing.assert_array_equal(back.ranges, ranges)
    assert (back.angle_min, back.angle_max) == (scan.angle_min, scan.angle_max)
    # float32 on the wire, the decimal they were on the way back: thresholds behave the same
    assert (back.range_min, back.range_max, back.scan_time) == (0.02, 5.6, 0.1)
    assert back.raw.size == 0 and back.device.model == ""


def test_grid_from_occupancy_grid() -> None:
    m = some_grid("laser", 4, 3, resolution=0.04)
    g = grid_from_occupancy_grid(decode_occupancy_grid(encode_occupancy_grid(m)), seq=2)
    assert (g.width, g.height, g.resolution, g.position) == (4, 3, 0.04, m.position)
    assert g.stamp_ns == m.stamp.ns and g.seq == 2 and g.values == CellValues()
    np.testing.assert_array_equal(g.data, m.data)
    with pytest.raises(ValueError, match="cells for"):
        grid_from_occupancy_grid(some_grid(width=4, height=3, data=np.zeros(5, np.int8)), seq=0)
    with pytest.raises(ValueError, match="grid size"):
        grid_from_occupancy_grid(some_grid(width=0, height=3, data=np.zeros(0, np.int8)), seq=0)
