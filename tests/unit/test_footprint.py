"""The footprint, box or polygon: its cells (checked against an exact clip of the polygon by
every cell's square), readings that end inside it (dropped as no data: nothing along them is
marked), cells never marked, and bad polygons refused with one line."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.pose import Pose
from mapper_service.footprint import Polygon, contains, parse_footprint
from mapper_service.grid import GridSpec, build_grid

SQUARE = 1.0
CONVEX = ((-0.3, -0.25), (0.35, -0.2), (0.42, 0.1), (0.1, 0.3), (-0.33, 0.18))
CONCAVE = (
    (-0.4, -0.3),
    (0.4, -0.3),
    (0.4, 0.3),
    (0.1, 0.3),
    (0.1, -0.05),
    (-0.1, -0.05),
    (-0.1, 0.3),
    (-0.4, 0.3),
)  # fmt: skip  (a U open towards +y)


def _clip_area(
    poly: list[tuple[float, float]], x0: float, y0: float, x1: float, y1: float
) -> float:
    """Area of the polygon clipped to the box (Sutherland-Hodgman; right for a concave
    polygon against a convex window, degenerate edges add no area)."""

    def clip(
        pts: list[tuple[float, float]], inside: object, cut: object
    ) -> list[tuple[float, float]]:
        out: list[tuple[float, float]] = []
        for i, p in enumerate(pts):
            q = pts[i - 1]
            pin, qin = inside(p), inside(q)  # type: ignore[operator]
            if pin != qin:
                out.append(cut(q, p))  # type: ignore[operator]
            if pin:
                out.append(p)
        return out

    def at_x(x: float) -> object:
        return lambda a, b: (x, a[1] + (b[1] - a[1]) * (x - a[0]) / (b[0] - a[0]))

    def at_y(y: float) -> object:
        return lambda a, b: (a[0] + (b[0] - a[0]) * (y - a[1]) / (b[1] - a[1]), y)

    pts = poly
    for inside, cut in (
        (lambda p: p[0] >= x0, at_x(x0)),
        (lambda p: p[0] <= x1, at_x(x1)),
        (lambda p: p[1] >= y0, at_y(y0)),
        (lambda p: p[1] <= y1, at_y(y1)),
    ):
        pts = clip(pts, inside, cut)
        if not pts:
            return 0.0
    return (
        abs(sum(a[0] * b[1] - b[0] * a[1] for a, b in zip(pts, pts[1:] + pts[:1], strict=True))) / 2
    )


def _reference_mask(spec: GridSpec, poly: Polygon) -> tuple[np.ndarray, np.ndarray]:
    """(cells overlapping the polygon with area > 1e-9, cells with any area > 0)."""
    ox, oy = spec.origin
    res = spec.resolution
    sure = np.zeros(spec.size, bool)
    maybe = np.zeros(spec.size, bool)
    for row in range(spec.height):
        for col in range(spec.width):
            x0, y0 = ox + col * res, oy + row * res
            a = _clip_area(list(poly), x0, y0, x0 + res, y0 + res)
            sure[col + row * spec.width] = a > 1e-9 * res * res
            maybe[col + row * spec.width] = a > 0
    return sure, maybe


@pytest.mark.parametrize("poly", [CONVEX, CONCAVE], ids=["convex", "concave"])
@pytest.mark.parametrize("res", [0.04, 0.1, 0.13])
def test_polygon_cells_are_those_its_interior_overlaps(poly: Polygon, res: float) -> None:
    spec = GridSpec(width=24, height=20, resolution=res, footprint=poly)
    mask = spec.footprint_mask()
    sure, maybe = _reference_mask(spec, poly)
    assert sure.any()
    assert not (sure & ~mask).any()  # every cell it covers is masked
    assert not (mask & ~maybe).any()  # and no cell it does not touch


@settings(max_examples=100, deadline=None)
@given(
    st.floats(-1.0, 0.0), st.floats(-1.0, 0.0), st.floats(0.01, 1.0), st.floats(0.01, 1.0),
    st.sampled_from([0.04, 0.1, 0.25]),
)  # fmt: skip
def test_a_box_given_as_a_polygon_masks_the_same_cells(
    x0: float, y0: float, x1: float, y1: float, res: float
) -> None:
    box = GridSpec(width=20, height=20, resolution=res, footprint=(x0, y0, x1, y1))
    poly = GridSpec(
        width=20, height=20, resolution=res, footprint=((x0, y0), (x1, y0), (x1, y1), (x0, y1))
    )
    np.testing.assert_array_equal(box.footprint_mask(), poly.footprint_mask())


def test_the_point_test_on_the_u() -> None:
    x = np.array([0.0, 0.0, 0.3, -0.3, 0.0, 0.5, 0.25])
    y = np.array([0.2, -0.2, 0.2, 0.2, -0.04, 0.0, -0.29])
    assert contains(CONCAVE, x, y).tolist() == [False, True, True, True, False, False, True]


def test_readings_ending_inside_are_dropped_and_its_cells_never_marked() -> None:
    """The scanner sits in the U's notch, looking about: beams that end on the U's arms (the
    robot's own body) mark nothing at all, not even the free cells before them; beams that
    leave through the notch's open end map as usual."""
    spec = GridSpec(width=60, height=60, resolution=0.04, mount=Pose(0.0, 0.1),
                    footprint=CONCAVE)  # fmt: skip
    mask = spec.footprint_mask()
    angles = np.linspace(-math.pi, math.pi, 720, endpoint=False)
    # towards ±x the arms are 0.1 m away: those beams end inside; along +y: open, 0.8 m
    ranges = np.where(np.abs(np.sin(angles)) > 0.9, 0.8, 0.15).astype(np.float32)
    g = build_grid(ranges, angles, 0.02, 5.6, spec)
    assert not (g[mask] != spec.values.unknown).any()
    x = 0.0 + 0.15 * np.cos(angles)
    y = 0.1 + 0.15 * np.sin(angles)
    inside = contains(CONCAVE, x, y) & (ranges == np.float32(0.15))
    assert inside.sum() > 100
    # beams ending inside: as if they were not there (the grid of the others alone)
    others = np.where(inside, np.nan, ranges).astype(np.float32)
    np.testing.assert_array_equal(g, build_grid(others, angles, 0.02, 5.6, spec))
    # which is not what they would have marked: free cells in the notch, before the arms
    bare = build_grid(
        ranges, angles, 0.02, 5.6, GridSpec(width=60, height=60, mount=Pose(0.0, 0.1))
    )
    lost = (bare == spec.values.free) & (g == spec.values.unknown) & ~mask
    assert lost.sum() >= 2
    # and the beams that leave through the notch's open end mark free cells and their wall
    assert (g == spec.values.occupied).sum() > 0 and (g == spec.values.free).sum() > 10


def test_a_footprint_beside_the_scanner_drops_only_what_ends_in_it() -> None:
    spec = GridSpec(
        width=40, height=40, resolution=0.1, footprint=((0.5, -0.3), (0.9, 0.0), (0.5, 0.3))
    )  # fmt: skip  (a triangle ahead)
    angles = np.array([0.0, 0.0, math.pi / 2], dtype=np.float32)
    g_in = build_grid(np.array([0.7], np.float32), angles[:1], 0.0, 5.6, spec)
    assert (g_in == spec.values.unknown).all()  # ends inside: nothing, not the free cells
    g_out = build_grid(np.array([1.5], np.float32), angles[:1], 0.0, 5.6, spec)
    assert (g_out == spec.values.free).sum() >= 4  # passes through: free before and after it
    assert not (g_out[spec.footprint_mask()] != spec.values.unknown).any()


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("0,0;1,1", "3 to 256"),
        ("0,0;1,0;x,1", "'x'"),
        ("0,0;1,0;1", "not x,y"),
        ("0,0;1,1;1,0;0,1", "crosses"),  # a bow tie
        ("0,0;1,0;2,0", "zero"),
        ("0,0;1,0;nan,1", "finite"),
        ("1,2,3", "x_min"),
        ("2,1,1,2", "x_min < x_max"),  # a box inside out
        # past the robot's body: it made every cell unknown, and overflowed the area to NaN
        ("-1e308,-1e308,1e308,1e308", "1e\\+308 m from the scanner \\(at most 50 m"),
        ("0,0;1e300,0;0,1e300", "1e\\+300 m from the scanner"),
        ("-0.3,-0.2,50.5,0.2", "50.5 m"),
    ],
)
def test_bad_polygons_are_refused_in_one_line(text: str, needle: str) -> None:
    with pytest.raises(ValueError, match=needle) as e:
        parse_footprint(text)
    assert "\n" not in str(e.value)


def test_both_forms_parse() -> None:
    assert parse_footprint("-0.3,-0.25,0.3,0.25") == (-0.3, -0.25, 0.3, 0.25)
    assert parse_footprint("-50,-50,50,50") == (-50.0, -50.0, 50.0, 50.0)  # the bound itself
    assert parse_footprint(" none ") is None
    assert parse_footprint("0,0; 1,0; 0.5,1;") == ((0.0, 0.0), (1.0, 0.0), (0.5, 1.0))
    assert parse_footprint(";".join(f"{x},{y}" for x, y in CONCAVE)) == CONCAVE


def test_a_moving_robot_drops_what_ends_on_its_body_too() -> None:
    """Deskewed (each beam from its own pose): a reading that ends inside the footprint is the
    robot seeing itself wherever the robot was, so it is dropped as no data there as well."""
    from mapper_service.deskew import BeamMotion, FanCache, build_deskewed
    from mapper_service.grid import ScanInput

    spec = GridSpec(width=60, height=60, resolution=0.04, mount=Pose(0.0, 0.1), footprint=CONCAVE)
    angles = np.linspace(-math.pi, math.pi, 720, endpoint=False)
    ranges = np.where(np.abs(np.sin(angles)) > 0.9, 0.8, 0.15).astype(np.float32)
    t = np.linspace(0.0, 1.0, angles.size)
    motion = BeamMotion(x=0.05 * t, y=np.zeros_like(t), yaw=0.2 * t)  # turning while it scans
    got = build_deskewed(ScanInput(ranges, angles, 0.02, 5.6), spec, motion=motion, fans=FanCache())
    inside = contains(CONCAVE, 0.15 * np.cos(angles), 0.1 + 0.15 * np.sin(angles))
    inside &= ranges == np.float32(0.15)
    assert inside.sum() > 100
    others = np.where(inside, np.nan, ranges).astype(np.float32)
    clean = ScanInput(others, angles, 0.02, 5.6)
    want = build_deskewed(clean, spec, motion=motion, fans=FanCache())
    np.testing.assert_array_equal(got, want)
    bare = dataclasses.replace(spec, footprint=None)
    scan = ScanInput(ranges, angles, 0.02, 5.6)
    unmasked = build_deskewed(scan, bare, motion=motion, fans=FanCache())
    assert (unmasked != got).any()  # (they would have marked cells)


def test_the_memory_never_keeps_the_robot_as_an_obstacle() -> None:
    """The memory's obstacles (the hits' end points) come from the same prepared scan as the
    grid: a reading that ends on the robot is no data there too, whatever the robot's motion."""
    from mapper_service.deskew import BeamMotion
    from mapper_service.grid import ScanInput
    from mapper_service.motion import end_points

    spec = GridSpec(width=60, height=60, resolution=0.04, mount=Pose(0.0, 0.1), footprint=CONCAVE)
    angles = np.linspace(-math.pi, math.pi, 720, endpoint=False)
    ranges = np.where(np.abs(np.sin(angles)) > 0.9, 0.8, 0.15).astype(np.float32)
    inside = contains(CONCAVE, 0.15 * np.cos(angles), 0.1 + 0.15 * np.sin(angles))
    inside &= ranges == np.float32(0.15)
    assert inside.sum() > 100
    scan = ScanInput(ranges, angles, 0.02, 5.6)
    t = np.linspace(0.0, 1.0, angles.size)
    for motion in (None, BeamMotion(x=0.05 * t, y=np.zeros_like(t), yaw=0.2 * t)):
        x = end_points(scan, spec, motion)[0]
        assert x.size == angles.size - inside.sum()  # every other reading is a hit
        bare = end_points(scan, dataclasses.replace(spec, footprint=None), motion)[0]
        assert bare.size == angles.size


def test_a_reading_at_the_footprints_box_is_judged_by_the_crossing_rule_alone() -> None:
    """Found by the kernel's property test: slivers whose vertices' box has the reading's end
    point on its edge, or just outside it. The crossing rule alone decides, rounding and all,
    as the exact reference does."""
    from tests.reference_grid import reference_grid

    slivers = (
        ((0.0, 2.7404973243343864e-99), (0.0, -1.0), (1.0, 0.0)),  # (0, 0) on the box's edge
        ((1.0, 0.0), (1.0, -1.0), (2.7404973243343864e-99, 4.133245302894913e-126)),  # outside
    )
    for sliver in slivers:
        spec = GridSpec(width=2, height=2, resolution=1.0, min_range=0.0, footprint=sliver)
        assert contains(sliver, np.array([0.0]), np.array([0.0]))[0]  # (the rule, rounded)
        ranges, angles = np.zeros(1, np.float32), np.zeros(1, np.float32)
        want = reference_grid(ranges, angles, 0.0, math.inf, spec)
        np.testing.assert_array_equal(build_grid(ranges, angles, 0.0, math.inf, spec), want)
