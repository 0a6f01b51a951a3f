"""Mapper benchmarks: the grid kernel against the original article's fixed-step walk (timed in
the same run, interleaved), how the kernel's cost grows with beams, grid size and resolution,
and the mapper service through a Zenoh router on loopback (throughput, scan→grid latency).

    python bench/bench_grid.py            # print the tables
    python bench/bench_grid.py --write    # also rewrite the Mapper section of docs/benchmarks.md
    python bench/bench_grid.py --quick    # fewer runs (a smoke test of the script)
"""

from __future__ import annotations

import argparse
import functools
import math
import statistics
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import numpy.typing as npt

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import zenoh

from bench.common import machine, report
from common.keys import Keys
from common.messages import Scan, decode_status, encode_scan
from common.router import LoopbackRouter
from localmap.demo.supervise import Child
from mapper_service.grid import GridSpec, TraversalCache, build_grid
from tests.support.baseline_walk import baseline_grid

F32 = npt.NDArray[np.float32]
RANGE_MIN, RANGE_MAX = 0.02, 5.6


# --- scenes ---------------------------------------------------------------------------------


def beam_angles(n: int) -> F32:
    """682: the URG-04LX (steps 44..725 of 1024); otherwise n beams over 270°."""
    if n == 682:
        return ((np.arange(44, 726) - 384) * (2 * np.pi / 1024)).astype(np.float32)
    return np.linspace(-0.75 * np.pi, 0.75 * np.pi, n).astype(np.float32)


def room(angles: F32, seed: int = 0) -> F32:
    """A 9 m x 4 m room around the scanner with a pillar and a doorway onto a corridor whose
    far wall is out of range; 1 cm noise; 1 % invalid readings."""
    rng = np.random.default_rng(seed)
    a = angles.astype(np.float64)
    c, s = np.cos(a), np.sin(a)
    best = np.full(a.size, np.inf)

    def wall(x0: float, y0: float, x1: float, y1: float) -> None:
        ex, ey = x1 - x0, y1 - y0
        den = c * ey - s * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (x0 * ey - y0 * ex) / den
            u = (x0 * s - y0 * c) / den
        ok = (np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1)
        np.minimum(best, np.where(ok, t, np.inf), out=best)

    x0, x1, y0, y1 = -2.5, 6.5, -1.5, 2.5
    wall(x0, y0, x1, y0)
    wall(x1, y0, x1, y1)
    wall(x0, y0, x0, y1)
    wall(x0, y1, 1.0, y1)
    wall(2.0, y1, x1, y1)  # the doorway is 1..2 m along the top wall
    wall(-3.0, 6.5, 8.0, 6.5)  # the corridor's far wall
    px, py, pr = 2.0, 0.8, 0.3  # a pillar
    b = c * px + s * py
    disc = b * b - (px * px + py * py - pr * pr)
    with np.errstate(invalid="ignore"):
        tp = b - np.sqrt(disc)
    np.minimum(best, np.where((disc >= 0) & (tp > 0), tp, np.inf), out=best)
    r = best + rng.normal(0, 0.01, a.size)
    r[r >= RANGE_MAX] = np.inf
    r[rng.random(a.size) < 0.01] = np.nan
    ranges: F32 = r.astype(np.float32)
    return ranges


def scattered(angles: F32, seed: int = 0) -> F32:
    """No structure at all: each beam uniform in 0.3..5.5 m, 15 % no echo (a worst case)."""
    rng = np.random.default_rng(seed)
    r = rng.uniform(0.3, 5.5, angles.size).astype(np.float32)
    r[rng.random(angles.size) < 0.15] = np.inf
    return r


def open_space(angles: F32, seed: int = 0) -> F32:
    """Nothing in range: every beam is a no-echo beam out to range_max."""
    return np.full(angles.size, np.inf, dtype=np.float32)


SCENES: dict[str, Callable[[F32, int], F32]] = {
    "room (9 × 4 m, pillar, doorway)": room,
    "scattered (uniform 0.3–5.5 m, 15 % no echo)": scattered,
    "open space (all no echo)": open_space,
}


# --- timing ---------------------------------------------------------------------------------


def _once_ns(fn: Callable[[], object]) -> int:
    t0 = time.perf_counter_ns()
    fn()
    return time.perf_counter_ns() - t0


def kernel_after_idle(ranges: F32, angles: F32, scans: int, idle: float) -> tuple[float, float]:
    """The kernel as the service runs it at 20 Hz: each scan after ``idle`` seconds asleep, so
    the CPU's caches (and, on a VM, the vCPU) have gone cold. (p50, p99) in µs."""
    spec = GridSpec()
    cache = TraversalCache()
    build_grid(ranges, angles, RANGE_MIN, RANGE_MAX, spec, cache=cache)
    samples = []
    for _ in range(scans):
        time.sleep(idle)
        samples.append(
            _once_ns(lambda: build_grid(ranges, angles, RANGE_MIN, RANGE_MAX, spec, cache=cache))
        )
    return float(np.percentile(samples, 50)) / 1e3, float(np.percentile(samples, 99)) / 1e3


def kernel_vs_baseline(ranges: F32, angles: F32, rounds: int, per_round: int) -> dict[str, float]:
    """Interleave: one baseline run, then ``per_round`` kernel runs, ``rounds`` times, so both
    see the same machine conditions. Medians of all samples."""
    spec = GridSpec()
    kernel = functools.partial(
        build_grid, ranges, angles, RANGE_MIN, RANGE_MAX, spec, cache=TraversalCache()
    )
    walk = functools.partial(
        baseline_grid, ranges, angles, spec, range_min=RANGE_MIN, range_max=RANGE_MAX
    )
    cold = _once_ns(kernel)
    fast: list[int] = []
    slow: list[int] = []
    for _ in range(rounds):
        slow.append(_once_ns(walk))
        fast.extend(_once_ns(kernel) for _ in range(per_round))
    g, w = kernel(), walk()
    k_us = statistics.median(fast) / 1e3
    b_us = statistics.median(slow) / 1e3
    return {
        "kernel_us": k_us,
        "kernel_p90_us": float(np.percentile(fast, 90)) / 1e3,
        "baseline_us": b_us,
        "speedup": b_us / k_us,
        "cold_ms": cold / 1e6,
        "known": int((g != spec.values.unknown).sum()),
        "missed": int(((g != spec.values.unknown) & (w == spec.values.unknown)).sum()),
    }


class Config:
    """One scaling point: its cache is warmed once; samples are added in several passes."""

    def __init__(self, beams: int, width: int, res: float) -> None:
        self.angles = beam_angles(beams)
        self.ranges = room(self.angles)
        self.spec = GridSpec(width=width, height=width, resolution=res)
        self.cache = TraversalCache()
        self.cold_ms = self._once() / 1e6
        self.samples: list[int] = []

    def _once(self) -> int:
        a, r, spec, cache = self.angles, self.ranges, self.spec, self.cache
        return _once_ns(lambda: build_grid(r, a, RANGE_MIN, RANGE_MAX, spec, cache=cache))

    def run(self, seconds: float) -> None:
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end or len(self.samples) < 10:
            self.samples.append(self._once())

    @property
    def us(self) -> float:
        return statistics.median(self.samples) / 1e3

    @property
    def table_mb(self) -> float:
        table = self.cache.table(self.angles, self.spec, RANGE_MAX, RANGE_MAX)
        return table.nbytes / 1e6 if table is not None else math.nan


# --- the service through Zenoh --------------------------------------------------------------


def _scan_seq(payload: bytes) -> int:
    m = msgpack.unpackb(payload, raw=False)
    return int(m["scan_seq"]) if not m["stale"] else -1


def service(
    rate_offered: float,
    seconds: float,
    latency_scans: int,
    cwd: Path | None = None,
    flags: tuple[str, ...] = (),
) -> dict[str, float]:
    """The mapper as a process (run from ``cwd``: another checkout's, to compare revisions;
    with ``flags`` added to its command line)."""
    router = LoopbackRouter().open()
    keys = Keys("benchgrid")
    child = Child(
        "mapper",
        [
            "-m",
            "mapper_service",
            *router.client_args,
            "--prefix",
            keys.prefix,
            "--stale-timeout",
            "30",
            *flags,
        ],
        echo=False,
        cwd=cwd,
    )
    session = router.client()
    arrivals: dict[int, int] = {}
    lock = threading.Lock()

    def on_grid(sample: zenoh.Sample) -> None:
        now = time.perf_counter_ns()
        seq = _scan_seq(sample.payload.to_bytes())
        with lock:
            arrivals.setdefault(seq, now)

    statuses: list[dict[str, object]] = []
    sub = session.declare_subscriber(keys.grid, on_grid)
    status_sub = session.declare_subscriber(
        keys.status("mapper"),
        lambda s: statuses.append(decode_status(s.payload.to_bytes()).fields),
    )
    try:
        child.start()
        child.wait_for(r"mapper ready")
        pub = session.declare_publisher(
            keys.scan,
            encoding=zenoh.Encoding(Scan.ENCODING),
            congestion_control=zenoh.CongestionControl.BLOCK,
            express=True,  # as the scanner service publishes
        )
        matched = threading.Event()

        def on_matching(status: Any) -> None:  # the stub says bool; it is a MatchingStatus
            if status.matching:
                matched.set()

        listener = pub.declare_matching_listener(on_matching)
        now: Any = pub.matching_status
        if not now.matching and not matched.wait(10):
            raise RuntimeError("the mapper never subscribed")
        del listener
        angles = beam_angles(682)
        frames = [room(angles, seed) for seed in range(50)]

        def payload(seq: int) -> bytes:
            return encode_scan(
                Scan(
                    seq=seq,
                    stamp_ns=time.time_ns(),
                    angle_min=float(angles[0]),
                    angle_max=float(angles[-1]),
                    angle_increment=2 * math.pi / 1024,
                    range_min=RANGE_MIN,
                    range_max=RANGE_MAX,
                    ranges=frames[seq % len(frames)],
                    angles=angles,
                )
            )

        # warm up (the first scan traces the table)
        for seq in range(20):
            pub.put(payload(seq))
            time.sleep(0.01)
        time.sleep(0.5)
        # 1. throughput: offer scans faster than they can be mapped; count the grids
        base = 1000
        n = int(rate_offered * seconds)
        pre = [payload(base + i) for i in range(n)]
        t0 = time.perf_counter()
        for i, p in enumerate(pre):
            while time.perf_counter() < t0 + i / rate_offered:
                pass
            pub.put(p)
        sent_s = time.perf_counter() - t0
        time.sleep(0.5)
        with lock:
            got = sorted(t for s, t in arrivals.items() if base <= s < base + n)
        mapped_rate = (len(got) - 1) / ((got[-1] - got[0]) / 1e9) if len(got) > 1 else 0.0
        # 2. latency at 20 Hz
        base2 = 100_000
        sent: dict[int, int] = {}
        period = 1 / 20
        t1 = time.perf_counter()
        for i in range(latency_scans):
            while time.perf_counter() < t1 + i * period:
                time.sleep(0.0005)
            p = payload(base2 + i)
            sent[base2 + i] = time.perf_counter_ns()
            pub.put(p)
        time.sleep(0.5)
        with lock:
            lat = [
                (arrivals[s] - t) / 1e6
                for s, t in sent.items()
                if s in arrivals and arrivals[s] > t
            ]
        last = statuses[-1] if statuses else {}
        return {
            "offered": n / sent_s,
            "mapped": mapped_rate,
            "mapped_count": float(len(got)),
            "sent": float(n),
            "lat_p50": float(np.percentile(lat, 50)) if lat else math.nan,
            "lat_p99": float(np.percentile(lat, 99)) if lat else math.nan,
            "lat_n": float(len(lat)),
            "lat_lost": float(latency_scans - len(lat)),
            "build_p50": float(last.get("build_ms_p50") or math.nan),  # type: ignore[arg-type]
            "build_p99": float(last.get("build_ms_p99") or math.nan),  # type: ignore[arg-type]
            "map_p50": float(last.get("map_ms_p50") or math.nan),  # type: ignore[arg-type]
        }
    finally:
        child.stop()
        sub.undeclare()
        status_sub.undeclare()
        session.close()
        router.close()


# --- report ---------------------------------------------------------------------------------


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--write", action="store_true", help="rewrite docs/benchmarks.md")
    ap.add_argument("--quick", action="store_true", help="few runs, for a smoke test")
    ap.add_argument("--no-service", action="store_true", help="skip the Zenoh measurements")
    args = ap.parse_args()
    rounds, per_round, min_s = (3, 20, 0.05) if args.quick else (25, 200, 1.0)
    lines = [f"Machine: {machine()}.", ""]

    angles = beam_angles(682)
    lines += [
        "**Kernel**: one 682-beam URG-04LX scan into 300 × 300 cells at 0.04 m (`build_grid`,"
        " traversal tables cached), against the original article's fixed-step walk in plain"
        " Python (`tests/support/baseline_walk.py`), interleaved in the same run"
        f" ({rounds} baseline runs, {rounds * per_round} kernel runs; medians). *Missed*: cells"
        " the exact kernel marks that the walk leaves unknown.",
        "",
        "| scene | kernel median µs | kernel p90 µs | baseline median ms | speedup |"
        " first scan (traces the table) ms | cells known | missed by the walk |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, make in SCENES.items():
        r = kernel_vs_baseline(make(angles, 0), angles, rounds, per_round)
        lines.append(
            f"| {name} | {r['kernel_us']:.0f} | {r['kernel_p90_us']:.0f} |"
            f" {r['baseline_us'] / 1e3:.1f} | {r['speedup']:.0f}× | {r['cold_ms']:.0f} |"
            f" {r['known']} | {r['missed']} |"
        )
        print(lines[-1], file=sys.stderr)

    idle_p50, idle_p99 = kernel_after_idle(room(angles, 0), angles, 20 if args.quick else 200, 0.05)
    lines += [
        "",
        f"The same room scan built every 50 ms, as at 20 Hz (CPU caches cold after the sleep):"
        f" p50 {idle_p50:.0f} µs, p99 {idle_p99:.0f} µs. On this shared VM, medians also drift"
        " by ±30 % between runs (other sessions' load); the baseline is timed interleaved with"
        " the kernel so the speedup is less affected.",
    ]
    print(lines[-1], file=sys.stderr)

    grids = [(300, 0.04), (300, 0.02), (300, 0.01), (1000, 0.04), (1000, 0.02), (1000, 0.01)]
    counts = (682, 1081, 2160)
    lines += [
        "",
        "**Scaling** (room scene, range_max 5.6 m; median µs per scan, cached; in brackets the"
        " first scan's ms, which traces the table, and the table's size):",
        "",
        "| grid | extent | " + " | ".join(f"{n} beams" for n in counts) + " |",
        "|---|---|" + "---:|" * len(counts),
    ]
    configs = {(w, res, n): Config(n, w, res) for w, res in grids for n in counts}
    for _ in range(3):  # round-robin passes, so slow spells of the machine hit every point
        for c in configs.values():
            c.run(min_s / 3)
    for width, res in grids:
        cells = []
        for n in counts:
            c = configs[(width, res, n)]
            cells.append(f"{c.us:.0f} ({c.cold_ms:.0f} ms, {c.table_mb:.1f} MB)")
        lines.append(f"| {width}² at {res} m | {width * res:g} m | " + " | ".join(cells) + " |")
        print(lines[-1], file=sys.stderr)
    del configs

    if not args.no_service:
        rate, seconds, lat_n = (1500.0, 1.0, 40) if args.quick else (2000.0, 4.0, 300)
        s = service(rate, seconds, lat_n)
        lines += [
            "",
            "**Service** (`python -m mapper_service` as a Zenoh client of a router on loopback;"
            " 682-beam room scans):",
            "",
            "| figure | value |",
            "|---|---:|",
            f"| scans offered (paced, {seconds:g} s) | {s['offered']:.0f} /s |",
            f"| grids published while flooded (the newest scan each time; the rest dropped)"
            f" | {s['mapped']:.0f} /s |",
            f"| scan → grid latency at 20 Hz, p50 ({s['lat_n']:.0f} scans) |"
            f" {s['lat_p50']:.2f} ms |",
            f"| scan → grid latency at 20 Hz, p99 | {s['lat_p99']:.2f} ms |",
            f"| kernel build time in the service, p50 / p99 (status) |"
            f" {s['build_p50']:.2f} / {s['build_p99']:.2f} ms |",
        ]
        print("\n".join(lines[-7:]), file=sys.stderr)

    report("Mapper", lines, write=args.write)


if __name__ == "__main__":
    main()
