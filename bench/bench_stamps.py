"""Scan stamps on a busy machine: the driver on the emulator's pty stamps each scan's step 0
from the device's millisecond counter (scanner_service/clock.py); judged against the time the
emulated device's counter read that count. The baseline, from the same scans: the host clock at
the scan's arrival less the latency measured at start-up (what urg_node does), which carries
every delay of the reading thread.

    python bench/bench_stamps.py [--scans 200] [--hogs 4] [--write]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import Hogs, machine, report
from scanner_service.driver import UrgDriver
from scanner_service.emulator import DeviceConfig, Emulator, ScipDevice

TITLE = "Scan stamps on a busy machine"
WHY = (
    "A scan's arrival is late by whatever held the reading thread up, never early; the clock "
    "keeps the lower envelope of arrival − device time (the prompt arrivals), so those delays "
    "stay out of the stamps."
)
WARMUP = 50  # the clock's latency measurement (LATENCY_SAMPLES arrivals)


def errors_ms(scans: int) -> tuple[list[float], list[float]]:
    """(our stamps' errors, the arrival baseline's) in ms, over ``scans`` scans at 10 Hz."""
    ours: list[float] = []
    arrival: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        emu = Emulator(DeviceConfig(period=0.1, noise=False), link=Path(tmp) / "hokuyo")
        with emu, UrgDriver(emu.path) as driver:
            to_unix = time.time_ns() - time.monotonic_ns()  # the two host clocks, read together
            for k in range(WARMUP + scans):
                s = driver.read_scan()
                device = emu.device
                assert isinstance(device, ScipDevice)
                # the scan began within the millisecond its counter reads: judged at its middle
                truth = to_unix + round((device.counter_time(s.device_ms) + 0.0005) * 1e9)
                if k >= WARMUP:
                    ours.append((s.stamp_ns - truth) / 1e6)
                    latency = round(driver.clock.latency_s * 1e9)
                    arrival.append((s.arrival_ns - latency - truth) / 1e6)
    return ours, arrival


def _row(name: str, e: list[float]) -> str:
    a = sorted(abs(x) for x in e)
    return (
        f"| {name} | {statistics.median(e):+.2f} | {statistics.median(a):.2f} "
        f"| {a[int(0.99 * (len(a) - 1))]:.2f} | {a[-1]:.2f} |"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scans", type=int, default=200, help="scans judged per set-up (10 Hz)")
    ap.add_argument("--hogs", type=int, default=4, help="busy processes on the busy machine")
    ap.add_argument("--write", action="store_true")
    args = ap.parse_args()
    idle = errors_ms(args.scans)
    with Hogs(args.hogs):
        busy = errors_ms(args.scans)
    lines = [
        f"Measured on {machine()}; the driver on the emulator's pty at 10 Hz, {args.scans} scans "
        f"judged after the {WARMUP} of the latency measurement, idle and with {args.hogs} busy "
        "processes (`python bench/bench_stamps.py`). Error: the stamp less the time the "
        "emulated device's counter read the scan's count (± 0.5 ms: the counter's resolution).",
        "",
        "| stamp | median error ms | median \\|error\\| ms | p99 \\|error\\| ms | max ms |",
        "|---|---:|---:|---:|---:|",
        _row("ours, idle", idle[0]),
        _row("arrival − latency, idle", idle[1]),
        _row(f"ours, {args.hogs} busy processes", busy[0]),
        _row(f"arrival − latency, {args.hogs} busy processes", busy[1]),
    ]
    report(TITLE, [*lines, "", WHY], write=args.write)
    return 0


if __name__ == "__main__":
    sys.exit(main())
