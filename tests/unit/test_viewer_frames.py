"""The viewer's binary grid and scan frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.grid_age import GridAge
from common.pose import Pose
from localmap.render import grey_image, palette
from localmap.viewer.frames import (
    encode_age_frame,
    encode_grid_frame,
    encode_scan_frame,
)
from tests.support.frames import (
    FrameError,
    decode_age_frame,
    decode_grid_frame,
    decode_scan_frame,
)
from tests.support.messages import ROS, _grid, _scan


def test_grid_frame_round_trip() -> None:
    g = _grid(7, 4, stale=True, orientation=(0.0, 0.0, math.sin(0.25), math.cos(0.25)))
    frame = encode_grid_frame(g)
    assert isinstance(frame, bytes)
    assert len(frame) == 76 + 256 + 7 * 4  # binary: one byte per cell, never JSON
    f = decode_grid_frame(frame)
    assert (f.seq, f.stamp_ns, f.scan_seq) == (g.seq, g.stamp_ns, g.scan_seq)
    assert (f.width, f.height, f.resolution) == (7, 4, 0.04)
    assert f.origin[:2] == g.position[:2]
    assert f.origin[2] == pytest.approx(0.5)
    assert f.values == g.values
    assert f.stale is True
    np.testing.assert_array_equal(f.data, g.data)
    np.testing.assert_array_equal(f.palette, palette(g.values))


def test_grid_frame_round_trip_with_ros_values() -> None:
    g = _grid(300, 300, values=ROS)
    f = decode_grid_frame(encode_grid_frame(g))
    np.testing.assert_array_equal(f.data, g.data)
    assert f.values == ROS
    # the shipped palette colours the decoded cells exactly as the server would
    cells = f.data.view(np.uint8).reshape(300, 300)[::-1]
    np.testing.assert_array_equal(f.palette[cells], grey_image(g))


@pytest.mark.parametrize("cut", [0, 10, 331, -1])
def test_truncated_grid_frames_are_refused(cut: int) -> None:
    frame = encode_grid_frame(_grid())
    with pytest.raises(FrameError):
        decode_grid_frame(frame[:cut])
    with pytest.raises(FrameError):
        decode_grid_frame(b"XXXX" + frame[4:])


def test_scan_frame_keeps_only_echoes_in_the_map_frame() -> None:
    f = decode_scan_frame(encode_scan_frame(_scan(), Pose()))
    assert (f.seq, f.stamp_ns, f.pose) == (9, 123, (0.0, 0.0, 0.0))
    # inf (no echo), NaN (invalid) and below range_min are not points
    np.testing.assert_allclose(f.x, [0.0, 2.0], atol=1e-6)
    np.testing.assert_allclose(f.y, [-1.0, 0.0], atol=1e-6)


def test_scan_frame_applies_the_mount() -> None:
    mount = Pose(1.0, 2.0, math.pi / 2, upside_down=True)
    f = decode_scan_frame(encode_scan_frame(_scan(), mount))
    assert f.pose == (1.0, 2.0, math.pi / 2)
    # beam at -90° flipped to +90°, turned by +90°: pointing along -x
    np.testing.assert_allclose(f.x, [0.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(f.y, [2.0, 4.0], atol=1e-6)
    with pytest.raises(FrameError):
        decode_scan_frame(encode_scan_frame(_scan(), mount)[:-1])


def test_scan_frame_names_its_scanner_after_the_points() -> None:
    plain = encode_scan_frame(_scan(), Pose())
    named = encode_scan_frame(_scan(), Pose(), "rear-2")
    assert decode_scan_frame(plain).name == ""
    assert named[:20] == plain[:20] and named[28:] == plain[28:] + b"rear-2"  # floats aligned
    f = decode_scan_frame(named)
    assert f.name == "rear-2"
    np.testing.assert_allclose(f.x, [0.0, 2.0], atol=1e-6)
    with pytest.raises(FrameError):
        decode_scan_frame(named[:-1])
    with pytest.raises(ValueError, match="scanner name"):
        encode_scan_frame(_scan(), Pose(), "not/one.chunk")


def test_a_scan_with_intensities_makes_an_lmsi_frame_with_each_echos() -> None:
    import dataclasses

    scan = dataclasses.replace(_scan(), intensities=np.array([10, 20, 30, 40, 50], np.float32))
    plain, named = encode_scan_frame(_scan(), Pose()), encode_scan_frame(scan, Pose(), "utm")
    assert plain[:4] == b"LMS1" and named[:4] == b"LMSI"
    f = decode_scan_frame(named)
    np.testing.assert_allclose(f.x, [0.0, 2.0], atol=1e-6)
    assert f.name == "utm" and f.intensities is not None
    assert f.intensities.tolist() == [10.0, 20.0]  # the two echoes', in order
    assert decode_scan_frame(plain).intensities is None
    with pytest.raises(FrameError):
        decode_scan_frame(named[:-4])


def test_age_frame_marks_the_remembered_cells_only() -> None:
    age = np.array([0, 0xFFFF, 1, 65534, 7, 0], dtype=np.uint16)
    layer = GridAge(seq=9, stamp_ns=5, width=3, height=2, unit_s=0.01, age=age)
    frame = encode_age_frame(layer)
    seq, mask = decode_age_frame(frame)
    assert seq == 9 and mask.tolist() == [False, False, True, True, True, False]
    with pytest.raises(FrameError):
        decode_age_frame(frame[:-1])
