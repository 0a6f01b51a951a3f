"""The scanner on TCP: an emulated UST-10LX (1081 steps, 40 Hz) on ``socket://`` loopback, the
scanner service as a subprocess publishing through a loopback router to a subscriber here.
Measured over the same window: the scanner process's CPU (user + system, from /proc) and each
scan's latency at the subscriber, from the instant the emulated device's counter read the
scan's step-0 count (its first beam; the device sends a scan once its sweep is over, 25 ms
later) to the callback. Two readers in turns in the same run: the one the driver has
(scanner_service/port.py: one read takes what is there) and the one before it
(bench/legacy_reader.py: pyserial's ``read(max(1, in_waiting))``, one byte a call on a socket).

    python bench/bench_tcp.py [--seconds 15] [--rounds 2] [--write]
"""

from __future__ import annotations

import os
import statistics
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import zenoh

from bench.common import machine, report, windowed_args
from common.keys import Keys
from common.messages import decode_scan
from common.router import LoopbackRouter
from localmap.demo.supervise import Child
from scanner_service.emulator import DeviceConfig, Emulator, ScipDevice

TITLE = "The scanner on TCP"
ROOT = Path(__file__).resolve().parents[1]
NOW = ["-m", "scanner_service"]
BEFORE = ["-m", "bench.legacy_reader"]
# (row, model, scanner command): the UST-10LX with each reader, and the UG01 beside them
RUNS = (
    ("UST-10LX, whole chunks (port.py)", "UST-10LX", NOW),
    ("UST-10LX, whole chunks, --intensity (ME)", "UST-10LX", [*NOW, "--intensity"]),
    ("UST-10LX, whole chunks, --echo strongest (NE)", "UST-10LX", [*NOW, "--echo", "strongest"]),
    ("UST-10LX, before: read(max(1, in_waiting))", "UST-10LX", BEFORE),
    ("URG-04LX-UG01 (682 steps, 10 Hz), whole chunks", "URG-04LX-UG01", NOW),
)
WHY = (
    "pyserial's socket handler answers `in_waiting` with 1 whenever anything is readable (it "
    "only polls), so the old `read(max(1, in_waiting))` made one `select` and one `recv` per "
    "byte: ~130,000 bytes a second at 40 Hz × 1081 steps, a whole core, and the scanner fell "
    "behind the stream (its latency grows for as long as it runs, and scans are lost). The "
    "port is now non-blocking: a `select` waits for the first byte and one `read` takes what "
    "is there (scanner_service/port.py). With `--intensity` the device sends ME, twice the "
    "characters a step (6.5 kB a scan instead of 3.3 kB), and each Scan v1 carries 4 bytes "
    "more a beam (its float32 intensity). With `--echo strongest` the device sends NE (each "
    "further echo after an `&`) and each Scan v1 also carries every echo and its intensity "
    "(`echo_ranges`, `echo_intensities`: 24 bytes more a beam)."
)
WARMUP_SCANS = 80  # two seconds at 40 Hz: the clock's start-up, the first reconnect-free run
TICKS = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def run(command: list[str], seconds: float, model: str) -> dict[str, float]:
    """One window of ``seconds`` with the scanner started by ``command``."""
    lat_ms: list[float] = []
    sizes: list[int] = []
    lock = threading.Lock()
    enough = threading.Event()
    emu = Emulator(DeviceConfig(model=model), listen=("127.0.0.1", 0))
    with emu, LoopbackRouter(gossip=False) as router:
        to_unix = time.time_ns() - time.monotonic_ns()  # the two host clocks, read together

        def on(sample: zenoh.Sample) -> None:
            got = time.time_ns()
            payload = sample.payload.to_bytes()
            scan = decode_scan(payload)
            device = emu.device
            assert isinstance(device, ScipDevice)
            first_beam = to_unix + round(device.counter_time(scan.device_stamp_ms) * 1e9)
            with lock:
                sizes.append(len(payload))
                lat_ms.append((got - first_beam) / 1e6)
                if len(lat_ms) >= WARMUP_SCANS:
                    enough.set()

        session = router.client()
        try:
            session.declare_subscriber(Keys().scan, on)
            scanner = Child("scanner", [*command, "--port", emu.path, *router.client_args])
            scanner.cwd = ROOT
            scanner.start()
            try:
                scanner.wait_for(r"scanner ready", 30)
                if not enough.wait(30):
                    raise RuntimeError(f"no scans arrived; output:\n{scanner.output()}")
                assert scanner.proc is not None
                pid = scanner.proc.pid
                sent0 = emu.stats.clean_scans_sent
                with lock:
                    lat_ms.clear()
                cpu0, t0 = cpu_s(pid), time.monotonic()
                time.sleep(seconds)  # a benchmark's window, not a test's synchronisation
                cpu1, t1 = cpu_s(pid), time.monotonic()
                sent = emu.stats.clean_scans_sent - sent0
            finally:
                scanner.stop()
        finally:
            session.close()
    with lock:
        got = sorted(lat_ms)
    return {
        "cpu": 100 * (cpu1 - cpu0) / (t1 - t0),
        "rate": sent / (t1 - t0),
        "received": len(got),
        "p50": statistics.median(got),
        "p99": got[int(0.99 * (len(got) - 1))],
        "sent": sent,
        "bytes": statistics.median(sizes),
    }


def main() -> int:
    args = windowed_args(__doc__, rounds=2)
    results: dict[str, list[dict[str, float]]] = {name: [] for name, _, _ in RUNS}
    for _ in range(args.rounds):
        for name, model, command in RUNS:
            r = run(command, args.seconds, model)
            print(name, {k: round(v, 2) for k, v in r.items()}, flush=True)
            results[name].append(r)
    lines = [
        f"Measured on {machine()}; an emulated UST-10LX (1081 steps, 40 Hz) on TCP loopback, "
        f"the scanner service a client of a loopback router, {args.rounds} turns of "
        f"{args.seconds:.0f} s per row, the rows in turns in the same run "
        f"(`python bench/bench_tcp.py`). CPU: the scanner process's user + system time over "
        "the window, in % of one core (the median turn). Latency: from the emulated device's "
        "counter reading the scan's step-0 count (its first beam) to the subscriber's callback; "
        "the device sends a scan when its sweep is over, so the period (25 ms at 40 Hz, 100 ms "
        "on the UG01) is the floor.",
        "",
        "| model, reader | scanner CPU % of a core | scans/s sent | scans received / sent | "
        "latency p50 ms | latency p99 ms | Scan v1 bytes |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name, rs in results.items():
        med = {k: statistics.median(r[k] for r in rs) for k in rs[0]}
        lines.append(
            f"| {name} | {med['cpu']:.1f} | {med['rate']:.1f} | "
            f"{sum(int(r['received']) for r in rs)} of {sum(int(r['sent']) for r in rs)} | "
            f"{med['p50']:.1f} | {med['p99']:.1f} | {med['bytes']:.0f} |"
        )
    report(TITLE, [*lines, "", WHY], write=args.write)
    return 0


if __name__ == "__main__":
    sys.exit(main())
