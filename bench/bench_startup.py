"""The mapper's start-up: its first ten scans' time from scan to grid, as a user runs it (the
emulated UG01 at 10 Hz, `localmap router`, scanner and mapper as separate processes, several
starts), and the same path replayed in this process at 10 Hz with each of its parts before and
after (the sorted vs the merged trace; the table built on a thread of the mapping process vs in
a child process); then a robot moving from its start (the correction's fan table built by its
first scan, or in a child meanwhile); then each part alone.

    python bench/bench_startup.py [--starts 3] [--write]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.bench_deskew import motion
from bench.common import machine, report
from mapper_service.deskew import FanCache, build_deskewed, build_fan
from mapper_service.grid import GridSpec, ScanInput, TraversalCache, build_grid, traversal
from mapper_service.table_worker import ChildTables
from tests.support.pipeline import Pipeline
from tests.support.rig import make_scan
from tests.support.trace_reference import reference_trace

TITLE = "Start-up"
SCANS = 10
PERIOD = 0.1


@contextmanager
def _trace(old: bool) -> Iterator[None]:
    """The traversal's trace: the sorted reference (before) or the merged one (now)."""
    fast = traversal.trace
    if old:
        traversal.trace = reference_trace
    try:
        yield
    finally:
        traversal.trace = fast


def first_scans_in_pipeline() -> list[float]:
    """One start of the default set-up: its first ten scans, scan → grid, ms."""
    with tempfile.TemporaryDirectory() as tmp, Pipeline(Path(tmp), period=PERIOD, router=True) as p:
        p.wait(lambda c: len(c.grid_stage_ms) >= SCANS, 30)
        return list(p.counts.grid_stage_ms[:SCANS])


def first_scans_here(*, old_trace: bool, child: bool) -> list[float]:
    """The service's path in this process: a new angle set's scans at 10 Hz on this thread,
    each timed from its start to its grid, while its table is built on a builder thread (that
    pauses while a scan is mapped, as the service's does), in a child process or not."""
    scan, spec = make_scan(1), GridSpec()
    idle = threading.Event()
    idle.set()

    def pause() -> None:
        idle.wait(0.05)

    builder = ThreadPoolExecutor(1)
    make = ChildTables(pause=pause) if child else None
    if make is not None:
        make.start()  # as the service does when it starts, just before its first scan
    cache = TraversalCache(builder=builder, pause=pause, make=make)
    out = []
    with _trace(old_trace):
        next_at = time.perf_counter()
        for _ in range(SCANS):
            idle.clear()
            t0 = time.perf_counter()
            build_grid(scan.ranges, scan.angles, scan.range_min, scan.range_max, spec, cache=cache)
            out.append((time.perf_counter() - t0) * 1e3)
            idle.set()
            next_at += PERIOD
            time.sleep(max(0.0, next_at - time.perf_counter()))
    builder.shutdown(wait=True)
    assert make is None or make.in_child == 1, "the child did not build the table"
    return out


def first_moving_scans_here(*, child: bool) -> tuple[list[float], int]:
    """A robot spinning at 1 rad/s from its start: its first ten scans at 10 Hz, each timed
    from its start to its grid (their traversal table already built), the correction's fan
    table built on this thread by the first (before) or in a child process meanwhile, the
    scans mapped uncorrected until it comes (now); and how many were."""
    scan, spec = make_scan(1), GridSpec()
    ready = ScanInput(scan.ranges, scan.angles, scan.range_min, scan.range_max)
    cache = TraversalCache()
    build_grid(scan.ranges, scan.angles, scan.range_min, scan.range_max, spec, cache=cache)
    spinning = motion(scan.ranges.size, 0.0, 1.0)
    builder = ThreadPoolExecutor(1)
    make = ChildTables() if child else None
    if make is not None:
        make.start()
    fans = FanCache(builder=builder, make=make.fan) if make is not None else FanCache()
    out = []
    next_at = time.perf_counter()
    for _ in range(SCANS):
        t0 = time.perf_counter()
        build_deskewed(ready, spec, motion=spinning, fans=fans, cache=cache)
        out.append((time.perf_counter() - t0) * 1e3)
        next_at += PERIOD
        time.sleep(max(0.0, next_at - time.perf_counter()))
    builder.shutdown(wait=True)
    return out, fans.waited


def _median_ms(fn: Callable[[], object], repeat: int = 15) -> float:
    fn()
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(samples)


def _per_scan(runs: list[list[float]]) -> list[tuple[float, float]]:
    """Per scan index: (median, max) over the runs."""
    return [(statistics.median(c), max(c)) for c in zip(*runs, strict=False)]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--starts", type=int, default=3, help="mapper starts (and in-process runs)")
    ap.add_argument("--write", action="store_true", help="rewrite docs/benchmarks.md")
    args = ap.parse_args()
    spec, scan = GridSpec(), make_scan(1)
    limits = (scan.range_min, scan.range_max)

    def traced() -> object:
        return build_grid(scan.ranges, scan.angles, *limits, spec)

    with _trace(True):
        traced_old = _median_ms(traced)
        fan_old = _median_ms(lambda: build_fan(spec, 5.6), 5)
    traced_new = _median_ms(traced)
    fan_new = _median_ms(lambda: build_fan(spec, 5.6), 5)
    modes = (
        ("sorted trace, table built on a thread (before)", True, False),
        ("merged trace, table built on a thread", False, False),
        ("merged trace, table built in a child process (now)", False, True),
    )
    here: dict[str, list[list[float]]] = {name: [] for name, _, _ in modes}
    pipeline: list[list[float]] = []
    moving: dict[bool, list[list[float]]] = {False: [], True: []}
    uncorrected: dict[bool, list[int]] = {False: [], True: []}
    for _ in range(args.starts):  # interleaved, so a busy spell of the machine hits them all
        for name, old, child in modes:
            here[name].append(first_scans_here(old_trace=old, child=child))
        pipeline.append(first_scans_in_pipeline())
        for child in (False, True):
            times, waited = first_moving_scans_here(child=child)
            moving[child].append(times)
            uncorrected[child].append(waited)
    lines = [
        f"Machine: {machine()}. `python bench/bench_startup.py` (`--starts {args.starts}`): "
        f"the default set-up (emulated UG01 at 10 Hz, `localmap router`, scanner and mapper as "
        f"separate processes) started {args.starts} times, each start's first {SCANS} scans "
        "from the scan's arrival at a subscriber to the grid's; and the same scans' mapping "
        "replayed in the benchmark process at 10 Hz while their table is built beside them, "
        "with the parts before and after, interleaved in the same run. Median (max) over the "
        "starts, ms.",
        "",
        "| scan | pipeline: scan → grid | "
        + " | ".join(f"in process: {name}" for name, _, _ in modes)
        + " |",
        "|---:|---:|" + "---:|" * len(modes),
    ]
    columns = [_per_scan(pipeline), *(_per_scan(here[name]) for name, _, _ in modes)]
    for i in range(SCANS):
        cells = " | ".join(f"{c[i][0]:.1f} ({c[i][1]:.1f})" for c in columns)
        lines.append(f"| {i + 1} | {cells} |")
    lines += [
        "",
        "A robot spinning at 1 rad/s from its start, in process: its first ten scans (their "
        "traversal table built), each from its start to its grid, median (max) over the "
        "starts, ms; the correction's fan table built by the first scan on the mapping thread "
        "(before), or in a child process while the scans are mapped uncorrected (now: "
        f"{statistics.median(uncorrected[True]):g} scans uncorrected, median of the starts).",
        "",
        "| scan | fan built by the first scan (before) | fan built in a child (now) |",
        "|---:|---:|---:|",
    ]
    before, now = _per_scan(moving[False]), _per_scan(moving[True])
    for i in range(SCANS):
        lines.append(
            f"| {i + 1} | {before[i][0]:.1f} ({before[i][1]:.1f}) | "
            f"{now[i][0]:.1f} ({now[i][1]:.1f}) |"
        )
    lines += [
        "",
        "| one part, alone (median of 15) | before | now |",
        "|---|---:|---:|",
        f"| a UG01 scan traced without its table (sorted vs merged trace) | {traced_old:.1f} | "
        f"{traced_new:.1f} |",
        f"| the fan table a first corrected scan builds (on the mapping thread) | {fan_old:.0f} | "
        f"{fan_new:.0f} |",
        "",
        "The goal (issue 33): each of the first ten scans ≤ 20 ms from scan to grid; before, "
        "bench_footprint measured scan 1 → grid 42.7 ms and scan 2 → 27.8 ms. In the pipeline "
        "the first two or three scans are traced while their table is built in the child. The "
        "mapper keeps freed heap for them (mapper_service/heap.py, `keep_freed`, before its "
        "warm-up trace), so they reuse the warm-up's pages: with glibc's defaults they faulted "
        "in their temporaries again, about 2,300 and 1,000 to 2,000 pages (the first two scans "
        "then took 11 to 17 ms and 9 to 15 ms of CPU in the mapper, scan → grid up to 25 ms "
        "and 23 ms; 7 ms each now). The process replay runs in this benchmark's process, with "
        "glibc's defaults and without the service's outputs, so its first scans show the "
        "traces alone. "
        "The child process costs about 30 MB of its own (the interpreter and NumPy) "
        "from the mapper's start until the first table is back, plus the build's peak (~3 × "
        "the 5 MB table) while it builds, out of the mapper's own resident memory; each later "
        "child (a fan table, a new angle set) lives only for its build.",
    ]
    report(TITLE, lines, write=args.write)


if __name__ == "__main__":
    main()
