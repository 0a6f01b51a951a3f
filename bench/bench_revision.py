"""The mapper's per-scan cost against an earlier revision, in the same run: bench_grid's service
measurement (the mapper as a process, a client of a loopback router; 682-beam room scans at
20 Hz; scan → grid latency at the subscriber, and the kernel's build time from the mapper's
status) with the mapper run from this checkout and from a git worktree of ``--rev``, in turns,
so both see the same machine. A refactoring that claims to cost nothing is checked here.

    python bench/bench_revision.py [--rev 072a53a] [--rounds 4] [--scans 300] [--write]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.bench_grid import service
from bench.common import machine, report

TITLE = "The mapper against an earlier revision"
ROOT = Path(__file__).resolve().parents[1]
FIGURES = (
    ("lat_p50", "scan → grid p50 ms"),
    ("lat_p99", "scan → grid p99 ms"),
    ("map_p50", "arrival → grid put p50 ms (status)"),
    ("build_p50", "kernel build p50 ms (status)"),
    ("mapped", "grids/s while flooded"),
)


def _git(*args: str) -> str:
    return subprocess.run(
        ["git", "-C", str(ROOT), *args], check=True, capture_output=True, text=True
    ).stdout.strip()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--rev", default="072a53a", help="the revision to compare with")
    ap.add_argument("--rounds", type=int, default=4, help="turns of each")
    ap.add_argument("--scans", type=int, default=300, help="scans timed a turn, at 20 Hz")
    ap.add_argument("--write", action="store_true", help="rewrite docs/benchmarks.md")
    args = ap.parse_args()
    try:
        rev = _git("rev-parse", "--short", args.rev)
        head = _git("rev-parse", "--short", "HEAD")
    except subprocess.CalledProcessError as e:
        print(f"bench_revision: {args.rev!r} is no revision here ({e.stderr.strip()})")
        return 2
    with tempfile.TemporaryDirectory(prefix="localmap-rev-") as tmp:
        old = Path(tmp) / rev
        _git("worktree", "add", "--detach", "--quiet", str(old), rev)
        try:
            # (this checkout with Zenoh's shared memory, as the revision before declined it
            # only from 5f10101 on: a grid then went to the router through the shared pool)
            trees = {
                f"{rev} (before)": (old, ()),
                f"{head} (this checkout)": (ROOT, ()),
                f"{head}, --shared-memory": (ROOT, ("--shared-memory",)),
            }
            runs: dict[str, list[dict[str, float]]] = {name: [] for name in trees}
            for turn in range(args.rounds):
                for name, (cwd, flags) in trees.items():
                    r = service(2000, 2.0, args.scans, cwd=cwd, flags=flags)
                    runs[name].append(r)
                    print(f"turn {turn + 1}: {name}: {r}", file=sys.stderr)
        finally:
            _git("worktree", "remove", "--force", str(old))
    lines = [
        f"Machine: {machine()}. `python bench/bench_revision.py --rev {args.rev}`: bench_grid's"
        f" service measurement (the mapper as a process, a client of a loopback router;"
        f" {args.scans} 682-beam room scans at 20 Hz a turn, then 2 s of 2000 scans/s offered)"
        f" with the mapper run from each checkout, {args.rounds} turns each, in turns; medians"
        " of the turns.",
        "",
        "| mapper | " + " | ".join(label for _, label in FIGURES) + " |",
        "|---|" + "---:|" * len(FIGURES),
    ]
    for name, rs in runs.items():
        cells = [f"{statistics.median(r[key] for r in rs):.2f}" for key, _ in FIGURES]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    report(TITLE, lines, write=args.write)
    return 0


if __name__ == "__main__":
    sys.exit(main())
