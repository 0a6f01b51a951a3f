"""Each service's footprint as a user runs it: the process on the emulator at 10 Hz with the
default set-up (peers of a ``localmap router``), its resident memory and CPU, beside what the
same run measures of the floor (Python + NumPy + a Zenoh session publishing 90 kB at 10 Hz),
of zenoh's own defaults (its shared-memory copies), and of each part on its own. (The mapper's
start-up, its first scans' time from scan to grid, is bench/bench_startup.py's.)

    python bench/bench_footprint.py [--seconds 20] [--write]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import machine, report
from bench.hops import router_process
from mapper_service.grid import GridSpec, TraversalCache, build_grid
from tests.support.pipeline import ROOT, Pipeline
from tests.support.rig import make_scan

# (name, flags for both services, behind a stock Zenoh router): the default set-up behind
# `localmap router`, beside it what it differs by, and the same behind a router with Zenoh's
# stock configuration (shared memory on), the services its clients (every scan through it).
RUNS = (
    ("default (ROS 2 bridge copy on, no ROS 2 subscriber)", (), False),
    ("--no-ros2", ("--no-ros2",), False),
    ("--shared-memory (Zenoh's own default)", ("--shared-memory",), False),
    ("behind a stock Zenoh router, its clients", (), True),
    (
        "behind a stock Zenoh router, its clients, --shared-memory (before)",
        ("--shared-memory",),
        True,
    ),
)
IMPORTS = (
    ("python alone", "pass"),
    ("+ numpy", "import numpy"),
    ("+ numpy, zenoh", "import numpy, zenoh"),
    ("scanner_service's imports", "import scanner_service.__main__"),
    ("mapper_service's imports", "import mapper_service.__main__"),
)


def _python_mb(code: str) -> float:
    rss = "print(open('/proc/self/status').read().split('VmRSS:')[1].split()[0])"
    probe = f"{code}\n{rss}"
    out = subprocess.run(
        [sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, check=True
    )
    return float(out.stdout.split()[-1]) / 1024


def _floor_mb(endpoint: str, *extra: str) -> float:
    out = subprocess.run(
        [sys.executable, "-m", "bench.footprint_floor", endpoint, *extra],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    )
    return float(out.stdout.split()[-1])


def _service_run(flags: tuple[str, ...], stock: bool, seconds: float) -> dict[str, object]:
    with (
        tempfile.TemporaryDirectory() as tmp,
        Pipeline(
            Path(tmp),
            period=0.1,
            router=True,
            direct=not stock,
            service_flags=flags,
            stock_router=stock,
        ) as p,
    ):
        p.wait(lambda c: len(c.grid_stage_ms) >= 10, 30)
        usage = p.usage(seconds)
        mapper = p.counts.mapper
        return {"usage": usage, "mapper": mapper}


def _accounting(
    runs: list[tuple[str, dict[str, object]]],
    parts: dict[str, float],
    floor: float,
    floor_shm: float,
    table: float,
) -> list[str]:
    """Where each service's resident memory above the floor goes, in words, from this run."""
    rss = {
        name: {n: u["rss"] for n, u in r["usage"].items()}  # type: ignore[attr-defined]
        for name, r in runs
    }
    default, bare, before, stock, stock_before = (rss[name] for name, _, _ in RUNS)
    base = parts["+ numpy, zenoh"]
    ours = parts["mapper_service's imports"] - base
    return [
        f"Of each service's figure, {floor:.0f} MB is the floor: the interpreter "
        f"({parts['python alone']:.0f} MB), NumPy ({parts['+ numpy'] - parts['python alone']:.0f}),"
        f" Zenoh's library ({base - parts['+ numpy']:.0f}) and a session's runtime, links and "
        f"buffers ({floor - base:.0f}; its transmit queues and batch size changed nothing "
        "measurable here). Our own modules add "
        f"{ours:.0f} MB on import; the ROS 2 copy's modules (CDR codec, message types, "
        f"rmw_zenoh, hashlib's OpenSSL) {default['mapper'] - bare['mapper']:.1f} MB (mapper) "
        f"and {default['scanner'] - bare['scanner']:.1f} MB (scanner), loaded only when a ROS 2 "
        f"output is on (`--no-ros2`: not at all); the mapper's traversal table {table:.1f} MB "
        "(int32 cell indices) plus its grid buffers and status. Zenoh's shared memory (its "
        f"default) adds {before['scanner'] - default['scanner']:.0f} MB (scanner) and "
        f"{before['mapper'] - default['mapper']:.0f} MB (mapper), {floor_shm - floor:.0f} MB "
        "to the bare floor: it copies every message above 3 kB into a shared-memory pool of "
        "its own (16 MB, mapped per link), and maps the pool of whoever forwards it data that "
        "way: behind a stock router, the mapper holds "
        f"{stock_before['mapper']:.0f} MB with it and {stock['mapper']:.0f} MB without. The "
        "services decline it unless `--shared-memory` or a config file asks "
        "(docs/deploy.md), so their footprint is their own whatever the router's "
        "configuration. On a Pi-class board (64-bit Raspberry Pi OS, the same wheels) expect "
        "the same figures within about 10 %: the interpreter, NumPy and Zenoh dominate, and "
        "none of it scales with the board.",
    ]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0, help="measured per run")
    ap.add_argument("--write", action="store_true")
    args = ap.parse_args()
    parts = [(name, _python_mb(code)) for name, code in IMPORTS]
    with router_process() as ep:
        floor = _floor_mb(ep)
    with router_process(stock=True) as ep:  # shared memory takes both ends
        floor_shm = _floor_mb(ep, "--zenoh-default")
    runs = [(name, _service_run(flags, stock, args.seconds)) for name, flags, stock in RUNS]
    for name, r in runs:
        print(name, r, flush=True)
    cache = TraversalCache()
    s = make_scan(1)
    build_grid(s.ranges, s.angles, s.range_min, s.range_max, GridSpec(), cache=cache)
    lines = [
        f"Machine: {machine()}. `python bench/bench_footprint.py` (run by `./dev bench`): the "
        "emulator at 10 Hz in the benchmark process, `localmap router`, scanner and mapper as "
        "separate processes with the default set-up (peers of the router), medians of "
        f"{args.seconds:g} s in 4 windows; then the same behind a router with Zenoh's stock "
        "configuration (`tests/support/stock_router.py`: shared memory on), the services its "
        "clients, so every scan and grid goes through it.",
        "",
        "### Resident memory and CPU per service at 10 Hz",
        "",
        "Goals: scanner ≤ 60 MB, mapper ≤ 80 MB (one scanner); scanner ≤ 3 %, mapper ≤ 5 % of "
        "one core.",
        "",
        "| set-up | scanner MB | scanner CPU % | mapper MB | mapper CPU % |",
        "|---|---:|---:|---:|---:|",
    ]
    for name, r in runs:
        u: dict[str, dict[str, float]] = r["usage"]  # type: ignore[assignment]
        lines.append(
            f"| {name} | {u['scanner']['rss']:.1f} | {u['scanner']['cpu']:.2f} | "
            f"{u['mapper']['rss']:.1f} | {u['mapper']['cpu']:.2f} |"
        )
    lines += [
        "",
        "### Where it goes (same run)",
        "",
        "| part | resident MB |",
        "|---|---:|",
        *[f"| {name} (a process that imports it and stops) | {mb:.1f} |" for name, mb in parts],
        f"| the floor: numpy + a Zenoh client publishing 90 kB at 10 Hz | {floor:.1f} |",
        "| the floor with zenoh's shared memory on (its default), behind a stock router | "
        f"{floor_shm:.1f} |",
        f"| the mapper's traversal table, 682 beams (UG01), 300 × 300 cells | "
        f"{cache.nbytes / 1e6:.1f} |",
        "",
        *_accounting(runs, dict(parts), floor, floor_shm, cache.nbytes / 1e6),
    ]
    report("Footprint", lines, write=args.write)


if __name__ == "__main__":
    main()
