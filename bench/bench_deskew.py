"""On a moving robot: what placing every beam by its own time costs (mapper_service/deskew.py)
and what ``--memory`` adds (mapper_service/memory.py), beside the plain kernel in the same run.

    python bench/bench_deskew.py            # print the table
    python bench/bench_deskew.py --write    # also rewrite the "On a moving robot" section of
                                            # docs/benchmarks.md
    python bench/bench_deskew.py --quick    # fewer runs (a smoke test of the script)
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.bench_fusion import interleaved
from bench.bench_grid import RANGE_MAX, RANGE_MIN, beam_angles, open_space, room
from bench.common import machine, report
from common.pose import Pose
from mapper_service import heap
from mapper_service.deskew import BeamMotion, Directions, FanCache, build_deskewed
from mapper_service.grid import GridSpec, ScanInput, TraversalCache, build_grid
from mapper_service.grid.scan import prepare
from mapper_service.memory import COMPILED, Memory
from mapper_service.motion import end_points

TITLE = "On a moving robot"
STEP_S = 0.1 / 1024  # the URG-04LX's time between beams
T0 = 1_765_000_000 * 10**9
KERNEL = "compiled kernel" if COMPILED else "NumPy path: the kernel is not built here"


def motion(beams: int, speed: float, rate: float) -> BeamMotion:
    """Each beam's pose relative to the first (the stamp): driving ``speed`` m/s forward while
    turning at ``rate`` rad/s."""
    t = np.arange(beams, dtype=np.float64) * STEP_S
    yaw: npt.NDArray[np.float64] = rate * t
    if rate == 0:
        forward: npt.NDArray[np.float64] = speed * t
        return BeamMotion(forward, np.zeros(beams), yaw)
    k = speed / rate
    x: npt.NDArray[np.float64] = k * np.sin(yaw)
    y: npt.NDArray[np.float64] = k * (1 - np.cos(yaw))
    return BeamMotion(x, y, yaw)


def cases(quick: bool) -> dict[str, Callable[[], object]]:
    angles = beam_angles(682)
    ranges = room(angles, 0)
    spec = GridSpec()
    cache, fans = TraversalCache(), FanCache()
    spinning, driving = motion(682, 0.0, 1.0), motion(682, 1.0, 0.5)

    def kernel(m: BeamMotion | None, r: npt.NDArray[np.float32] = ranges) -> Callable[[], object]:
        def run() -> object:
            scan = ScanInput(r, angles, RANGE_MIN, RANGE_MAX)
            return build_deskewed(scan, spec, motion=m, fans=fans, cache=cache)

        return run

    nothing = open_space(angles, 0)

    # a robot spinning in place in the room at 1 rad/s, 10 scans a second: each scan is the
    # room seen from heading 0.1 k (a turn is 63 scans), so what the memory keeps is the blind
    # sector, as on a robot
    turn = [room((angles + 0.1 * k).astype(np.float32), k) for k in range(63)]

    def remembering(corrected: bool, compiled: bool | None = None) -> Callable[[], object]:
        """The memory (5 s) alone on each scan's plain grid, or the corrected kernel and the
        memory: what the service runs per scan (the grid, the hits' end points, the memory).
        ``compiled``: the memory's kernel (None: as the service runs it)."""
        memory, step, directions = Memory(spec, 5.0, compiled=compiled), [0], Directions()
        grids = [build_grid(r, angles, RANGE_MIN, RANGE_MAX, spec, cache=cache) for r in turn]
        hits = [end_points(ScanInput(r, angles, RANGE_MIN, RANGE_MAX), spec, None) for r in turn]

        def run() -> object:
            step[0] += 1
            k = step[0]
            i = k % len(turn)
            if corrected:  # as the core runs them: the scan prepared once, for both
                scan = ScanInput(turn[i], angles, RANGE_MIN, RANGE_MAX)
                ready = prepare(scan, spec)
                data = build_deskewed(scan, spec, motion=spinning, fans=fans, ready=ready)
                pts = end_points(ready, spec, spinning, directions)
            else:
                data, pts = grids[i], hits[i]
            return memory.apply(data, Pose(0.0, 0.0, 0.1 * k), T0 + k * 100_000_000, pts)

        return run

    return {
        "plain kernel (standing still, or no odometry)": kernel(None),
        "corrected, spinning at 1 rad/s": kernel(spinning),
        "corrected, 1 m/s turning at 0.5 rad/s": kernel(driving),
        "open space (every beam no echo), plain kernel": kernel(None, nothing),
        "open space, corrected, spinning at 1 rad/s": kernel(spinning, nothing),
        f"memory alone (`Memory.apply`, 5 s, spinning in the room; {KERNEL})": remembering(
            corrected=False
        ),
        f"corrected (spinning) + memory ({KERNEL})": remembering(corrected=True),
        "memory alone, NumPy path (where the kernel is not built)": remembering(
            corrected=False, compiled=False
        ),
        "corrected (spinning) + memory, NumPy path": remembering(corrected=True, compiled=False),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    heap.keep_freed()  # the mapper's heap settings: its scans reuse freed pages
    ap.add_argument("--write", action="store_true", help="rewrite docs/benchmarks.md")
    ap.add_argument("--quick", action="store_true", help="few runs, for a smoke test")
    args = ap.parse_args()
    rounds, per_round = (3, 10) if args.quick else (40, 50)
    fns = cases(args.quick)
    r = interleaved(fns, rounds, per_round)
    room_base = r["plain kernel (standing still, or no odometry)"]
    open_base = r["open space (every beam no echo), plain kernel"]
    lines = [
        f"Measured by `python bench/bench_deskew.py` on {machine()}.",
        "",
        "One 682-beam URG-04LX room scan (bench_grid's room; its open space, where no beam"
        " hits, for two rows) into the default 300 × 300 grid"
        " at 0.04 m, each beam placed by its own time (beam i at stamp + i · 97.7 µs) from the"
        " motion given, tables cached; timed in turns in one process"
        f" ({rounds} rounds of {per_round} runs each; medians):",
        "",
        "| per scan | median µs | × the plain kernel on the same scene |",
        "|---|---:|---:|",
    ]
    for name, us in r.items():
        base = open_base if name.startswith("open space") else room_base
        lines.append(f"| {name} | {us:.0f} | {us / base:.2f} |")
    extra = r[f"corrected (spinning) + memory ({KERNEL})"] - r["corrected, spinning at 1 rad/s"]
    load = os.getloadavg()[0]
    lines += [
        "",
        "The benchmark's process has the mapper's heap settings (mapper_service/heap.py: freed"
        " pages kept for the next scan).",
        "",
        f"Memory adds {extra:.0f} µs to a corrected scan here (timed together: on a loaded"
        " machine a longer call is preempted more often, so the sum of the parts timed apart is"
        f" lower). The load average was {load:.1f} on {os.cpu_count()} cores during the run."
        " The first corrected scan traces the fan table (the full circle of rays the correction"
        " draws from; once per geometry and range limit).",
    ]
    print("\n".join(lines), file=sys.stderr)
    report(TITLE, lines, write=args.write)


if __name__ == "__main__":
    main()
