"""Several scanners, one grid: the fused grid equals, cell for cell, the priority-rule union of
each scanner's own grid computed with the exact reference, for any mounts and scans."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common.messages import PRESETS, CellValues
from common.pose import Pose
from mapper_service.fusion import (
    Fusion,
    ScannerMount,
    _decoding,
    build_fused,
    source_spec,
)
from mapper_service.grid import GridSpec, ScanInput
from mapper_service.grid.classify import RANKS, by_rank
from tests.reference_grid import reference_grid
from tests.support.services import ROOT
from tests.support.strategies import scans, specs
from tests.support.uncovered import uncovered

Cells = np.ndarray


def _rank(grid: Cells, values: CellValues) -> Cells:
    order = (values.unknown, values.probably_free, values.free, values.occupied)
    rank = np.full(grid.shape, -1)
    for r, v in enumerate(order):
        rank[grid == v] = r
    assert (rank >= 0).all()
    return rank


def _union(grids: list[Cells], values: CellValues) -> Cells:
    """The priority rule across grids, from their values (the values must be distinct)."""
    order = np.array([values.unknown, values.probably_free, values.free, values.occupied])
    if not grids:
        return np.full(0, values.unknown, dtype=np.int8)
    best = np.maximum.reduce([_rank(g, values) for g in grids])
    union: Cells = order[best].astype(np.int8)
    return union


@st.composite
def mounts(draw: st.DrawFn, spec: GridSpec, name: str) -> ScannerMount:
    half_w, half_h = spec.width * spec.resolution / 2, spec.height * spec.resolution / 2
    res = spec.resolution

    def inside(half: float) -> st.SearchStrategy[float]:
        return st.one_of(
            st.just(0.0), st.just(res / 2), st.floats(-0.95 * half, 0.95 * half, allow_nan=False)
        )

    pose = Pose(
        draw(inside(half_w)),
        draw(inside(half_h)),
        draw(st.one_of(st.just(math.pi), st.floats(-math.pi, math.pi))),
        upside_down=draw(st.booleans()),
    )
    return ScannerMount(name, pose)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_fused_grid_is_the_priority_union_of_the_exact_single_scanner_grids(
    data: st.DataObject,
) -> None:
    with uncovered():  # hypothesis's drawing, half of this test's time under the tracer
        base = data.draw(specs())
        values = data.draw(
            st.sampled_from([CellValues(), PRESETS["ros"], CellValues(7, -3, 90, 12)])
        )
        base = dataclasses.replace(base, values=values)
        n = data.draw(st.integers(2, 3))
        ms = [data.draw(mounts(base, f"s{i}")) for i in range(n)]
        inputs = [ScanInput(*data.draw(scans(base))) for _ in ms]
    singles = [
        reference_grid(s.ranges, s.angles, s.range_min, s.range_max, source_spec(base, m))
        for m, s in zip(ms, inputs, strict=True)
    ]
    expected = _union(singles, values)
    got = build_fused(base, list(zip(ms, inputs, strict=True)))
    np.testing.assert_array_equal(got, expected)
    # The service's way: one scanner's scan at a time, the others' outputs kept.
    fusion = Fusion(base, ms)
    for m, s in zip(ms, inputs, strict=True):
        fusion.update(m.name, s)
    fusion.update(ms[0].name, inputs[0])  # a newer scan replaces the older one
    np.testing.assert_array_equal(fusion.grid(), expected)
    fusion.drop(ms[-1].name)
    np.testing.assert_array_equal(fusion.grid(), _union(singles[:-1], values))


def test_a_scanner_left_out_is_not_in_the_grid() -> None:
    spec = GridSpec(width=40, height=40, resolution=0.1)
    front, rear = ScannerMount("front", Pose(0.5)), ScannerMount("rear", Pose(-0.5, 0.0, math.pi))
    angles = np.linspace(-1.0, 1.0, 50, dtype=np.float32)
    scan = ScanInput(np.full(50, 1.0, np.float32), angles, 0.02, 5.6)
    fusion = Fusion(spec, [front, rear])
    assert fusion.held == ()
    assert (fusion.grid() == spec.values.unknown).all()
    fusion.update("rear", scan)
    fusion.update("front", scan)
    held: tuple[str, ...] = fusion.held
    assert held == ("front", "rear")  # declaration order
    both = fusion.grid()
    fusion.drop("rear")
    front_only = fusion.grid()
    alone = reference_grid(scan.ranges, angles, 0.02, 5.6, source_spec(spec, front))
    np.testing.assert_array_equal(front_only, alone)
    assert (both != front_only).any()  # the rear scanner's cells are gone
    assert (both == spec.values.occupied).sum() > (front_only == spec.values.occupied).sum()


@pytest.mark.parametrize("values", [CellValues(), PRESETS["ros"], CellValues(0, 0, 50, 25)])
def test_ranks_decode_to_the_grids_values(values: CellValues) -> None:
    """Several scanners: the kernel writes ranks (bytes in priority order) and one byte table
    turns them back, whatever the values (even values that share a number)."""
    ranks = by_rank(RANKS)
    assert list(ranks) == sorted(ranks) and len(set(ranks)) == 4
    table = _decoding(values)
    got = np.frombuffer(bytes(ranks).translate(table), dtype=np.int8).tolist()
    assert got == [values.unknown, values.probably_free, values.free, values.occupied]


def test_mount_names_and_poses_are_checked() -> None:
    with pytest.raises(ValueError, match="name"):
        ScannerMount("front.left")
    with pytest.raises(ValueError, match="finite"):
        ScannerMount("front", Pose(math.inf))
    with pytest.raises(ValueError, match="not inside"):
        Fusion(GridSpec(), [ScannerMount("far", Pose(7.0))])
    assert ScannerMount("rear").frame == "rear_laser"


# --- the Grid v1 'sources' field --------------------------------------------------------------


def test_grid_sources_are_optional_on_the_wire() -> None:
    import msgpack

    from common.messages import MAX_SOURCES, MessageError, decode_grid, encode_grid
    from tests.golden import golden_grid

    plain = golden_grid()
    golden = (ROOT / "tests" / "data" / "grid_v1.msgpack").read_bytes()
    assert encode_grid(plain) == golden  # a one-scanner grid: the same bytes as before
    assert decode_grid(golden).sources == {}
    fused = dataclasses.replace(plain, sources={"front": "fresh", "rear": "missing"})
    payload = encode_grid(fused)
    assert decode_grid(payload).sources == {"front": "fresh", "rear": "missing"}
    m = msgpack.unpackb(payload)
    assert {k: v for k, v in m.items() if k != "sources"} == msgpack.unpackb(golden)

    def refused(sources: object) -> str:
        bad = msgpack.packb({**m, "sources": sources})
        with pytest.raises(MessageError) as e:
            decode_grid(bad)
        return e.value.kind

    assert refused(["front"]) == "field_type"
    assert refused({"front": 1}) == "field_type"
    assert refused({1: "fresh"}) == "field_type"
    assert refused({f"s{i}": "fresh" for i in range(MAX_SOURCES + 1)}) == "field_value"
