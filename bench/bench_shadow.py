"""The shadow filter's two modes on the same scans: readings dropped per scan, occupied cells
lost against the unfiltered grid, and ghosts left (medians per scan, the worst beside them).

The scans: the three real captures of tests/data/scip (a URG-04LX, a UTM-30LX, a UXM-30LX-E,
one scan each); the emulator's room (its built-in world, the spec sheet's noise and dropouts,
the person walking) for 30 scans; and the same scans with a mixed pixel at each depth edge
(the far beam beside a near one reads a random mix of the two, 20..80 % of the way), where
the truth is known. A ghost is a kept reading farther from every true surface (the world's
exact geometry, cast at eight times the beams) than the spec's tolerance, at least 1.5 cells;
the real captures have no truth, so no ghost count. ``--figures`` renders the before and after
pictures of docs/mapper.md with the project's renderer (localmap.render).
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import numpy.typing as npt

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import report, sample_grid
from common.messages import Grid, Scan
from localmap.render import encode_png, grey_image
from mapper_service.filters import SHADOW_MODES, ScanFilters, ShadowFilter
from mapper_service.grid import GridSpec, build_grid
from scanner_service.emulator.world import AMAX, AMIN, World, default_world
from tests.support.mixed_pixels import CAPTURES, real_scan

TITLE = "The shadow filter: edges against laser_filters"
IMAGES = Path(__file__).resolve().parents[1] / "docs" / "images"
F64 = npt.NDArray[np.float64]
SCANS = 30


def _scan(r: F64, seq: int) -> Scan:
    angles = World.step_angles(np.arange(AMIN, AMAX + 1))
    return Scan(
        seq=seq,
        stamp_ns=seq * 100_000_000,
        angle_min=float(angles[0]),
        angle_max=float(angles[-1]),
        angle_increment=float(angles[1] - angles[0]),
        range_min=0.02,
        range_max=5.6,
        ranges=r.astype(np.float32),
        angles=angles.astype(np.float32),
    )


def room(mixed: bool, seed: int = 1) -> Iterator[tuple[Scan, tuple[F64, F64]]]:
    """The emulator's room, scan by scan, with the true surface points of each scan."""
    w, rng = default_world(), np.random.default_rng(seed)
    for k in range(SCANS):
        t0 = k * 0.1
        raw = w.measure(t0, 0.1, rng)[AMIN : AMAX + 1]
        r = np.where(raw >= 20, raw / 1000.0, np.inf)
        if mixed:
            exact = w.measure(t0, 0.1)[AMIN : AMAX + 1] / 1000.0
            out = r.copy()
            for i in range(1, r.size - 1):
                j = i - 1 if exact[i - 1] < exact[i + 1] else i + 1
                edge = exact[j] >= 0.02 and exact[i] >= 0.02 and exact[j] < exact[i] - 0.3
                if edge and np.isfinite(r[i]) and np.isfinite(r[j]):
                    mix = rng.uniform(0.2, 0.8)
                    out[i] = mix * r[i] + (1 - mix) * r[j]
            r = out
        steps = np.linspace(0, 768, 768 * 8 + 1)
        a = w.step_angles(steps)
        d = w.raycast(a, t0 + steps * (0.1 / 1024)).distance
        ok = np.isfinite(d) & (d <= 5.6)
        yield _scan(r, k), (d[ok] * np.cos(a[ok]), d[ok] * np.sin(a[ok]))


def ghosts(scan: Scan, truth: tuple[F64, F64], spec: GridSpec) -> int:
    r, a = scan.ranges.astype(np.float64), scan.angles.astype(np.float64)
    f = np.isfinite(r)
    x, y = r[f] * np.cos(a[f]), r[f] * np.sin(a[f])
    px, py = truth
    d = np.sqrt(((x[:, None] - px[None]) ** 2 + (y[:, None] - py[None]) ** 2).min(axis=1))
    # the spec's band, with a hair for the emulator's rounding to millimetres
    tol = np.maximum(1.05 * np.maximum(0.03, 0.03 * r[f]), 1.5 * spec.resolution)
    return int(np.count_nonzero(d > tol))


def _occupied(scan: Scan, spec: GridSpec) -> npt.NDArray[np.bool_]:
    g = build_grid(scan.ranges, scan.angles, scan.range_min, scan.range_max, spec)
    out: npt.NDArray[np.bool_] = g == spec.values.occupied
    return out


@dataclasses.dataclass
class Figures:
    dropped: list[int] = dataclasses.field(default_factory=list)
    share: list[float] = dataclasses.field(default_factory=list)  # of the echoes
    lost: list[float] = dataclasses.field(default_factory=list)  # of the occupied cells
    ghosts: list[int] = dataclasses.field(default_factory=list)

    def add(self, scan: Scan, mode: str, spec: GridSpec, truth: tuple[F64, F64] | None) -> None:
        f = ScanFilters(shadow=ShadowFilter(mode=mode))
        out = f.apply(scan)
        before, after = _occupied(scan, spec), _occupied(out, spec)
        self.dropped.append(f.shadow_dropped)
        self.share.append(f.shadow_dropped / max(int(np.isfinite(scan.ranges).sum()), 1))
        self.lost.append(int((before & ~after).sum()) / max(int(before.sum()), 1))
        if truth is not None:
            self.ghosts.append(ghosts(out, truth, spec))

    def row(self, name: str, mode: str, unfiltered_ghosts: list[int]) -> str:
        def med(v: list[float] | list[int], pct: bool = False) -> str:
            m, w = statistics.median(v), max(v)
            return f"{100 * m:.1f} % ({100 * w:.1f} %)" if pct else f"{m:g} ({w:g})"

        g = f"{med(self.ghosts)} of {med(unfiltered_ghosts)}" if self.ghosts else "no truth"
        return (
            f"| {name} | {mode} | {med(self.dropped)} | {med(self.share, True)} "
            f"| {med(self.lost, True)} | {g} |"
        )


def measure(spec: GridSpec) -> list[str]:
    rows = []
    real = {m: Figures() for m in SHADOW_MODES}
    for model in CAPTURES:
        scan = real_scan(model)
        for m in SHADOW_MODES:
            real[m].add(scan, m, spec, None)
    rows += [real[m].row(f"real captures ({', '.join(CAPTURES)})", m, []) for m in SHADOW_MODES]
    for mixed, name in ((False, "emulator's room"), (True, "emulator's room + mixed pixels")):
        figs = {m: Figures() for m in SHADOW_MODES}
        unfiltered = []
        for scan, truth in room(mixed):
            unfiltered.append(ghosts(scan, truth, spec))
            for m in SHADOW_MODES:
                figs[m].add(scan, m, spec, truth)
        rows += [figs[m].row(f"{name}, {SCANS} scans", m, unfiltered) for m in SHADOW_MODES]
    return rows


def _grid(scan: Scan, spec: GridSpec) -> Grid:
    data = build_grid(scan.ranges, scan.angles, scan.range_min, scan.range_max, spec)
    return sample_grid(data, spec)


def figures(spec: GridSpec) -> list[str]:
    """The real URG-04LX capture unfiltered, in laser_filters' mode and in the edges mode,
    cropped to its walls, three pixels a cell."""
    scan = real_scan("URG-04LX")
    k = 3
    grids = {
        "shadow-urg04lx-unfiltered.png": _grid(scan, spec),
        "shadow-urg04lx-laser-filters.png": _grid(
            ScanFilters(shadow=ShadowFilter(mode="laser_filters")).apply(scan), spec
        ),
        "shadow-urg04lx-edges.png": _grid(ScanFilters(shadow=ShadowFilter()).apply(scan), spec),
    }
    cells = np.asarray(grids["shadow-urg04lx-unfiltered.png"].data).reshape(spec.height, -1)
    seen = np.argwhere(cells == spec.values.occupied)  # the walls, and a margin about them
    (v0, u0), (v1, u1) = seen.min(axis=0) - 3, seen.max(axis=0) + 4
    rows = slice(k * (spec.height - v1), k * (spec.height - v0))  # rows up: +y on top
    cols = slice(k * u0, k * u1)
    IMAGES.mkdir(parents=True, exist_ok=True)
    for name, g in grids.items():
        (IMAGES / name).write_bytes(encode_png(np.ascontiguousarray(grey_image(g, k)[rows, cols])))
    return list(grids)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--write", action="store_true", help="update docs/benchmarks.md")
    ap.add_argument("--figures", action="store_true", help="also render docs/images/ pictures")
    args = ap.parse_args()
    spec = GridSpec()
    lines = [
        "Command: `python bench/bench_shadow.py --write`. Medians per scan, the worst in "
        "brackets; the grid 300 x 300 cells at 4 cm; both modes at their defaults (10°). Lost: "
        "occupied cells of the unfiltered grid that the filtered grid does not mark. Ghosts: "
        "kept readings off every true surface, against the unfiltered scan's.",
        "",
        "| scans | mode | readings dropped | of the echoes | occupied cells lost | ghosts |",
        "|---|---|---:|---:|---:|---:|",
        *measure(spec),
    ]
    if args.figures:
        names = figures(spec)
        lines += ["", f"Figures: {', '.join(f'docs/images/{n}' for n in names)}."]
    report(TITLE, lines, write=args.write)
    return 0


if __name__ == "__main__":
    sys.exit(main())
