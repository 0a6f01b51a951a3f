"""``python -m bench`` (``./dev bench``): every benchmark, each rewriting its section of
docs/benchmarks.md with the machine it ran on. ``--quick`` shortens the soak and the runs."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from tests.support import netns

HERE = Path(__file__).resolve().parent


def main() -> int:
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
    ap.add_argument("--quick", action="store_true", help="short runs (a smoke test)")
    args = ap.parse_args()
    quick_e2e = ["--grids", "50", "--soak-scans", "3000"] if args.quick else []
    plan = [
        ("bench_scip.py", ["--write"]),
        ("bench_stamps.py", ["--write", *(["--scans", "30"] if args.quick else [])]),
        ("bench_tcp.py", ["--write", *(["--seconds", "3", "--rounds", "1"] if args.quick else [])]),
        (
            "bench_ust.py",
            ["--write", *(["--seconds", "3", "--rounds", "1", "--quick"] if args.quick else [])],
        ),
        ("bench_grid.py", ["--write"]),
        (
            "bench_revision.py",
            ["--write", *(["--rounds", "1", "--scans", "50"] if args.quick else [])],
        ),
        ("bench_footprint.py", ["--write", *(["--seconds", "8"] if args.quick else [])]),
        ("bench_startup.py", ["--write", *(["--starts", "1"] if args.quick else [])]),
        ("bench_burst.py", ["--write", *(["--bursts", "50"] if args.quick else [])]),
        ("bench_odom_flood.py", ["--write", *(["--seconds", "3"] if args.quick else [])]),
        ("bench_scan_stream.py", ["--write", *(["--seconds", "3"] if args.quick else [])]),
        ("bench_links_first_second.py", ["--write", *(["--rounds", "1"] if args.quick else [])]),
        ("bench_deskew.py", ["--write", *(["--quick"] if args.quick else [])]),
        ("bench_costmap.py", ["--write", *(["--repeat", "300"] if args.quick else [])]),
        ("bench_e2e.py", ["--write", *quick_e2e]),
        ("bench_viewer.py", ["--write", *(["--frames", "20"] if args.quick else [])]),
        ("bench_foxglove_front.py", ["--write", *(["--messages", "50"] if args.quick else [])]),
    ]
    if netns.available():  # two boards on one machine need root and iproute2
        plan.append(("bench_link.py", ["--write", *(["--seconds", "3"] if args.quick else [])]))
    else:
        print("== bench_link.py skipped: it needs root and iproute2 (network namespaces)")
    for script, extra in plan:
        print(f"== {script}", flush=True)
        code = subprocess.call([sys.executable, str(HERE / script), *extra], cwd=HERE.parent)
        if code:
            print(f"{script} failed with exit code {code}", file=sys.stderr)
            return code
    print("docs/benchmarks.md updated")
    return 0


if __name__ == "__main__":
    sys.exit(main())
