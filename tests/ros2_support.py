"""Helpers for the ROS 2 tests, all driven by the one declaration of each message type
(:func:`common.ros2.schema.fields_of`): no test spells a message's field list again.

- :func:`assert_same` compares one of our messages with any object that has the same attribute
  paths (ours, rosbags', rclpy's, mcap_ros2's), each field in its own precision;
- :func:`to_rosbags` / :func:`to_rclpy` build the same message in those libraries;
- :func:`messages` is a Hypothesis strategy for any message type, edge values included;
- :func:`check_laser_scan` / :func:`check_occupancy_grid` / :func:`check_tf_message`: a decoded
  message (anyone's) against the msgpack message or the mount it was made from.
"""

from __future__ import annotations

import array
import functools
import importlib
import math
from typing import Any

import numpy as np
from hypothesis import strategies as st

from common.messages import Grid, Scan
from common.ros2.messages import LaserScan
from common.ros2.schema import FLOAT32, fields_of

NS = 1_000_000_000


def _same_scalar(a: Any, b: Any, dtype: str | None) -> bool:
    if dtype is None or dtype[-2] in "iu":
        return bool(a == b)
    x, y = np.asarray(a, dtype), np.asarray(b, dtype)  # compared in the field's precision
    return bool(x == y or (np.isnan(x) and np.isnan(y)))


def assert_same(ours: Any, theirs: Any, path: str = "msg") -> None:
    """Every field of ``ours`` equals the same path in ``theirs`` (NaN equals NaN)."""
    for f in fields_of(type(ours)):
        a, b, where = getattr(ours, f.name), getattr(theirs, f.name), f"{path}.{f.name}"
        if f.message is not None and f.sequence:
            assert len(a) == len(b), where
            for i, (x, y) in enumerate(zip(a, b, strict=True)):
                assert_same(x, y, f"{where}[{i}]")
        elif f.message is not None:
            assert_same(a, b, where)
        elif f.sequence or f.size:
            assert f.primitive is not None and f.primitive.dtype is not None
            dt = f.primitive.dtype
            np.testing.assert_array_equal(np.asarray(b, dt), np.asarray(a, dt), err_msg=where)
        else:
            assert f.primitive is not None
            assert _same_scalar(a, b, f.primitive.dtype), (where, a, b)


def _convert(msg: Any, make: Any, array_of: Any, message_seq: Any) -> dict[str, Any]:
    values = {}
    for f in fields_of(type(msg)):
        v = getattr(msg, f.name)
        if f.message is not None:
            v = message_seq([make(x) for x in v]) if f.sequence else make(v)
        elif f.sequence or f.size:
            assert f.primitive is not None
            v = array_of(v, f.primitive.dtype)
        values[f.name] = v
    return values


def to_rosbags(msg: Any, typestore: Any) -> Any:
    """The same message as a rosbags object of ``typestore``."""
    values = _convert(msg, lambda m: to_rosbags(m, typestore), np.asarray, list)
    return typestore.types[msg.TYPE](**values)


_ARRAY_CODE = {"<f4": "f", "<f8": "d", "i1": "b", "<i4": "i", "<u4": "I"}


def _py_array(v: Any, dtype: str) -> array.array[Any]:
    out = array.array(_ARRAY_CODE[dtype])
    out.frombytes(np.ascontiguousarray(v, dtype).tobytes())
    return out


def rclpy_class(type_name: str) -> Any:
    """The rclpy message class of ``pkg/msg/Type`` (from the ROS 2 wheels)."""
    pkg, _, name = type_name.partition("/msg/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def to_rclpy(msg: Any) -> Any:
    """The same message as an rclpy (rosidl_generator_py) object."""
    return rclpy_class(msg.TYPE)(**_convert(msg, to_rclpy, _py_array, list))


# --- generated messages ------------------------------------------------------------------------

f32s = st.floats(width=32, allow_nan=True, allow_infinity=True)
f64s = st.floats(allow_nan=True, allow_infinity=True)
strings = st.text(max_size=24).filter(lambda s: "\x00" not in s)
_SCALARS: dict[str, st.SearchStrategy[Any]] = {
    "int8": st.integers(-128, 127),
    "int32": st.integers(-(2**31), 2**31 - 1),
    "uint32": st.integers(0, 2**32 - 1),
    "float32": f32s,
    "float64": f64s,
    "string": strings,
}


def messages(cls: type[Any], *, max_items: int = 40) -> st.SearchStrategy[Any]:
    """Any message of ``cls``: every value of each field's type (±inf, NaN, extremes, Unicode),
    sequences from empty to ``max_items`` (nested messages: up to 3)."""
    parts: dict[str, st.SearchStrategy[Any]] = {}
    for f in fields_of(cls):
        if f.message is not None:
            inner = messages(f.message, max_items=max_items)
            parts[f.name] = st.lists(inner, max_size=3).map(tuple) if f.sequence else inner
        else:
            assert f.primitive is not None
            scalar = _SCALARS[f.primitive.name]
            if f.size:
                parts[f.name] = st.lists(scalar, min_size=f.size, max_size=f.size).map(
                    functools.partial(np.array, dtype=f.primitive.dtype)
                )
            elif f.sequence:
                parts[f.name] = st.lists(scalar, max_size=max_items).map(
                    functools.partial(np.array, dtype=f.primitive.dtype)
                )
            else:
                parts[f.name] = scalar
    return st.builds(cls, **parts)


# --- decoded messages against what they were made from ----------------------------------------


def _stamp_ns(t: Any) -> int:
    assert 0 <= t.nanosec < NS
    return int(t.sec) * NS + int(t.nanosec)


def check_laser_scan(ros: Any, scan: Scan) -> None:
    """A decoded LaserScan against the Scan v1 of the same stamp (docs/ros2.md's table)."""
    assert _stamp_ns(ros.header.stamp) == scan.stamp_ns
    assert ros.header.frame_id == scan.frame_id
    for f in fields_of(LaserScan):
        if f.primitive is FLOAT32 and not f.sequence:  # each is the Scan field of that name
            assert _same_scalar(getattr(ros, f.name), getattr(scan, f.name), "<f4"), f.name
    np.testing.assert_array_equal(np.asarray(ros.ranges, np.float32), scan.ranges)  # bit for bit
    np.testing.assert_array_equal(np.asarray(ros.intensities, np.float32), scan.intensities)


def check_occupancy_grid(ros: Any, grid: Grid) -> None:
    """A decoded OccupancyGrid against the Grid v1 of the same stamp."""
    assert _stamp_ns(ros.header.stamp) == grid.stamp_ns
    assert _stamp_ns(ros.info.map_load_time) == grid.stamp_ns
    assert ros.header.frame_id == grid.frame_id
    info = ros.info
    assert _same_scalar(info.resolution, grid.resolution, "<f4")
    assert (info.width, info.height) == (grid.width, grid.height)
    p, o = info.origin.position, info.origin.orientation
    assert (p.x, p.y, p.z) == grid.position
    assert (o.x, o.y, o.z, o.w) == grid.orientation
    np.testing.assert_array_equal(np.asarray(ros.data, np.int8), grid.data)


def check_tf_message(ros: Any, parent: str, child: str, pose: tuple[float, ...]) -> None:
    """A decoded TFMessage: one transform ``parent`` → ``child`` at ``pose`` (x, y, z, yaw,
    roll), as the mapper's mount options give it."""
    assert len(ros.transforms) == 1
    t = ros.transforms[0]
    assert (t.header.frame_id, t.child_frame_id) == (parent, child)
    x, y, z, yaw, roll = pose
    tr, q = t.transform.translation, t.transform.rotation
    assert (tr.x, tr.y, tr.z) == (x, y, z)
    # q = yaw about z, then roll about x: (sr·cy, sr·sy, cr·sy, cr·cy) with half angles
    cy, sy, cr, sr = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(roll / 2), math.sin(roll / 2)
    np.testing.assert_allclose(
        [q.x, q.y, q.z, q.w], [sr * cy, sr * sy, cr * sy, cr * cy], atol=1e-12
    )
