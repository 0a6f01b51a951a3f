"""Pinned grids: the bytes (SHA-256) of a few grids, recorded from the kernel before it was split
into modules, so that any refactoring of the kernel or of fusion provably changes no cell.

The scenes are built from plain arithmetic (no random generator), so the inputs are the same on
every platform and NumPy version. A changed hash means the output changed: if that is intended,
say why in the commit and record the new hashes."""

from __future__ import annotations

import dataclasses
import hashlib
import math

import numpy as np
import numpy.typing as npt

from common.messages import PRESETS, CellValues
from common.pose import Pose
from mapper_service.fusion import Fusion, ScannerMount
from mapper_service.grid import GridSpec, ScanInput, TraversalCache, build_grid


def _scan(n: int, phase: float) -> ScanInput:
    """n beams over 270°: a wobbly room with some no-echo and invalid readings."""
    angles = ((np.arange(n) - n / 2) * (1.5 * math.pi / n)).astype(np.float32)
    k = np.arange(n, dtype=np.float64)
    ranges = 1.0 + 3.0 * np.abs(np.sin(0.013 * k + phase)) + 0.3 * np.cos(0.21 * k)
    ranges[(np.arange(n) % 37) == 5] = np.inf
    ranges[(np.arange(n) % 53) == 7] = np.nan
    ranges[(np.arange(n) % 71) == 3] = 0.001  # below range_min
    return ScanInput(ranges.astype(np.float32), angles, 0.02, 5.6)


_SPECS = {
    "default": GridSpec(),
    "mounted": GridSpec(mount=Pose(0.37, -0.21, 2.2, upside_down=True)),
    "cropped": GridSpec(
        width=211,
        height=150,
        resolution=0.05,
        angle_min=-1.0,
        angle_max=1.9,
        min_range=0.3,
        max_range=4.0,
        no_echo_range=2.5,
        footprint=(-0.3, -0.2, 0.25, 0.2),
    ),
    "ros": GridSpec(values=PRESETS["ros"], resolution=0.03, width=256, height=256),
    "off": GridSpec(values=CellValues(7, -3, 90, 12), no_echo_range=0.0),
}

_PINNED = {
    "default/682": "f3dc45929360053c",
    "default/1081": "54a3d1919816e3f2",
    "mounted/682": "09040110513a13e0",
    "mounted/1081": "e9db8c705031ad5d",
    "cropped/682": "30f2a615dc7f10ad",
    "cropped/1081": "c85d6f32f0eb78c2",
    "ros/682": "ff3a6148496b2c98",
    "ros/1081": "06c87f94689673b9",
    "off/682": "885c3b9537b29bb2",
    "off/1081": "51fff4a09128f5d3",
    "fused/0": "7a76af70fbd2ad35",
    "fused/1": "887d491c4d8d69f4",
    "fused/2": "2b2ef36704395115",
}


def _digest(grid: npt.NDArray[np.int8]) -> str:
    assert grid.dtype == np.int8
    return hashlib.sha256(grid.tobytes()).hexdigest()[:16]


def _grids() -> dict[str, str]:
    out: dict[str, str] = {}
    for name, spec in _SPECS.items():
        for n in (682, 1081):
            s = _scan(n, 0.4)
            traced = build_grid(s.ranges, s.angles, s.range_min, s.range_max, spec)
            cache = TraversalCache()
            cached = build_grid(s.ranges, s.angles, s.range_min, s.range_max, spec, cache=cache)
            again = build_grid(s.ranges, s.angles, s.range_min, s.range_max, spec, cache=cache)
            np.testing.assert_array_equal(traced, cached)
            np.testing.assert_array_equal(cached, again)
            assert len(np.unique(cached)) >= 3  # a scene that marks cells, not a blank grid
            out[f"{name}/{n}"] = _digest(cached)
    for i, values in enumerate((CellValues(), PRESETS["ros"], CellValues(0, 0, 50, 25))):
        spec = dataclasses.replace(_SPECS["cropped"], values=values)
        fusion = Fusion(
            spec,
            [
                ScannerMount("front", Pose(0.2, 0.05)),
                ScannerMount("rear", Pose(-0.2, 0.0, math.pi, upside_down=True)),
            ],
        )
        fusion.update("front", _scan(682, 0.1))
        fusion.update("rear", _scan(1081, 1.3))
        out[f"fused/{i}"] = _digest(fusion.grid())
    return out


def test_grids_are_byte_identical_to_the_pinned_ones() -> None:
    assert _grids() == _PINNED
