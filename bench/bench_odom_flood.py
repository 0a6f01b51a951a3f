"""Odometry floods against the mapper: the scanner on the emulator at 10 Hz, the mapper, and
this process sending 100 kB payloads on ``<prefix>/odom`` as fast as it can for ``--seconds``,
three times, each after a quiet spell of the same length. Per spell: grids a second, scan to
grid p50/p99, the mapper's resident MB at its end, and what the mapper refused (by kind).
The quiet spells are the baseline, in the same run.

    python bench/bench_odom_flood.py [--seconds 8] [--write]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import msgpack
import zenoh

from bench.common import machine, report
from common.odometry import Odometry
from tests.support.pipeline import Pipeline, percentile, rss_mb

PAYLOAD = 100_000  # bytes: a nested msgpack map, as the attack sent


def _nested() -> bytes:
    """A 100 kB msgpack payload of nested maps and arrays (costly to decode)."""
    inner: object = [0] * 10
    while len(msgpack.packb(inner)) < PAYLOAD:
        inner = {"a": inner, "b": [inner, 1.5, "x" * 64]}
    out = msgpack.packb(inner)
    assert isinstance(out, bytes)
    return out


def _spell(p: Pipeline, seconds: float, flood: bytes | None) -> dict[str, object]:
    assert p.session is not None
    pub = p.session.declare_publisher(p.keys.odom, encoding=zenoh.Encoding(Odometry.ENCODING))
    p.reset_samples()
    grids0 = p.counts.grids
    t0 = time.monotonic()
    sent = 0
    while (now := time.monotonic()) - t0 < seconds:
        if flood is None:
            time.sleep(0.05)
        else:
            pub.put(flood)
            sent += 1
    dt = now - t0
    pub.undeclare()
    stages = list(p.counts.grid_stage_ms)
    seen = p.counts.mapper_reports
    p.wait(lambda c: c.mapper_reports > seen, timeout=10)  # the refusals counted so far
    mapper = p.counts.mapper
    return {
        "rate": (p.counts.grids - grids0) / dt,
        "p50": statistics.median(stages) if stages else float("nan"),
        "p99": percentile(stages, 99),
        "rss": rss_mb(p.proc("mapper").pid),
        "sent": sent / dt,
        "refused": dict(mapper.odom_rejected) if mapper else {},
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=8.0, help="each spell, quiet or flooded")
    ap.add_argument("--write", action="store_true")
    args = ap.parse_args()
    flood = _nested()
    rows = []
    with tempfile.TemporaryDirectory() as tmp, Pipeline(Path(tmp), period=0.1) as p:
        start_rss = rss_mb(p.proc("mapper").pid)
        for i in range(3):
            rows.append((f"quiet {i + 1}", _spell(p, args.seconds, None)))
            rows.append((f"flood {i + 1}", _spell(p, args.seconds, flood)))
    lines = [
        f"Machine: {machine()}. `python bench/bench_odom_flood.py`: the scanner on the emulator "
        f"at 10 Hz and the mapper as in the demo; this process sends {PAYLOAD // 1000} kB msgpack "
        f"payloads on `<prefix>/odom` as fast as it can for {args.seconds:g} s, three times, "
        "each after a quiet spell of the same length (the baseline). Mapper resident memory "
        f"at start: {start_rss:.1f} MB.",
        "",
        "| spell | payloads/s sent | grids/s | scan→grid p50 ms | p99 ms | mapper MB at its end |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name, r in rows:
        lines.append(
            f"| {name} | {r['sent']:.0f} | {r['rate']:.1f} | {r['p50']:.1f} | {r['p99']:.1f} | "
            f"{r['rss']:.1f} |"
        )
    refused = rows[-1][1]["refused"]
    lines += [
        "",
        f"Refused by the mapper over the run, by kind: {refused}. Every flooded payload is "
        "refused by its size before it is decoded (`odom_too_large`), so a flood costs the "
        "mapper a length check and a counter per payload.",
    ]
    report("Odometry floods", lines, write=args.write)


if __name__ == "__main__":
    main()
