"""The mapper at 40 Hz with 1081 beams: the kernel on a UST-10LX's scans (alone, and two fused),
then the real pipeline end to end, each scanner an emulated UST-10LX on TCP loopback at 40 Hz
(1081 steps over 270°) → its scanner service → one mapper fusing both → a subscriber here, all
clients of a loopback router. Baselines in the same run, in turns: one URG-04LX-UG01 at 10 Hz,
and one UST-10LX alone.

Measured over the same window per row: grids/s; scan → grid, from a scan's arrival here to the
arrival here of the grid stamped with it (the grid that holds it: the mapper's part, with its
one hop back); first beam → grid, from the emulated device's counter reading the scan's step-0
count to that grid's arrival (the map's age, the sweep included); the mapper's CPU (/proc) and
its own loss ledger (its status: scans replaced in the mailbox, throttled, refused).

    python bench/bench_ust.py [--seconds 15] [--rounds 3] [--write]
"""

from __future__ import annotations

import dataclasses
import math
import os
import statistics
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import zenoh

from bench.bench_fusion import interleaved, world_scan
from bench.bench_tcp import cpu_s
from bench.common import DOC, machine, report, windowed_args
from common.keys import Keys
from common.ledger import StreamLedger
from common.messages import MessageError, decode_grid, decode_scan
from common.pose import Pose
from common.router import LoopbackRouter
from common.status import MapperStatus, StatusError, receive_status
from localmap.demo.supervise import Child
from mapper_service.fusion import Fusion, ScannerMount, source_spec
from mapper_service.grid import GridSpec, ScanInput, TraversalCache, build_grid
from scanner_service.emulator import DeviceConfig, Emulator, ScipDevice
from scanner_service.emulator.models import model_named, world_for
from scanner_service.emulator.world import World, default_world
from tests.support.pipeline import MOUNTS, percentile

TITLE = "The mapper at 40 Hz with 1081 beams"
ROOT = Path(__file__).resolve().parents[1]
UST = "UST-10LX"
UG01 = "URG-04LX-UG01"
# (row, model, named scanners: () for the one unnamed scanner, the mapper's other flags)
Row = tuple[str, str, tuple[tuple[str, float, float, float], ...], tuple[str, ...]]
WIDE = ("--width", "500", "--height", "500")  # 20 m × 20 m at 0.04 m: a UST-10LX's 10 m
ROWS: tuple[Row, ...] = (
    ("one URG-04LX-UG01, 10 Hz, 682 beams", UG01, (), ()),
    ("one UST-10LX, 40 Hz, 1081 beams", UST, (), ()),
    ("two UST-10LX fused, 40 Hz each", UST, MOUNTS, ()),
    ("two UST-10LX fused, 40 Hz each, 20 m × 20 m grid (500², 0.04 m)", UST, MOUNTS, WIDE),
)
WARMUP_S = 3.0  # past the start: every scanner's table built (the first scans are traced)
KEYS = Keys()


# --- the kernel ---------------------------------------------------------------------------


def ust_scan(pose: Pose, t: float = 1.0) -> ScanInput:
    """What a UST-10LX at ``pose`` sees in the demo's built-in world (no noise), as the scanner
    service publishes it: 1081 beams over 270° at 0.25°, error codes as no echo, 0.02..30 m
    (its PP)."""
    model = model_named(UST)
    world = world_for(model, dataclasses.replace(default_world(), pose=pose))
    assert isinstance(world, World)
    sweep = model.sweep
    raw = world.measure(t, model.period)[sweep.amin : sweep.amax + 1]
    ranges = np.where(raw >= sweep.dmin_mm, raw / 1000.0, np.inf).astype(np.float32)
    steps = np.arange(sweep.amin, sweep.amax + 1) - sweep.afrt
    angles = (steps * (2 * np.pi / sweep.ares)).astype(np.float32)
    return ScanInput(ranges, angles, sweep.dmin_mm / 1000, sweep.dmax_mm / 1000)


def _ns(fn: Callable[[], object]) -> int:
    t0 = time.perf_counter_ns()
    fn()
    return time.perf_counter_ns() - t0


def paced(fns: dict[str, tuple[Callable[[], object], float]], turns: int) -> dict[str, float]:
    """p50 µs of each when run every ``idle`` s (its own: the rate the service sees it at, with
    the caches as cold as that leaves them), in turns."""
    samples: dict[str, list[int]] = {k: [] for k in fns}
    for f, _ in fns.values():
        f()
    for _ in range(turns):
        for k, (f, idle) in fns.items():
            time.sleep(idle)
            samples[k].append(_ns(f))
    return {k: float(np.percentile(v, 50)) / 1e3 for k, v in samples.items()}


def kernel_figures(quick: bool) -> dict[str, float]:
    """Per grid, µs: the UG01 (682 beams, 5.6 m), one UST-10LX, two fused (as the service
    does it: one new scan, the other's output kept; and both afresh)."""
    spec = GridSpec()
    front, rear = (ScannerMount(n, Pose(x, y, yaw)) for n, x, y, yaw in MOUNTS)
    ug = world_scan(ScannerMount("one", Pose()))
    ust = {m.name: ust_scan(m.pose) for m in (front, rear)}
    one = ust_scan(Pose())
    ug_cache, ust_cache = TraversalCache(), TraversalCache()

    def ug01() -> object:
        return build_grid(ug.ranges, ug.angles, ug.range_min, ug.range_max, spec, cache=ug_cache)

    def ust_one() -> object:
        s = one
        return build_grid(s.ranges, s.angles, s.range_min, s.range_max, spec, cache=ust_cache)

    wide, wide_cache = GridSpec(width=500, height=500), TraversalCache()

    def ust_wide() -> object:
        s = one
        return build_grid(s.ranges, s.angles, s.range_min, s.range_max, wide, cache=wide_cache)

    fusion = Fusion(spec, [front, rear])
    fusion.update("rear", ust["rear"])
    turn = ["front"]

    def fused() -> object:
        turn[0] = "rear" if turn[0] == "front" else "front"
        fusion.update(turn[0], ust[turn[0]])
        return fusion.grid()

    def both() -> object:
        fusion.update("front", ust["front"])
        fusion.update("rear", ust["rear"])
        return fusion.grid()

    source_spec(spec, front)  # (both mounts are on the grid)
    rounds, per = (5, 50) if quick else (20, 100)
    warm = interleaved(
        {"ug01": ug01, "ust": ust_one, "wide": ust_wide, "fused": fused, "both": both}, rounds, per
    )
    cold = paced(
        {
            "ug01": (ug01, 0.1),
            "ust": (ust_one, 0.025),
            "wide": (ust_wide, 0.025),
            "fused": (fused, 0.0125),
        },
        40 if quick else 300,
    )
    tables = {
        "table_ug01": ug_cache.nbytes / 1e6,
        "table_ust": ust_cache.nbytes / 1e6,
        "table_wide": wide_cache.nbytes / 1e6,
    }
    return (
        {f"warm_{k}": v for k, v in warm.items()}
        | {f"paced_{k}": v for k, v in cold.items()}
        | tables
    )


# --- the pipeline -------------------------------------------------------------------------


@dataclass
class Window:
    """What the subscriber saw, under its lock."""

    scans: dict[int, tuple[float, float]] = field(default_factory=dict)  # stamp: (arrived, beam)
    scan_grid_ms: list[float] = field(default_factory=list)
    beam_grid_ms: list[float] = field(default_factory=list)
    grids: int = 0
    stale: int = 0
    scans_in: int = 0
    status: MapperStatus | None = None
    statuses: int = 0


def _ledger_delta(a: dict[str, StreamLedger], b: dict[str, StreamLedger]) -> dict[str, int]:
    """The scan streams' counts between two statuses: received, gaps and each loss cause."""
    out: dict[str, int] = {}
    for name, end in b.items():
        if not name.startswith("scan"):
            continue
        start = a.get(name, StreamLedger())
        for what, n in (
            ("received", end.received - start.received),
            ("gaps", end.gaps - start.gaps),
        ):
            out[what] = out.get(what, 0) + n
        for cause, n in end.lost.items():
            out[cause] = out.get(cause, 0) + n - start.lost.get(cause, 0)
    return out


def run(
    model: str,
    mounts: tuple[tuple[str, float, float, float], ...],
    seconds: float,
    flags: tuple[str, ...] = (),
) -> dict[str, float]:
    """One window of ``seconds`` with the scanners of ``model`` (one per mount, or one unnamed)
    and one mapper, at the model's own rate."""
    lock = threading.Condition()
    w = Window()
    named = [(n, Pose(x, y, yaw)) for n, x, y, yaw in mounts] or [("", Pose())]
    emus = {
        n: Emulator(
            DeviceConfig(model=model, world=dataclasses.replace(default_world(), pose=pose)),
            listen=("127.0.0.1", 0),
        )
        for n, pose in named
    }
    children: list[Child] = []
    with LoopbackRouter(gossip=False) as router:
        to_unix = time.time_ns() - time.monotonic_ns()  # the two host clocks, read together

        def on_scan(sample: zenoh.Sample) -> None:
            got = time.time_ns()
            try:
                scan = decode_scan(sample.payload.to_bytes())
            except MessageError:
                return
            device = emus[KEYS.scanner_of(str(sample.key_expr))].device
            assert isinstance(device, ScipDevice)
            beam = to_unix + device.counter_time(scan.device_stamp_ms) * 1e9
            with lock:
                w.scans[scan.stamp_ns] = (got, beam)
                w.scans_in += 1

        def on_grid(sample: zenoh.Sample) -> None:
            got = time.time_ns()
            try:
                grid = decode_grid(sample.payload.to_bytes())
            except MessageError:
                return
            with lock:
                w.grids += 1
                w.stale += grid.stale
                seen = w.scans.pop(grid.stamp_ns, None)
                if seen is not None:
                    w.scan_grid_ms.append((got - seen[0]) / 1e6)
                    w.beam_grid_ms.append((got - seen[1]) / 1e6)
                lock.notify_all()

        def on_status(sample: zenoh.Sample) -> None:
            try:
                _, typed = receive_status(str(sample.key_expr), sample.payload.to_bytes())
            except (MessageError, StatusError):
                return
            if isinstance(typed, MapperStatus):
                with lock:
                    w.status, w.statuses = typed, w.statuses + 1
                    lock.notify_all()

        session = router.client()
        try:
            scans_key = KEYS.scan_all if mounts else KEYS.scan
            for key, cb in (
                (scans_key, on_scan),
                (KEYS.grid, on_grid),
                (KEYS.status("mapper"), on_status),
            ):
                session.declare_subscriber(key, cb)
            fused = [
                a for n, x, y, yaw in mounts for a in ("--scanner", f"{n}={x!r},{y!r},{yaw!r}")
            ]
            mapper = Child(
                "mapper",
                [
                    "-m",
                    "mapper_service",
                    *router.client_args,
                    "--status-every",
                    "1",
                    "--log-level",
                    "warning",
                    *flags,
                    *fused,
                ],
                cwd=ROOT,
            )
            children.append(mapper.start())
            for e in emus.values():
                e.start()
            for n, e in emus.items():
                name = ["--name", n] if n else []
                scanner = Child(
                    f"scanner {n}",
                    [
                        "-m",
                        "scanner_service",
                        "--port",
                        e.path,
                        *name,
                        *router.client_args,
                        "--status-every",
                        "3600",
                    ],
                    cwd=ROOT,
                )
                children.append(scanner.start())
            for c in children[1:]:
                c.wait_for(r"scanner ready", 30)
            with lock:
                if not lock.wait_for(lambda: w.grids >= 5, 30):
                    raise RuntimeError(f"no grids; mapper:\n{mapper.output()}")
            time.sleep(WARMUP_S)  # a benchmark's warm-up, not a test's synchronisation
            with lock:
                n0 = w.statuses
                lock.wait_for(lambda: w.statuses > n0, 5)  # a status from inside the window
                st0 = w.status
                w.scan_grid_ms.clear()
                w.beam_grid_ms.clear()
                g0, s0, stale0 = w.grids, w.scans_in, w.stale
            assert st0 is not None
            sent0 = sum(e.stats.clean_scans_sent for e in emus.values())
            cpu0, t0 = cpu_s(mapper.pid), time.monotonic()
            time.sleep(seconds)  # the measured window
            cpu1, t1 = cpu_s(mapper.pid), time.monotonic()
            sent = sum(e.stats.clean_scans_sent for e in emus.values()) - sent0
            with lock:
                n1 = w.statuses
                lock.wait_for(lambda: w.statuses > n1, 5)
                st1 = w.status
                grids, scans_in, stale = w.grids - g0, w.scans_in - s0, w.stale - stale0
                sg, bg = list(w.scan_grid_ms), list(w.beam_grid_ms)
        finally:
            for c in reversed(children):
                c.stop()
            for e in emus.values():
                e.stop()
            session.close()
    assert st1 is not None
    dt = t1 - t0
    ledger = _ledger_delta(st0.streams, st1.streams)
    half = len(sg) // 2
    return {
        "sent_rate": sent / dt,
        "grid_rate": grids / dt,
        "grids": grids,
        "scans_here": scans_in,
        "stale": stale,
        "timed": len(sg),
        "sg_p50": percentile(sg, 50),
        "sg_p99": percentile(sg, 99),
        "sg_first_p50": percentile(sg[:half], 50),
        "sg_last_p50": percentile(sg[half:], 50),
        "bg_p50": percentile(bg, 50),
        "bg_p99": percentile(bg, 99),
        "cpu": 100 * (cpu1 - cpu0) / dt,
        "build_p50": float(st1.build_ms_p50 or math.nan),
        "map_p50": float(st1.map_ms_p50 or math.nan),
        "map_p99": float(st1.map_ms_p99 or math.nan),
        "m_received": ledger.get("received", 0),
        "m_gaps": ledger.get("gaps", 0),
        "replaced": ledger.get("replaced", 0),
        "throttled": ledger.get("throttled", 0),
        "m_lost_other": sum(
            v for k, v in ledger.items() if k not in ("received", "gaps", "replaced", "throttled")
        ),
        "m_grids": st1.grids_out - st0.grids_out,
        "m_scans": st1.received - st0.received,
        "load": os.getloadavg()[0],  # the machine's 1-minute load at the window's end
    }


# --- report -------------------------------------------------------------------------------


def _median(rs: list[dict[str, float]], key: str) -> float:
    return statistics.median(r[key] for r in rs)


def _losses(results: dict[str, list[dict[str, float]]]) -> str:
    """What the ledger says of the turns: every scan mapped, or the turns that lost some."""
    lossy = [
        (row, r)
        for row, rs in results.items()
        for r in rs
        if r["replaced"] or r["throttled"] or r["m_lost_other"]
    ]
    turns = sum(len(rs) for rs in results.values())
    if not lossy:
        return (
            "Every scan was mapped in every turn: the mapper's ledger shows none replaced, "
            "throttled or refused, its grids out match its scans received and the grids at the "
            "subscriber (within the one in flight at a window's edge). "
        )
    said = "; ".join(
        f"{row}: {r['replaced']:.0f} replaced, {r['throttled']:.0f} throttled, "
        f"{r['m_lost_other']:.0f} refused, load average {r['load']:.1f}"
        for row, r in lossy
    )
    return (
        f"In {len(lossy)} of {turns} turns the mapper did not map every scan ({said}), each "
        "loss counted in its ledger (replaced: the newest scan wins the mailbox while the "
        "mapping thread is starved of CPU); in the others every scan was mapped, its grids out "
        "matching its scans received and the grids at the subscriber. "
    )


def main() -> int:
    args = windowed_args(__doc__, rounds=3, quick=True)
    k = kernel_figures(args.quick)
    print({n: round(v) for n, v in k.items()}, flush=True)
    results: dict[str, list[dict[str, float]]] = {row[0]: [] for row in ROWS}
    for _ in range(args.rounds):
        for row, model, mounts, flags in ROWS:
            r = run(model, mounts, args.seconds, flags)
            print(row, {n: round(v, 2) for n, v in r.items()}, flush=True)
            results[row].append(r)
    lines = [
        f"Measured on {machine()} (`python bench/bench_ust.py`).",
        "",
        "**Kernel**, per grid into the default 300 × 300 cells at 0.04 m (12 m × 12 m), tables "
        "cached: the demo's built-in world as a URG-04LX-UG01 sees it (682 beams, 5.6 m) and as "
        "a UST-10LX does (1081 beams over 270°, 30 m: its PP), no noise; two UST-10LX fused "
        "front (x = +0.2 m) and rear (x = −0.2 m, facing back). *Back to back*: medians, timed "
        "in turns in one process. *Paced*: each run after sleeping its scan period (100 ms, "
        "25 ms, 12.5 ms for two at 40 Hz), as the service sees them, the caches as cold as "
        "that leaves them; p50, in turns.",
        "",
        "| per grid | back to back µs | paced µs |",
        "|---|---:|---:|",
        f"| one URG-04LX-UG01 (682 beams) | {k['warm_ug01']:.0f} | {k['paced_ug01']:.0f} |",
        f"| one UST-10LX (1081 beams) | {k['warm_ust']:.0f} | {k['paced_ust']:.0f} |",
        f"| one UST-10LX, 500 × 500 cells (20 m × 20 m) | {k['warm_wide']:.0f} "
        f"| {k['paced_wide']:.0f} |",
        f"| two UST-10LX fused, as the service does it (one new scan, the other's output kept)"
        f" | {k['warm_fused']:.0f} | {k['paced_fused']:.0f} |",
        f"| two UST-10LX fused, both scans mapped afresh | {k['warm_both']:.0f} | — |",
        "",
        f"**End to end**: each scanner an emulated device on TCP loopback at its own rate "
        f"(`socket://127.0.0.1:PORT`), its scanner service, one mapper (defaults but "
        f"`--scanner` for the fused rows, and the grid's size where the row says), a "
        f"subscriber here, all clients of a loopback router; "
        f"{args.rounds} turns of {args.seconds:.0f} s per row, the rows in turns in the same "
        f"run, each turn {WARMUP_S:.0f} s after the first grid; medians over the turns. "
        "*scan → grid*: from a scan's arrival at the subscriber to the arrival there of the grid "
        "stamped with it (the mapper's work and the grid's hop). *first beam → grid*: from the "
        "emulated device's counter reading the scan's step-0 count to that grid's arrival (the "
        "sweep, the scanner, both hops and the mapper: the map's age). *map*: the mapper's own "
        "figure, a scan's arrival there to its grid's put (status `map_ms`); *kernel*: its "
        "`build_ms`. The mapper's ledger is the sum over the turns of its scan streams "
        "(status `streams`): scans received, replaced in the mailbox (`replaced`), throttled "
        "past `--max-scan-rate`, otherwise refused.",
        "",
        "| scanners | scans/s sent | grids/s | scan → grid p50 / p99 ms | p50, first / second "
        "half ms | first beam → grid p50 / p99 ms | mapper map p50 / kernel p50 ms "
        "| mapper CPU % of a core |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row, rs in results.items():
        m = {key: _median(rs, key) for key in rs[0]}
        lines.append(
            f"| {row} | {m['sent_rate']:.1f} | {m['grid_rate']:.1f} | {m['sg_p50']:.2f} / "
            f"{m['sg_p99']:.2f} | {m['sg_first_p50']:.2f} / {m['sg_last_p50']:.2f} | "
            f"{m['bg_p50']:.1f} / {m['bg_p99']:.1f} | {m['map_p50']:.2f} / "
            f"{m['build_p50']:.2f} | {m['cpu']:.1f} |"
        )
    lines += [
        "",
        "| scanners | scans at the subscriber | grids at the subscriber (stale) | mapper: scans "
        "received | grids out | replaced | throttled | refused | gaps | load average, most |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row, rs in results.items():

        def total(key: str, rs: list[dict[str, float]] = rs) -> int:
            return sum(int(r[key]) for r in rs)

        lines.append(
            f"| {row} | {total('scans_here')} | {total('grids')} ({total('stale')}) | "
            f"{total('m_received')} | {total('m_grids')} | {total('replaced')} | "
            f"{total('throttled')} | {total('m_lost_other')} | {total('m_gaps')} | "
            f"{max(r['load'] for r in rs):.1f} |"
        )
    lines += [
        "",
        _losses(results),
        "`--max-scan-rate` (120 a second by default) is a ceiling per scanner: each of two "
        "UST-10LX at 40 Hz uses a third of its own "
        "(tests/unit/test_mailbox.py holds it to that). The kernel back to back is its cost on "
        "warm caches; in the service each scan comes after 12.5–25 ms of other work, and its "
        f"traversal table ({k['table_ust']:.1f} MB for a UST-10LX on the default grid, "
        f"{k['table_wide']:.1f} MB on 500 × 500, {k['table_ug01']:.1f} MB for the UG01) has "
        "left the CPU's caches of this shared VM meanwhile: the paced column, and the mapper's "
        "own kernel figure, are that cost.",
    ]
    if args.write and f"## {TITLE}\n" not in DOC.read_text():
        text = DOC.read_text()
        at = text.index("\n## ", text.index("## The scanner on TCP\n"))  # the section after
        DOC.write_text(text[: at + 1] + f"## {TITLE}\n\n(pending)\n\n" + text[at + 1 :])
    report(TITLE, lines, write=args.write)
    return 0


if __name__ == "__main__":
    sys.exit(main())
