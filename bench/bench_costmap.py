"""What a planner's extras cost: the scan filters per scan and the costmap (nav2's inflation)
per grid, beside the plain grid, in the same run (medians).

The scan is a mixed-pixel stand-in: the demo's room (the emulator's built-in world) seen by a
URG-04LX at the origin, and at every depth edge the beam on the far side reads halfway between
the near and the far surface, as the URG-04LX's veiling does. ``--figures`` also renders the
before/after pictures of docs/mapper.md with the project's renderer (localmap.render).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
import numpy.typing as npt

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import machine, median_us, report, sample_grid
from common.messages import Grid, Scan
from localmap.render import costmap_image, encode_png, grey_image
from mapper_service.costmap import Inflater, Inflation, costmap_grid
from mapper_service.filters import ScanFilters, ShadowFilter, SpeckleFilter
from mapper_service.grid import GridSpec, TraversalCache, build_grid
from scanner_service.emulator.world import AMAX, AMIN, default_world

TITLE = "For a planner: scan filters and the costmap"
IMAGES = Path(__file__).resolve().parents[1] / "docs" / "images"
F32 = npt.NDArray[np.float32]


def mixed_pixel_scan() -> tuple[Scan, int]:
    """The stand-in's scan (no noise) and how many mixed pixels it holds."""
    raw = default_world().measure(1.0, 0.1)[AMIN : AMAX + 1]
    r = np.where(raw >= 20, raw / 1000.0, np.inf)
    out = r.copy()
    mixed = 0
    for i in range(1, r.size - 1):
        near = min(r[i - 1], r[i + 1])
        if np.isfinite(r[i]) and near < r[i] - 0.3:  # the far side of a depth edge
            out[i] = (r[i] + near) / 2
            mixed += 1
    angles = ((np.arange(AMIN, AMAX + 1) - 384) * (2 * np.pi / 1024)).astype(np.float32)
    scan = Scan(
        seq=1,
        stamp_ns=1_700_000_000_000_000_000,
        angle_min=float(angles[0]),
        angle_max=float(angles[-1]),
        angle_increment=2 * np.pi / 1024,
        range_min=0.02,
        range_max=5.6,
        ranges=out.astype(np.float32),
        angles=angles,
    )
    return scan, mixed


def _grid(scan: Scan, spec: GridSpec, cache: TraversalCache) -> Grid:
    data = build_grid(scan.ranges, scan.angles, scan.range_min, scan.range_max, spec, cache=cache)
    return sample_grid(data, spec, seq=scan.seq, stamp_ns=scan.stamp_ns)


def figures(scan: Scan, spec: GridSpec, inflation: Inflation) -> list[str]:
    """The before/after pictures, and their names: the part of the room ahead of the scanner
    with the table's legs and the person (x 0.4..4 m, y -2.6..1.6 m), four pixels a cell."""
    cache = TraversalCache()
    raw = _grid(scan, spec, cache)
    clean = _grid(ScanFilters(shadow=ShadowFilter()).apply(scan), spec, cache)
    cost = costmap_grid(clean, Inflater(inflation, spec.width, spec.height, spec.resolution))
    k = 4
    (u0, v0), (u1, v1) = spec.to_cells(0.4, -2.6), spec.to_cells(4.0, 1.6)
    cols = slice(k * round(u0), k * round(u1))
    rows = slice(k * (spec.height - round(v1)), k * (spec.height - round(v0)))  # rows up: +y on top
    pictures = {
        "mixed-pixels-unfiltered.png": grey_image(raw, k),
        "mixed-pixels-shadow-filter.png": grey_image(clean, k),
        "costmap.png": costmap_image(cost, clean, k),
    }
    IMAGES.mkdir(parents=True, exist_ok=True)
    for name, img in pictures.items():
        (IMAGES / name).write_bytes(encode_png(img[rows, cols]))
    return list(pictures)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--write", action="store_true", help="update docs/benchmarks.md")
    ap.add_argument("--figures", action="store_true", help="also render docs/images/ pictures")
    ap.add_argument("--repeat", type=int, default=2000, help="timings per median")
    args = ap.parse_args()
    spec = GridSpec()
    scan, mixed = mixed_pixel_scan()
    cache = TraversalCache()
    grid = _grid(scan, spec, cache)
    shadow = ScanFilters(shadow=ShadowFilter())
    speckle = ScanFilters(speckle=SpeckleFilter())
    both = ScanFilters(shadow=ShadowFilter(), speckle=SpeckleFilter())
    nav2 = Inflation(inflation_radius=0.55, inscribed_radius=0.0, cost_scaling_factor=10.0)
    demo = Inflation(inflation_radius=0.3, inscribed_radius=0.15, cost_scaling_factor=10.0)
    inflate = {p: Inflater(p, spec.width, spec.height, spec.resolution) for p in (nav2, demo)}
    n = args.repeat

    def kernel() -> object:
        return build_grid(scan.ranges, scan.angles, 0.02, 5.6, spec, cache=cache)

    timings = {
        "grid (plain kernel, cached table)": median_us(kernel, repeat=n),
        "shadow filter": median_us(lambda: shadow.apply(scan), repeat=n),
        "speckle filter": median_us(lambda: speckle.apply(scan), repeat=n),
        "both filters": median_us(lambda: both.apply(scan), repeat=n),
        "costmap, 0.55 m (nav2's default radius)": median_us(
            lambda: costmap_grid(grid, inflate[nav2]), repeat=max(n // 4, 50)
        ),
        "costmap, 0.3 m, 0.15 m inscribed (the demo's)": median_us(
            lambda: costmap_grid(grid, inflate[demo]), repeat=max(n // 4, 50)
        ),
    }
    base = timings["grid (plain kernel, cached table)"]
    dropped = both.apply(dataclasses.replace(scan))
    gone = int(np.isnan(dropped.ranges).sum() - np.isnan(scan.ranges).sum())
    lines = [
        f"Machine: {machine()}.",
        "",
        f"Command: `python bench/bench_costmap.py --write` (medians of {n} runs; the costmaps "
        f"of {max(n // 4, 50)}). The scan: the demo's room at the origin with a mixed pixel at "
        f"each of its {mixed} depth edges (682 beams); the filters drop {gone} readings. The "
        "grid: 300 x 300 cells at 4 cm.",
        "",
        "| step | median | × the grid |",
        "|---|---:|---:|",
        *(f"| {k} | {v / 1000:.3f} ms | {v / base:.2f} |" for k, v in timings.items()),
        "",
        "The filters run once per scan before the kernel; the costmap once per grid, only while "
        "something subscribes to `<prefix>/costmap` or `local_costmap`. Timings on a shared "
        "machine move together: the ratios to the grid are the steadier figure.",
    ]
    if args.figures:
        names = figures(scan, spec, demo)
        lines += ["", f"Figures: {', '.join(f'docs/images/{n}' for n in names)}."]
    report(TITLE, lines, write=args.write)
    return 0


if __name__ == "__main__":
    sys.exit(main())
