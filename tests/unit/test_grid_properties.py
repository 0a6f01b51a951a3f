"""Properties: the fast kernel equals the slow exact reference on random scans and geometries,
cached or not, and beam order never matters."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common.pose import Pose
from mapper_service.grid import GridSpec, TraversalCache, build_grid
from tests.reference_grid import reference_grid
from tests.support.strategies import scans, specs
from tests.support.uncovered import uncovered


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_kernel_equals_exact_reference(data: st.DataObject) -> None:
    with uncovered():  # hypothesis's drawing: a third of this test's time under the tracer
        spec = data.draw(specs())
        ranges, angles, rmin, rmax = data.draw(scans(spec))
    expected = reference_grid(ranges, angles, rmin, rmax, spec)
    cached = build_grid(ranges, angles, rmin, rmax, spec, cache=TraversalCache())
    np.testing.assert_array_equal(cached, expected)
    traced = build_grid(ranges, angles, rmin, rmax, spec)
    np.testing.assert_array_equal(traced, expected)


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_beam_order_does_not_matter(data: st.DataObject) -> None:
    spec = data.draw(specs())
    ranges, angles, rmin, rmax = data.draw(scans(spec))
    perm = np.array(data.draw(st.permutations(range(ranges.size))), dtype=np.intp)
    cache = TraversalCache()
    a = build_grid(ranges, angles, rmin, rmax, spec, cache=cache)
    b = build_grid(ranges[perm], angles[perm], rmin, rmax, spec, cache=cache)
    np.testing.assert_array_equal(a, b)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([0.04, 0.1]))
def test_dense_scans_with_groups_equal_the_traced_path(seed: int, res: float) -> None:
    """Many adjacent beams (so beam groups kick in), against the table-free path."""
    rng = np.random.default_rng(seed)
    spec = GridSpec(width=60, height=50, resolution=res, mount=Pose(float(rng.uniform(-0.5, 0.5))))
    n = int(rng.integers(8, 200))
    angles = np.sort(rng.uniform(-2.1, 2.1, n)).astype(np.float32)
    base = rng.uniform(0.1, 3.0)
    ranges = (base + rng.normal(0, 0.3, n).cumsum() * 0.1).astype(np.float32)
    kinds = rng.random(n)
    ranges[kinds < 0.1] = np.inf
    ranges[(kinds > 0.95)] = np.nan
    if rng.random() < 0.3:
        ranges[:] = np.inf
    a = build_grid(ranges, angles, 0.02, 2.5, spec, cache=TraversalCache())
    b = build_grid(ranges, angles, 0.02, 2.5, spec)
    np.testing.assert_array_equal(a, b)


@settings(max_examples=20, deadline=None)
@given(st.data())
def test_groups_of_beams_equal_the_reference(data: st.DataObject) -> None:
    """Enough adjacent beams on a small grid for whole groups to be all hits or all no echo."""
    spec = data.draw(specs())
    seed = data.draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    n = int(rng.integers(16, 48))
    angles = np.sort(rng.uniform(-3.1, 3.1, n)).astype(np.float32)
    far = max(spec.width, spec.height) * spec.resolution
    ranges = rng.uniform(0.2, 1.0, 1).astype(np.float32) * far + rng.normal(0, 0.02, n).astype(
        np.float32
    )
    block = rng.integers(0, n)
    ranges[block : block + 16] = np.inf
    if rng.random() < 0.2:
        ranges[rng.integers(0, n)] = np.nan
    rmax = float(rng.choice([far, math.inf]))
    expected = reference_grid(ranges, angles, 0.0, rmax, spec)
    got = build_grid(ranges, angles, 0.0, rmax, spec, cache=TraversalCache())
    np.testing.assert_array_equal(got, expected)
