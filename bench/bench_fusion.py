"""Several scanners, one grid: what fusing a front and a rear URG-04LX costs against one scanner
(the kernel, in this process), and the scan → grid latency of the whole pipeline through a
router with two scanners at 10 Hz each (emulators → scanner services → mapper → here).

    python bench/bench_fusion.py            # print the tables
    python bench/bench_fusion.py --write    # also rewrite the Several scanners section of
                                            # docs/benchmarks.md
    python bench/bench_fusion.py --quick    # fewer runs (a smoke test of the script)
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import DOC, machine, report
from common.messages import PRESETS
from common.pose import Pose
from mapper_service.fusion import Fusion, ScannerMount, source_spec
from mapper_service.grid import GridSpec, ScanInput, TraversalCache, build_grid
from scanner_service.emulator.world import AMAX, AMIN, default_world
from tests.support.pipeline import MOUNTS, Pipeline, percentile

TITLE = "Several scanners"
RANGE_MIN, RANGE_MAX = 0.02, 5.6
F32 = npt.NDArray[np.float32]


def world_scan(mount: ScannerMount, t: float = 1.0) -> ScanInput:
    """What a URG-04LX at ``mount`` sees in the demo's built-in world (no noise): 682 beams,
    error codes as no echo, as the scanner service publishes them."""
    world = dataclasses.replace(default_world(), pose=mount.pose)
    raw = world.measure(t, 0.1)[AMIN : AMAX + 1]
    ranges = np.where(raw >= 20, raw / 1000.0, np.inf).astype(np.float32)
    angles = ((np.arange(AMIN, AMAX + 1) - 384) * (2 * np.pi / 1024)).astype(np.float32)
    return ScanInput(ranges, angles, RANGE_MIN, RANGE_MAX)


def _ns(fn: Callable[[], object]) -> int:
    t0 = time.perf_counter_ns()
    fn()
    return time.perf_counter_ns() - t0


def interleaved(
    fns: dict[str, Callable[[], object]], rounds: int, per_round: int
) -> dict[str, float]:
    """Median µs of each, timed in turns (``per_round`` runs each, ``rounds`` times) so every
    one sees the same machine conditions."""
    samples: dict[str, list[int]] = {k: [] for k in fns}
    for f in fns.values():
        f()  # trace the tables
    for _ in range(rounds):
        for k, f in fns.items():
            samples[k].extend(_ns(f) for _ in range(per_round))
    return {k: statistics.median(v) / 1e3 for k, v in samples.items()}


def after_idle(fns: dict[str, Callable[[], object]], scans: int, idle: float) -> dict[str, float]:
    """p50 µs of each when run every ``idle`` s (cold caches, as in the service), in turns."""
    samples: dict[str, list[int]] = {k: [] for k in fns}
    for f in fns.values():
        f()
    for _ in range(scans):
        for k, f in fns.items():
            time.sleep(idle)
            samples[k].append(_ns(f))
    return {k: float(np.percentile(v, 50)) / 1e3 for k, v in samples.items()}


def _kernel(preset: str, scans: dict[str, ScanInput], quick: bool) -> dict[str, float]:
    front, rear = (ScannerMount(n, Pose(x, y, yaw)) for n, x, y, yaw in MOUNTS)
    spec = GridSpec(values=PRESETS[preset])
    one_spec = source_spec(spec, front)
    one_cache = TraversalCache()
    s = scans["front"]
    rear_spec = source_spec(spec, rear)
    rear_cache = TraversalCache()
    r = scans["rear"]

    def one() -> object:
        return build_grid(s.ranges, s.angles, RANGE_MIN, RANGE_MAX, one_spec, cache=one_cache)

    def one_rear() -> object:
        return build_grid(r.ranges, r.angles, RANGE_MIN, RANGE_MAX, rear_spec, cache=rear_cache)

    fusion = Fusion(spec, [front, rear])
    fusion.update("rear", scans["rear"])
    turn = ["front"]

    def per_grid() -> object:
        # as in the service: the new scan of one scanner, the other's output kept
        turn[0] = "rear" if turn[0] == "front" else "front"
        fusion.update(turn[0], scans[turn[0]])
        return fusion.grid()

    def both() -> object:
        fusion.update("front", scans["front"])
        fusion.update("rear", scans["rear"])
        return fusion.grid()

    # The other way to fuse: one kernel pass over both beam sets. Its cost is bounded below by
    # one pass over the same 1364 beams from a single origin (the rear's turned by π, in angle
    # order so the beam groups still hold).
    angles = np.concatenate([s.angles, (r.angles + np.pi).astype(np.float32)])
    ranges = np.concatenate([s.ranges, r.ranges])
    order = np.argsort(angles, kind="stable")
    angles, ranges = angles[order], ranges[order]
    pass_cache = TraversalCache()

    def one_pass() -> object:
        return build_grid(ranges, angles, RANGE_MIN, RANGE_MAX, spec, cache=pass_cache)

    rounds, per = (5, 50) if quick else (20, 100)
    fns = {
        "one": one,
        "one_rear": one_rear,
        "per_grid": per_grid,
        "both": both,
        "one_pass": one_pass,
        "combine": fusion.grid,
    }
    out = {f"{preset}_{k}": v for k, v in interleaved(fns, rounds, per).items()}
    if preset == "default":
        cold = after_idle(
            {"one": one, "per_grid": per_grid, "both": both}, 40 if quick else 200, 0.05
        )
        out |= {f"cold_{k}": v for k, v in cold.items()}
    return out


def kernel_figures(quick: bool) -> dict[str, float]:
    scans = {n: world_scan(ScannerMount(n, Pose(x, y, yaw))) for n, x, y, yaw in MOUNTS}
    return _kernel("default", scans, quick) | _kernel("ros", scans, quick)


def latency(scanners: int, grids: int) -> dict[str, float]:
    with (
        tempfile.TemporaryDirectory() as tmp,
        Pipeline(Path(tmp), period=0.1, router=True, scanners=scanners) as p,
    ):
        # Past the start: every scanner's table traced (the first scan of each costs ~0.1 s).
        fresh = [m[0] for m in MOUNTS[:scanners]] if scanners > 1 else []
        p.wait(
            lambda c: (
                c.mapper is not None and all(c.mapper.sources.get(n) == "fresh" for n in fresh)
            ),
            timeout=30,
        )
        g1 = p.counts.grids
        p.wait(lambda c: c.grids >= g1 + 5 * scanners, timeout=30)
        p.reset_samples()
        g0, t0 = p.counts.grids, time.monotonic()
        dropped0 = p.counts.mapper.dropped if p.counts.mapper else 0
        p.wait(lambda c: c.grids >= g0 + grids, timeout=grids * 0.1 * 3 + 30)
        dt = time.monotonic() - t0
        lat = list(p.counts.latencies_ms)
        stage = list(p.counts.grid_stage_ms)
        mapper = p.counts.mapper
        return {
            "grid_rate": (p.counts.grids - g0) / dt,
            "n": len(lat),
            "p50": percentile(lat, 50),
            "p99": percentile(lat, 99),
            "stage_p50": percentile(stage, 50),
            "stage_p99": percentile(stage, 99),
            "build_p50": float(mapper.build_ms_p50 or 0) if mapper else float("nan"),
            "dropped": float(mapper.dropped - dropped0) if mapper else float("nan"),
        }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--write", action="store_true", help="rewrite docs/benchmarks.md")
    ap.add_argument("--quick", action="store_true", help="few runs, for a smoke test")
    ap.add_argument("--grids", type=int, default=600, help="grids timed per pipeline run")
    args = ap.parse_args()
    k = kernel_figures(args.quick)
    grids = 60 if args.quick else args.grids
    lat = {n: latency(n, grids) for n in (1, 2)}
    d = "default"
    lines = [
        f"Measured by `python bench/bench_fusion.py` on {machine()}.",
        "",
        "Two URG-04LX scans (682 beams each) of the demo's built-in world, front scanner at "
        "x = +0.2 m, rear at x = −0.2 m facing back, fused into the default 300 × 300 grid at "
        '0.04 m; "one" is the single-scanner kernel on the front scan. Kernel medians, timed '
        "in turns in one process:",
        "",
        "| per grid | default values | `ros` values | × one (default) |",
        "|---|---:|---:|---:|",
        f"| one scanner (`build_grid`) | {k[f'{d}_one']:.0f} µs | {k['ros_one']:.0f} µs | 1 |",
        f"| two scanners, as the service does it: one new scan, the other's output kept "
        f"| {k[f'{d}_per_grid']:.0f} µs | {k['ros_per_grid']:.0f} µs "
        f"| {k[f'{d}_per_grid'] / k[f'{d}_one']:.2f} |",
        f"| two scanners, both scans mapped afresh | {k[f'{d}_both']:.0f} µs "
        f"| {k['ros_both']:.0f} µs | {k[f'{d}_both'] / k[f'{d}_one']:.2f} "
        f"(× front + rear alone: {k[f'{d}_both'] / (k[f'{d}_one'] + k[f'{d}_one_rear']):.2f}) |",
        f"| one kernel pass over both beam sets (lower bound: 1364 beams from one origin) "
        f"| {k[f'{d}_one_pass']:.0f} µs | {k['ros_one_pass']:.0f} µs "
        f"| {k[f'{d}_one_pass'] / k[f'{d}_one']:.2f} |",
        f"| the rear scanner alone (`build_grid`) | {k[f'{d}_one_rear']:.0f} µs "
        f"| {k['ros_one_rear']:.0f} µs | {k[f'{d}_one_rear'] / k[f'{d}_one']:.2f} |",
        f"| combining two kept outputs (`np.maximum` + decoding the values) "
        f"| {k[f'{d}_combine']:.0f} µs | {k['ros_combine']:.0f} µs | — |",
        "",
        "Every 50 ms (cold caches, as in the service), p50: one scanner "
        f"{k['cold_one']:.0f} µs, two scanners per grid {k['cold_per_grid']:.0f} µs "
        f"({k['cold_per_grid'] / k['cold_one']:.2f}×), both afresh {k['cold_both']:.0f} µs "
        f"({k['cold_both'] / k['cold_one']:.2f}×).",
        "",
        "Scan → grid through a router (`tests/support/pipeline.py`, `scanners=2`): from the "
        "emulator writing a scan's last byte to this process holding the grid built from it, "
        f"10 Hz per scanner, {grids} grids:",
        "",
        "| scanners | grids/s | latency p50 | p99 | scan received → grid received p50 / p99 "
        "| mapper build p50 | dropped |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for n, r in lat.items():
        lines.append(
            f"| {n} | {r['grid_rate']:.1f} | {r['p50']:.1f} ms | {r['p99']:.1f} ms "
            f"| {r['stage_p50']:.2f} / {r['stage_p99']:.2f} ms | {r['build_p50']:.2f} ms "
            f"| {r['dropped']:.0f} |"
        )
    lines += [
        "",
        "The latency includes the URG's own transfer and the scanner service (see End to end); "
        "the mapper's part is the scan received → grid received column.",
    ]
    if args.write and f"## {TITLE}\n" not in DOC.read_text():
        DOC.write_text(DOC.read_text().rstrip("\n") + f"\n\n## {TITLE}\n\n(pending)\n")
    report(TITLE, lines, write=args.write)


if __name__ == "__main__":
    main()
