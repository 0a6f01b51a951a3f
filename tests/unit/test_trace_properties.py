"""The exact traversal without a sort equals the one that sorts every crossing (the reference,
tests/support/trace_reference.py), bit for bit: the same cells, in the same order, at the same
distances, for random origins, directions, reaches and grid shapes, and for the cases a merge
by counting could get wrong: rays through grid vertices, along grid lines, within a hair of an
axis, from an origin on a line or a vertex, ending on a line."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mapper_service.grid.traversal import _directions, trace
from tests.support.trace_reference import reference_trace

# Directions a merge by counting could get wrong: the axes and diagonals (along grid lines,
# through vertices), slopes of small integers (through vertices from a vertex or a line),
# within a hair of an axis (crossings of one axis far apart), anywhere.
_SPECIAL = st.one_of(
    st.integers(-8, 8).map(lambda k: k * math.pi / 4),
    st.tuples(st.integers(-4, 4), st.integers(-4, 4))
    .filter(lambda p: p != (0, 0))
    .map(lambda p: math.atan2(p[1], p[0])),
    st.tuples(st.integers(0, 3), st.floats(-1e-9, 1e-9)).map(lambda p: p[0] * math.pi / 2 + p[1]),
    st.tuples(st.integers(0, 3), st.sampled_from([1e-300, -1e-300, 5e-324, 1e-17])).map(
        lambda p: p[0] * math.pi / 2 + p[1]
    ),
    st.floats(-4.0, 4.0, allow_nan=False),
)


Rays = tuple[tuple[float, float], np.ndarray, np.ndarray, np.ndarray, tuple[int, int]]


@st.composite
def _rays(draw: st.DrawFn) -> Rays:
    w, h = draw(st.integers(1, 30)), draw(st.integers(1, 30))

    def inside(cells: int) -> st.SearchStrategy[float]:
        # on a line (a vertex, with the other), a cell centre, or anywhere strictly inside
        on_line = st.integers(1, cells - 1).map(float) if cells > 1 else st.just(cells / 2)
        return st.one_of(
            on_line,
            st.integers(0, cells - 1).map(lambda i: i + 0.5),
            st.floats(0.0, float(cells), exclude_min=True, exclude_max=True),
        )

    origin = (draw(inside(w)), draw(inside(h)))
    k = draw(st.integers(0, 24))
    phi = np.array(draw(st.lists(_SPECIAL, min_size=k, max_size=k)), dtype=np.float64)
    res = draw(st.sampled_from([1.0, 0.5, 0.3, 0.1, 0.04]))
    reach = np.array(
        draw(
            st.lists(
                st.one_of(
                    st.integers(0, 12).map(lambda i: i * res),  # ending on a line, perhaps
                    st.floats(0.0, 40.0),
                ),
                min_size=k,
                max_size=k,
            )
        ),
        dtype=np.float64,
    )
    du, dv = _directions(phi, res)
    return origin, du, dv, reach, (w, h)


@settings(max_examples=400, deadline=None)
@given(_rays())
def test_trace_equals_the_sorted_reference(rays: Rays) -> None:
    got = trace(*rays)
    want = reference_trace(*rays)
    for g, w, name in zip(got, want, ("ray", "t", "col", "row"), strict=True):
        assert g.dtype == w.dtype, name
        np.testing.assert_array_equal(g, w, err_msg=name)


def test_a_scanners_worth_of_beams_equals_the_reference() -> None:
    """682 beams (a UG01) over 300 x 300 cells, from the grid's centre (a vertex)."""
    phi = np.linspace(-2.0944, 2.0944, 682)
    du, dv = _directions(phi, 0.04)
    for reach in (np.full(682, 5.6), np.linspace(0.0, 9.0, 682)):
        got = trace((150.0, 150.0), du, dv, reach, (300, 300))
        want = reference_trace((150.0, 150.0), du, dv, reach, (300, 300))
        for g, w in zip(got, want, strict=True):
            np.testing.assert_array_equal(g, w)
