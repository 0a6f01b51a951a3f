"""The one pose type: its maths against plain matrices (mirror, rotate, translate), and its
checks on construction."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from common.pose import Pose

finite = st.floats(-50, 50, allow_nan=False)
angle = st.floats(-4 * math.pi, 4 * math.pi)
poses = st.builds(Pose, finite, finite, angle, upside_down=st.booleans(), z=finite)


def _matrix(p: Pose) -> np.ndarray:
    """The homogeneous 3 × 3 matrix of a planar pose: translate · rotate · mirror."""
    c, s = math.cos(p.yaw), math.sin(p.yaw)
    mirror = np.diag([1.0, -1.0 if p.upside_down else 1.0, 1.0])
    matrix: np.ndarray = np.array([[c, -s, p.x], [s, c, p.y], [0.0, 0.0, 1.0]]) @ mirror
    return matrix


def _moves(p: Pose, q: Pose, points: np.ndarray) -> None:
    np.testing.assert_allclose(p.transform(points), q.transform(points), atol=1e-9)


@given(poses, st.lists(st.tuples(finite, finite), min_size=1, max_size=5))
def test_transform_is_mirror_then_rotate_then_translate(
    p: Pose, pts: list[tuple[float, float]]
) -> None:
    points = np.array(pts)
    want = (_matrix(p) @ np.column_stack((points, np.ones(len(pts)))).T).T[:, :2]
    np.testing.assert_allclose(p.transform(points), want, atol=1e-9)


@given(poses, poses)
def test_compose_is_the_matrix_product(p: Pose, q: Pose) -> None:
    pq = p.compose(q)
    np.testing.assert_allclose(_matrix(pq), _matrix(p) @ _matrix(q), atol=1e-9)
    assert pq.upside_down == (p.upside_down != q.upside_down)
    assert pq.z == pytest.approx(p.z + q.z)


@given(poses)
def test_inverse_undoes_the_pose(p: Pose) -> None:
    points = np.array([[1.0, 2.0], [-3.0, 0.5]])
    identity = Pose()
    _moves(p.compose(p.inverse()), identity, points)
    _moves(p.inverse().compose(p), identity, points)
    assert not p.compose(p.inverse()).upside_down


@given(poses)
def test_angles_follow_the_points(p: Pose) -> None:
    theta = np.array([0.0, 0.3, -2.0])
    phi = p.angles(theta)
    tips = p.transform(np.column_stack((np.cos(theta), np.sin(theta))))
    rays = tips - np.array([p.x, p.y])
    np.testing.assert_allclose(rays, np.column_stack((np.cos(phi), np.sin(phi))), atol=1e-9)


def test_interpolation_ends_at_both_poses_and_turns_the_short_way() -> None:
    a, b = Pose(0.0, 0.0, 3.0, z=1.0), Pose(2.0, -4.0, -3.0, z=3.0)
    assert a.interpolate(b, 0.0) == Pose(0.0, 0.0, 3.0, z=1.0)
    mid = a.interpolate(b, 0.5)
    assert (mid.x, mid.y, mid.z) == (1.0, -2.0, 2.0)
    # 3 rad to −3 rad is 0.28 rad through ±π, not 6 rad through 0
    assert abs(abs(mid.yaw) - math.pi) < 1e-9
    end = a.interpolate(b, 1.0)
    assert math.isclose(math.cos(end.yaw), math.cos(-3.0)) and end.x == 2.0
    with pytest.raises(ValueError, match="mirrored"):
        a.interpolate(Pose(upside_down=True), 0.5)


@pytest.mark.parametrize(
    "bad",
    [
        {"x": math.nan},
        {"y": math.inf},
        {"yaw": -math.inf},
        {"z": math.nan},
        {"x": True},
        {"x": "1"},
        {"upside_down": 1},
    ],
)
def test_non_finite_or_mistyped_values_are_refused(bad: dict[str, Any]) -> None:
    with pytest.raises(ValueError, match=next(iter(bad))):
        Pose(**bad)


def test_status_wire_order_and_hashable() -> None:
    assert [f.name for f in dataclasses.fields(Pose)] == ["x", "y", "yaw", "upside_down", "z"]
    assert len({Pose(1.0), Pose(1.0), Pose(2.0)}) == 2  # frozen: usable in a spec's cache key
