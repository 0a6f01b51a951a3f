"""Endurance: many scans through scanner and mapper at a high rate, with optional checksum
corruption and unplug/replug, sampling each service's resident memory. Every scan the
emulator sent is accounted for at the end."""

from __future__ import annotations

import functools
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path

from common.status import MapperStatus, ScannerStatus
from scanner_service.emulator import Faults
from tests.support.pipeline import Counts, Pipeline, rss_mb


@dataclass
class SoakReport:
    scans_target: int
    seconds: float = 0.0
    clean_sent: int = 0
    corrupted_sent: int = 0
    published: int = 0  # by the scanner (its own count)
    received: int = 0  # clean scans that reached the benchmark's subscriber
    grids: int = 0
    unplugs: int = 0
    lost_at_unplug: int = 0
    lost_mid_session: list[tuple[int, int]] = field(default_factory=list)  # see Pipeline's
    lost_in_tails: int = 0  # clean scans in the pty when a cable was pulled
    spoilt_written: int = 0  # replies written spoilt (corrupted, or cut by an overflow)
    spoilt_in_tails: int = 0  # of them, in the pty when a cable was pulled
    overflows: int = 0
    scanner: ScannerStatus = field(default_factory=ScannerStatus)  # their last status
    mapper: MapperStatus = field(default_factory=MapperStatus)
    rss: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    errors_in_logs: list[str] = field(default_factory=list)

    def growth_mb(self, name: str, warmup: float = 0.2) -> float:
        """Median RSS of the last fifth minus median of the first fifth after warm-up."""
        samples = [mb for t, mb in self.rss[name] if t >= warmup * self.seconds]
        if len(samples) < 10:
            return float("nan")
        k = max(1, len(samples) // 5)
        return statistics.median(samples[-k:]) - statistics.median(samples[:k])

    def slope_mb_per_min(self, name: str, warmup: float = 0.2) -> float:
        pts = [(t, mb) for t, mb in self.rss[name] if t >= warmup * self.seconds]
        if len(pts) < 3:
            return float("nan")
        ts = [t for t, _ in pts]
        ms = [m for _, m in pts]
        mt, mm = statistics.fmean(ts), statistics.fmean(ms)
        var = sum((t - mt) ** 2 for t in ts)
        return 60 * sum((t - mt) * (m - mm) for t, m in pts) / var if var else 0.0


def _more_scans(c: Counts, *, than: int) -> bool:
    return c.scans > than


def run_soak(
    tmp: Path,
    scans: int,
    *,
    period: float = 0.005,
    corrupt_rate: float = 0.0,
    unplug_every: float | None = None,
    router: bool = True,
) -> SoakReport:
    faults = Faults(corrupt_rate=corrupt_rate, seed=7)
    report = SoakReport(scans_target=scans)
    with Pipeline(tmp, period=period, router=router, faults=faults, noise=True) as p:
        emu = p.emulator
        start = time.monotonic()
        base_sent = emu.stats.clean_scans_sent + emu.stats.corrupted_scans
        last_unplug = start
        names = ("scanner", "mapper")
        report.rss = {n: [] for n in names}
        next_sample = start
        while True:
            c = emu.stats
            if c.clean_scans_sent + c.corrupted_scans - base_sent >= scans:
                break
            now = time.monotonic()
            if now >= next_sample:
                for n in names:
                    report.rss[n].append((now - start, rss_mb(p.proc(n).pid)))
                next_sample = now + 0.5
            if unplug_every is not None and now - last_unplug >= unplug_every:
                p.replug()
                report.unplugs += 1
                p.wait(functools.partial(_more_scans, than=p.counts.scans), timeout=15)
                last_unplug = time.monotonic()
            sent = c.scans_sent
            emu.wait_for(lambda cc: bool(cc.scans_sent > sent), timeout=5)  # noqa: B023
        faults.corrupt_rate = 0.0
        report.seconds = time.monotonic() - start
        # stop the device, then wait for the scanner's count to settle: the same in two
        # status reports one after the other (on a loaded machine a report can come late, so
        # each step waits for a new one rather than for a second)
        emu.unplug()
        report.clean_sent, report.received, _ = p.account()
        losses = p.losses()
        report.lost_mid_session = losses.mid
        report.lost_in_tails = losses.tail
        report.spoilt_written = losses.spoilt_written
        report.spoilt_in_tails = losses.spoilt_in_tails
        report.corrupted_sent = emu.stats.corrupted_scans
        report.overflows = emu.stats.overflows
        counted = -1
        for _ in range(10):
            seen = p.counts.scanner_reports
            p.wait(lambda cc: cc.scanner_reports > seen, timeout=10)  # noqa: B023
            scans_now = p.counts.scanner.scans if p.counts.scanner else -1
            if scans_now == counted:
                break
            counted = scans_now
        report.scanner = p.counts.scanner or ScannerStatus()
        report.mapper = p.counts.mapper or MapperStatus()
        report.published = report.scanner.scans
        report.grids = p.counts.grids
        # the last plug session ends with the final unplug: it is one more unplug
        report.lost_at_unplug = report.clean_sent - report.published
        for proc in p.procs:
            report.errors_in_logs += [ln for ln in proc.lines if "Traceback" in ln]
    return report
