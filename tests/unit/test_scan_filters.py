"""The scan filters: laser_filters' conventions (checked against a line-by-line port of its
loops), and what the shadow filter is for: a stand-in URG-04LX that reads halfway between the
near and the far surface at every depth edge (mixed pixels) leaves ghost cells in the free space
between a pillar and the wall behind it; with the filter (either mode) there are none, and the
pillar and the walls are still there. The edges mode (the default) also keeps a wall seen at a
grazing angle, which laser_filters' mode cuts up, and the walls of the real captures."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.messages import Scan
from mapper_service.filters import ScanFilters, ShadowFilter, SpeckleFilter
from mapper_service.grid import GridSpec
from tests.support.mixed_pixels import (
    CAPTURES,
    INC,
    PILLARS,
    ghosts,
    grazing_wall_scan,
    mixed_pixel_scan,
    occupied_cells,
    real_scan,
)

MODES = ["edges", "laser_filters"]


@pytest.mark.parametrize("mode", MODES)
def test_mixed_pixels_leave_ghosts_and_the_shadow_filter_removes_them(mode: str) -> None:
    spec = GridSpec()
    mixed, clean, edges = mixed_pixel_scan()
    assert edges >= 6  # two edges per pillar, at least
    assert ghosts(clean, spec) == 0  # the stand-in itself is faithful
    assert ghosts(mixed, spec) >= edges * 0.8  # and its mixed pixels are ghosts in free space
    f = ScanFilters(shadow=ShadowFilter(mode=mode))
    filtered = f.apply(mixed)
    assert ghosts(filtered, spec) == 0
    assert f.shadow_dropped >= edges
    # dropped as no data (NaN), never as no echo (+inf)
    gone = np.isnan(filtered.ranges) & ~np.isnan(mixed.ranges)
    assert gone.sum() == f.shadow_dropped and not np.isinf(filtered.ranges[gone]).any()
    # the obstacles are kept: nearly every cell the clean scan marks occupied still is
    want = set(zip(*occupied_cells(clean, spec), strict=True))
    got = set(zip(*occupied_cells(filtered, spec), strict=True))
    assert len(want & got) >= 0.97 * len(want)
    for px, py, pr in PILLARS:  # each pillar keeps its face
        x, y = np.array([p[0] for p in got]), np.array([p[1] for p in got])
        assert np.count_nonzero(np.abs(np.hypot(x - px, y - py) - pr) < 0.06) >= 3


def _lost(scan: Scan, mode: str) -> tuple[int, float]:
    """Readings the shadow filter drops, and the share of the unfiltered grid's occupied cells
    that its grid loses."""
    spec = GridSpec()
    f = ScanFilters(shadow=ShadowFilter(mode=mode))
    before = set(zip(*occupied_cells(scan, spec), strict=True))
    after = set(zip(*occupied_cells(f.apply(scan), spec), strict=True))
    return f.shadow_dropped, len(before - after) / len(before)


@pytest.mark.parametrize("noisy", [False, True])
def test_a_grazing_wall_stays_in_the_edges_mode_and_not_in_laser_filters(noisy: bool) -> None:
    """A long wall 0.4 m beside the scanner, seen face-on abeam and at up to 86° ahead: every
    pair of its far readings is a depth jump, but they lie on one straight line."""
    scan = grazing_wall_scan(rng=np.random.default_rng(7) if noisy else None)
    dropped, lost = _lost(scan, "edges")
    assert lost <= 0.01 and dropped <= (0.02 * np.isfinite(scan.ranges).sum() if noisy else 0)
    dropped, lost = _lost(scan, "laser_filters")
    assert lost >= 0.1 and dropped >= 15  # laser_filters cuts the grazing part away


def test_the_real_captures_keep_their_walls_in_the_edges_mode() -> None:
    """The three real scans of tests/data/scip: the edges mode loses at most 3 % of the
    unfiltered grid's occupied cells (median over the scans), laser_filters' several times it;
    and the edges mode only drops what laser_filters' mode drops too."""
    edges, theirs = [], []
    for model in CAPTURES:
        scan = real_scan(model)
        edges.append(_lost(scan, "edges")[1])
        theirs.append(_lost(scan, "laser_filters")[1])
        r, a = scan.ranges.astype(np.float64), scan.angles.astype(np.float64)
        ours = ShadowFilter().drops(r, a)
        assert not (ours & ~ShadowFilter(mode="laser_filters").drops(r, a)).any()
    assert float(np.median(edges)) <= 0.03
    assert float(np.median(theirs)) >= 3 * float(np.median(edges))


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.one_of(st.floats(0.05, 6.0), st.just(math.inf), st.just(math.nan)), max_size=60),
    st.sampled_from([5.0, 10.0, 30.0]),
)
def test_the_edges_mode_drops_a_subset_of_laser_filters(r: list[float], angle: float) -> None:
    """Each reading the edges mode drops is farther than a neighbour across a depth jump, so
    laser_filters' mode (window and neighbours 1) drops it too; no echo and no data never go."""
    a = np.arange(len(r), dtype=np.float64) * INC
    x = np.array(r, dtype=np.float64)
    ours = ShadowFilter(angle=angle).drops(x, a)
    theirs = ShadowFilter(angle=angle, mode="laser_filters").drops(x, a)
    assert not (ours & ~theirs).any()
    assert not (ours & ~np.isfinite(x)).any()


def test_a_lone_mixed_pixel_goes_and_a_straight_steep_run_stays() -> None:
    """The rule on five readings: near, mixed, far goes; three on a steep line stay."""
    a = np.arange(7, dtype=np.float64) * INC
    near_far = np.array([1.0, 1.0, 1.0, 2.0, 3.0, 3.0, 3.0])
    assert ShadowFilter().drops(near_far, a).tolist() == [False] * 3 + [True] + [False] * 3
    # beside no data (a dropout at the edge) it goes too
    assert ShadowFilter().drops(np.where(a > 3.5 * INC, np.nan, near_far), a)[3]
    # the same jumps on a straight line (1/r linear in the angle's sines and cosines) stay
    line = 0.1 / np.cos(a + 1.5)  # a line 0.1 m from the scanner: 1.41 m to 2.97 m
    assert ShadowFilter(mode="laser_filters").drops(line, a).sum() >= 5  # every pair jumps
    assert not ShadowFilter().drops(line, a).any()


def test_the_speckle_filter_removes_isolated_returns_and_keeps_the_rest() -> None:
    _, clean, _ = mixed_pixel_scan()
    r = clean.ranges.copy()
    r[100] = 0.7  # a speck near the scanner, alone among wall readings
    r[400] = 1.1
    f = ScanFilters(speckle=SpeckleFilter(max_range=4.0))
    out = f.apply(_with(clean, r)).ranges
    assert np.isnan(out[[100, 400]]).all()
    kept = ~np.isnan(out)
    # everything else but a few readings at depth edges (runs of fewer than four) stays
    assert kept.sum() >= r.size - 2 - 6 * len(PILLARS)
    assert f.speckle_dropped == r.size - kept.sum()
    far = np.full(r.size, 5.0, np.float32)
    far[10] = 4.5  # beyond max_range (2 m by default): never judged
    far[20] = np.inf  # no echo: never dropped
    assert ScanFilters(speckle=SpeckleFilter()).apply(_with(clean, far)).ranges[10] == 4.5


def _with(scan: Scan, r: npt.NDArray[np.floating]) -> Scan:
    import dataclasses

    return dataclasses.replace(scan, ranges=np.asarray(r, dtype=np.float32))


def test_no_filter_is_the_same_scan() -> None:
    scan, _, _ = mixed_pixel_scan()
    assert ScanFilters().apply(scan) is scan
    assert ScanFilters(shadow=ShadowFilter()).apply(_with(scan, np.full(682, 2.0))).ranges[5] == 2


# --- laser_filters' loops, ported line by line (the conventions' reference) ------------------


def laser_filters_shadows(
    r: list[float], inc: float, min_deg: float, max_deg: float, *, window: int, neighbors: int
) -> list[bool]:
    """ScanShadowsFilter::update and ScanShadowDetector::isShadow (ros2 branch), in Python."""
    min_tan = abs(math.tan(math.radians(min_deg)))
    max_tan = math.tan(math.radians(max_deg))
    max_tan = -max_tan if max_tan > 0 else max_tan

    def is_shadow(r1: float, r2: float, included: float) -> bool:
        py = r2 * math.sin(included)
        px = r1 - r2 * math.cos(included)
        with np.errstate(all="ignore"):
            t = float(np.float64(abs(py)) / np.float64(px))
        return (t < min_tan) if t > 0 else (t > max_tan)

    n = len(r)
    out = [False] * n
    for i in range(n):
        for y in range(-window, window + 1):
            j = i + y
            if j < 0 or j >= n or i == j:
                continue
            if not (math.isfinite(r[i]) and math.isfinite(r[j])):
                continue  # ours: only echoes are judged (no echo, no data never start one)
            if is_shadow(r[i], r[j], y * inc):
                for k in range(max(i - neighbors, 0), min(i + neighbors, n - 1) + 1):
                    if r[i] < r[k] and math.isfinite(r[k]):
                        out[k] = True
    return out


def laser_filters_speckles(
    r: list[float], diff: float, window: int, max_range: float
) -> list[bool]:
    """LaserScanSpeckleFilter::update with the DistanceWindowValidator, in Python."""
    n = len(r)
    valid = [False] * n
    for idx in range(n - window + 1):
        ok = not math.isnan(r[idx])
        for k in range(1, window):
            nb = r[idx + k]
            if ok and (math.isnan(nb) or abs(nb - r[idx]) > diff):
                ok = False
        for k in range(window):
            p = idx + k
            valid[p] = valid[p] or ok or r[p] > max_range
    return [
        not v and not math.isnan(x) and not x > max_range for v, x in zip(valid, r, strict=True)
    ]


readings = st.one_of(
    st.floats(0.05, 6.0), st.just(math.inf), st.just(math.nan), st.sampled_from([1.0, 2.0, 3.0])
)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(readings, min_size=1, max_size=60),
    st.sampled_from([5.0, 10.0, 30.0]),
    st.integers(1, 3),
    st.integers(0, 3),
    st.sampled_from([INC, 0.05]),
)
def test_shadows_follow_laser_filters(
    r: list[float], angle: float, window: int, neighbors: int, inc: float
) -> None:
    want = laser_filters_shadows(r, inc, angle, 180 - angle, window=window, neighbors=neighbors)
    a = np.arange(len(r), dtype=np.float64) * inc
    mode = "laser_filters"
    got = ShadowFilter(angle=angle, window=window, neighbors=neighbors, mode=mode).drops(
        np.array(r), a
    )
    assert got.tolist() == want


@settings(max_examples=200, deadline=None)
@given(
    st.lists(readings, min_size=1, max_size=60),
    st.sampled_from([0.1, 0.4]),
    st.integers(1, 5),
    st.sampled_from([2.0, 10.0]),
)
def test_speckles_follow_laser_filters(
    r: list[float], diff: float, window: int, far: float
) -> None:
    want = laser_filters_speckles(r, diff, window, far)
    got = SpeckleFilter(max_range_difference=diff, window=window, max_range=far).drops(np.array(r))
    assert got.tolist() == want


@pytest.mark.parametrize(
    "bad",
    [
        lambda: ShadowFilter(angle=0.0),
        lambda: ShadowFilter(angle=90.0),
        lambda: ShadowFilter(window=0),
        lambda: ShadowFilter(mode="veiling"),
        lambda: ShadowFilter(noise=-0.1),
        lambda: SpeckleFilter(window=0),
        lambda: SpeckleFilter(max_range_difference=0.0),
    ],
)
def test_bad_filter_parameters_are_refused(bad: object) -> None:
    with pytest.raises(ValueError):
        bad()  # type: ignore[operator]


def test_the_counts_reach_the_status_and_its_figures() -> None:
    from common.status import MapperStatus, parse_status

    f = ScanFilters(shadow=ShadowFilter(), speckle=SpeckleFilter())
    f.apply(mixed_pixel_scan()[0])
    assert f.shadow_dropped > 0
    counts = f.status()
    status = MapperStatus(
        shadow_dropped=counts["shadow_dropped"],
        speckle_dropped=counts["speckle_dropped"],
        costmaps_made=4,
    )
    back = parse_status(status.to_status(0))
    assert isinstance(back, MapperStatus) and back.shadow_dropped == f.shadow_dropped
    shown = dict(back.figures())
    assert shown["shadows"] == str(f.shadow_dropped) and shown["speckles"] == str(f.speckle_dropped)
    assert shown["costmaps"] == "4"
