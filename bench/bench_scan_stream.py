"""A scan stream on a busy machine: scans of the UG01's size, published as the scanner publishes
them (express, the drop policy, the services' Zenoh set-up), through a router to a subscriber
that decodes each one, while busy loops hold the CPUs. Counted: the scans that never arrived,
the longest run of them, and how long a put held the publishing thread (the scanner's driver
loop). The baseline, in turns on the same machine: the same stream under the block policy,
which never drops and may instead hold the put.

    python bench/bench_scan_stream.py [--seconds 20] [--rounds 3] [--hogs 4] [--write]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import zenoh

from bench.common import Hogs, machine, report
from common.messages import Scan, decode_scan, encode_scan
from common.router import LoopbackRouter
from tests.support.rig import ANGLES, make_scan
from tests.support.sync import wait_matching

TITLE = "A scan stream on a busy machine"
RATES = (10.0, 200.0)  # the UG01's rate; the emulator's soak rate (tests/system/test_soak.py)
POLICIES = {"drop": zenoh.CongestionControl.DROP, "block": zenoh.CongestionControl.BLOCK}


def _scan(seq: int) -> bytes:
    """A UG01 scan as the scanner publishes it, its raw counts too."""
    scan = make_scan(seq, stamp_ns=time.time_ns(), raw=np.full(ANGLES.size, 3000, np.uint16))
    return encode_scan(scan)


@dataclass
class Stream:
    sent: int = 0
    got: set[int] = field(default_factory=set)
    put_us: list[float] = field(default_factory=list)

    @property
    def lost(self) -> int:
        return self.sent - len(self.got)

    @property
    def longest_gap(self) -> int:
        run = best = 0
        for seq in range(self.sent):
            run = 0 if seq in self.got else run + 1
            best = max(best, run)
        return best


def stream(rate_hz: float, seconds: float, policy: zenoh.CongestionControl) -> Stream:
    """``rate_hz`` scans for ``seconds`` from one client of a router to another."""
    out = Stream()
    lock = threading.Lock()
    done = threading.Event()
    count = round(rate_hz * seconds)

    def on(sample: zenoh.Sample) -> None:
        seq = decode_scan(sample.payload.to_bytes()).seq
        with lock:
            out.got.add(seq)
            if len(out.got) == count:
                done.set()

    with LoopbackRouter(gossip=False) as router:  # the router carries the data, as across boards
        pub_s, sub_s = router.client(), router.client()
        try:
            sub = sub_s.declare_subscriber("bench/scan", on)
            pub = pub_s.declare_publisher(
                "bench/scan",
                encoding=zenoh.Encoding(Scan.ENCODING),
                express=True,
                congestion_control=policy,
            )
            wait_matching(pub)
            payloads = [_scan(i) for i in range(count)]
            start = time.monotonic()
            for seq, payload in enumerate(payloads):
                delay = start + seq / rate_hz - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                t0 = time.perf_counter_ns()
                pub.put(payload)
                out.put_us.append((time.perf_counter_ns() - t0) / 1000.0)
                out.sent += 1
            done.wait(5.0)  # what is on its way arrives; what was dropped never will
            pub.undeclare()
            sub.undeclare()
        finally:
            sub_s.close()
            pub_s.close()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=20.0, help="each stream's length")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--hogs", type=int, default=4, help="busy processes holding the CPUs")
    ap.add_argument("--write", action="store_true")
    args = ap.parse_args()
    runs: dict[tuple[float, str], list[Stream]] = {(r, p): [] for r in RATES for p in POLICIES}
    with Hogs(args.hogs):
        for _ in range(args.rounds):
            for (rate, name), out in runs.items():
                out.append(stream(rate, args.seconds, POLICIES[name]))
    lines = [
        f"Measured on {machine()}, with {args.hogs} busy processes; {ANGLES.size}-beam scans "
        f"({len(_scan(0)):,} bytes), {args.seconds:g} s a stream, from one client of a router "
        f"to another; medians of {args.rounds} runs taken in turns "
        f"(`python bench/bench_scan_stream.py`).",
        "",
        "| rate | policy | scans lost | longest run lost | put median µs | put p99 µs "
        "| put max µs |",
        "|---:|---|---:|---:|---:|---:|---:|",
    ]
    for (rate, name), out in runs.items():
        puts = [sorted(s.put_us) for s in out]
        med = statistics.median
        lines.append(
            f"| {rate:g} Hz | {name}{' (the scanner)' if name == 'drop' else ''} "
            f"| {med(s.lost for s in out):g} of {out[0].sent} "
            f"| {med(s.longest_gap for s in out):g} "
            f"| {med(med(p) for p in puts):.0f} "
            f"| {med(p[int(0.99 * (len(p) - 1))] for p in puts):.0f} "
            f"| {med(p[-1] for p in puts):.0f} |"
        )
    dropped = sum(s.lost for (_, name), out in runs.items() if name == "drop" for s in out)
    lines += [
        "",
        (
            "No scan was lost under the drop policy in any run: a scan is a few kB, far "
            "below the data queue (16 batches of 64 kB), so a starved sending thread delays "
            "scans rather than dropping them, and the block policy would buy nothing. The "
            "longest put is the publishing thread preempted by the busy loops, under either "
            "policy."
            if dropped == 0
            else f"{dropped} scans in all were lost under the drop policy: a starved sending "
            "thread left the data queue full for longer than Zenoh waits before dropping."
        ),
    ]
    report(TITLE, lines, write=args.write)
    return 0


if __name__ == "__main__":
    sys.exit(main())
