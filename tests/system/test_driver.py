"""The driver against the emulator on a real pty: clean streaming, every fault, leftover device
state, unplug/replug through a symlink. Synchronised on emulator counters, never on sleeps."""

from __future__ import annotations

import contextlib
import itertools
import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from common.messages import DeviceInfo
from scanner_service.driver import TimedScan, UrgDriver
from scanner_service.emulator import DeviceConfig, Emulator, Faults, ScipDevice
from scanner_service.errors import DeviceFault, ScannerAbsent, ScannerDisconnected
from scanner_service.geometry import Geometry
from scanner_service.scan import build_scan
from tests.support.leaks import Snapshot

PERIOD = 0.02  # fast scans where the device's 100 ms does not matter


class Pattern:
    """A range source whose every scan is known: step i reads 20 + ((i + k·7) mod 5000) mm,
    with error codes sprinkled at fixed steps, where k is the scan number."""

    def __init__(self) -> None:
        self.k = 0
        self.lock = threading.Lock()

    @staticmethod
    def values(k: int) -> np.ndarray:
        v = 20 + (np.arange(769) + 7 * k) % 5000
        v[100:105] = 0
        v[200] = 6
        v[300] = 7
        return v.astype(np.int64)

    def measure(
        self, t0: float, period: float, rng: np.random.Generator | None = None
    ) -> np.ndarray:
        with self.lock:
            k, self.k = self.k, self.k + 1
        return self.values(k)


@pytest.fixture
def emu(tmp_path: Path) -> Iterator[Emulator]:
    e = Emulator(DeviceConfig(period=PERIOD, noise=False), link=tmp_path / "hokuyo")
    e.start()
    try:
        yield e
    finally:
        e.stop()


def test_geometry_and_angles_come_from_pp(emu: Emulator) -> None:
    with UrgDriver(str(emu.link)) as d:
        g = d.geometry
        assert g is not None
        assert (g.amin, g.amax, g.afrt, g.ares, g.dmin, g.dmax, g.rpm) == (
            44,
            725,
            384,
            1024,
            20,
            5600,
            600,
        )
        assert d.info.protocol == "SCIP 2.0"
        ts = d.read_scan()
        assert ts.reply.values.size == 682
        scan = build_scan(
            ts.reply,
            geometry=g,
            seq=0,
            stamp_ns=ts.stamp_ns,
            device_ms=ts.device_ms,
            frame_id="laser",
            skip=0,
            device=DeviceInfo(),
        )
        assert scan.angles[0] == pytest.approx((44 - 384) * 2 * math.pi / 1024, abs=1e-6)
        assert scan.angles[-1] == pytest.approx((725 - 384) * 2 * math.pi / 1024, abs=1e-6)
        assert scan.angles[340] == pytest.approx(0.0, abs=1e-6)  # step 384 is straight ahead


def test_streams_exact_device_values() -> None:
    pattern = Pattern()
    with Emulator(DeviceConfig(period=PERIOD, world=pattern, noise=False)) as e:
        with UrgDriver(e.path) as d:
            got = [d.read_scan() for _ in range(10)]
    ks = [_which(s) for s in got]
    assert ks == list(range(ks[0], ks[0] + 10))  # consecutive, none lost
    for s, k in zip(got, ks, strict=True):
        assert s.reply.values.tolist() == Pattern.values(k)[44:726].tolist()


def _assert_just_gone(k0: int, ks: list[int], n: int) -> None:
    """After scan ``k0``, the scans ``ks`` were read and exactly ``n`` consecutive ones are
    gone (a loaded machine may have let the device send a clean scan or two before the fault
    it was given began)."""
    missing = sorted(set(range(k0 + 1, ks[-1] + 1)) - set(ks))
    assert len(missing) == n and missing == list(range(missing[0], missing[0] + n)), (k0, ks)
    assert ks == sorted(ks) and missing[0] <= k0 + 3, (k0, ks)


def _which(s: TimedScan) -> int:
    """Recover the pattern's scan number from step 44's value."""
    v0 = int(s.reply.values[0]) - 20
    for k in range(0, 10_000):
        if (44 + 7 * k) % 5000 == v0:
            return k
    raise AssertionError("not a pattern scan")


def test_stamps_strictly_increase_and_track_host_time(emu: Emulator) -> None:
    import time

    with UrgDriver(emu.path) as d:
        scans = [d.read_scan() for _ in range(30)]
    stamps = [s.stamp_ns for s in scans]
    assert all(b > a for a, b in itertools.pairwise(stamps))
    # the device stamps step 0 and sends after the sweep: stamps precede arrival, but not by
    # much (a sweep and its transfer, ~0.1 s; a reader woken late on a loaded machine, more)
    for s in scans[10:]:
        assert 0 < s.arrival_ns - s.stamp_ns < 500_000_000
    assert abs(time.time_ns() - stamps[-1]) < 1_000_000_000
    gaps = np.diff([s.device_ms for s in scans])
    assert (gaps > 0).all()


def test_checksum_corruption_is_dropped_and_counted() -> None:
    faults = Faults()
    pattern = Pattern()
    with Emulator(DeviceConfig(period=PERIOD, world=pattern, noise=False), faults=faults) as e:
        with UrgDriver(e.path) as d:
            first = d.read_scan()
            faults.corrupt_next(3)
            got = [d.read_scan() for _ in range(5)]
            assert d.stats.checksum_errors == 3
    _assert_just_gone(_which(first), [_which(s) for s in got], 3)
    assert e.stats.corrupted_scans == 3


@contextlib.contextmanager
def _pattern_driver(faults: Faults) -> Iterator[tuple[Emulator, UrgDriver]]:
    with Emulator(DeviceConfig(period=PERIOD, world=Pattern(), noise=False), faults=faults) as e:
        with UrgDriver(e.path) as d:
            yield e, d


@pytest.mark.parametrize("line", ["data", "timestamp"])
def test_bad_character_under_a_good_sum_drops_just_that_scan(line: str) -> None:
    faults = Faults()
    with _pattern_driver(faults) as (e, d):
        k0 = _which(d.read_scan())
        faults.bad_char_next(3, line=line)  # type: ignore[arg-type]
        _assert_just_gone(k0, [_which(d.read_scan()) for _ in range(4)], 3)
        assert e.stats.bad_char_scans == 3
        assert (d.stats.data_errors, d.stats.checksum_errors, d.stats.framing_errors) == (3, 0, 0)
        # no restart for the bad character (a stall's, on a loaded machine, is its own)
        assert d.stats.stream_restarts == d.stats.timeouts
        assert (
            "outside the SCIP character range" in d.stats.last_error or "0x" in d.stats.last_error
        )


def test_value_count_unlike_the_request_drops_just_that_scan() -> None:
    faults = Faults()
    with _pattern_driver(faults) as (e, d):
        k0 = _which(d.read_scan())
        faults.short_scan_next(1)
        _assert_just_gone(k0, [_which(d.read_scan()) for _ in range(2)], 1)
        assert e.stats.short_scans == 1
        assert (d.stats.framing_errors, d.stats.data_errors) == (1, 0)
        assert d.stats.stream_restarts == d.stats.timeouts  # (a stall's restart is its own)
        assert "expected 2046" in d.stats.last_error


@pytest.mark.parametrize(
    ("fields", "why"),
    [
        ({"AMAX": "10000"}, "do not fit 0..9999"),
        ({"DMIN": "5600"}, "DMIN 5600 mm is not below DMAX 5600 mm"),
        ({"DMIN": "6000"}, "is not below DMAX"),
        ({"AMIN": "0", "AMAX": "1100"}, "1101 steps is longer than a turn of ARES 1024"),
        ({"SCAN": "fast"}, "lacks a usable parameter"),
    ],
)
def test_impossible_pp_is_a_device_fault_and_the_next_open_works(
    emu: Emulator, fields: dict[str, str], why: str
) -> None:
    emu.faults.bad_pp_next(1, **fields)
    d = UrgDriver(emu.path, calibration_samples=0)
    with pytest.raises(DeviceFault, match=why):
        d.open()
    assert not d.is_open  # the port was given back
    with d:  # the device answers sanely now
        assert d.read_scan().reply.values.size == 682
    assert emu.stats.bad_pp_replies == 1


def test_geometry_checks_what_pp_says() -> None:
    pp = {"MODL": "x", "DMIN": "20", "DMAX": "5600", "ARES": "1024", "AMIN": "44"}
    pp |= {"AMAX": "725", "AFRT": "384", "SCAN": "600"}
    assert Geometry.from_pp(pp).amax == 725
    assert Geometry.from_pp(pp | {"AMAX": "9999", "ARES": "10000"}).amax == 9999
    for bad in ({"AMAX": "43"}, {"AMIN": "-1"}, {"ARES": "0"}, {"DMIN": "0"}, {"AMAX": "10000"}):
        with pytest.raises(DeviceFault):
            Geometry.from_pp(pp | bad)


def test_arrival_comes_from_the_parser(emu: Emulator) -> None:
    with UrgDriver(emu.path) as d:
        s = d.read_scan()
    assert s.arrival_ns == s.reply.arrival_ns
    assert s.reply.arrival_ns is not None


def test_random_corruption_publishes_only_clean_scans() -> None:
    faults = Faults(corrupt_rate=0.2, seed=3)
    with Emulator(DeviceConfig(period=PERIOD, noise=False), faults=faults) as e:
        with UrgDriver(e.path) as d:
            for _ in range(40):
                d.read_scan()
            faults.corrupt_rate = 0.0
            sent_clean_before = e.stats.clean_scans_sent
            stats = d.stats
    # Every scan the device sent was read (clean, or counted corrupt), thrown away by a restart
    # after a counted stall (discarded), or was still unread at close: every corrupt scan the
    # driver read it counted.
    unread = e.stats.scans_sent - stats.scans - stats.checksum_errors - stats.discarded
    assert unread >= 0, (e.stats, stats)
    assert 0 <= e.stats.corrupted_scans - stats.checksum_errors <= unread + stats.discarded
    assert stats.checksum_errors > 0
    assert stats.scans <= sent_clean_before


def test_dropped_terminator_loses_two_scans_then_resyncs(emu: Emulator) -> None:
    with UrgDriver(emu.path) as d:
        d.read_scan()
        emu.faults.drop_terminator_next(1)
        before = d.stats.scans
        for _ in range(5):
            d.read_scan()
        assert d.stats.framing_errors + d.stats.checksum_errors >= 1
        assert d.stats.scans == before + 5


class _HeldUpClock:
    """The driver's ``time`` module, with a monotonic clock the test can move forward: the
    reading thread not scheduled for a while, without the test sleeping."""

    def __init__(self) -> None:
        self.skipped = 0.0

    def monotonic(self) -> float:
        return time.monotonic() + self.skipped

    def __getattr__(self, name: str) -> Any:
        return getattr(time, name)


def test_a_reader_woken_late_is_no_stall(monkeypatch: pytest.MonkeyPatch) -> None:
    """The reading thread is held up past the stall timeout with half a reply read and the
    rest waiting (a loaded machine): the driver reads what is waiting before it calls it a
    stall, so nothing is restarted and no scan is lost. (It used to time out there and
    restart the stream, discarding the scans the device had sent meanwhile.)"""
    clock = _HeldUpClock()
    monkeypatch.setattr("scanner_service.driver.time", clock)
    with _pattern_driver(Faults()) as (_, d):
        k0 = _which(d.read_scan())
        real = d._read_some
        held = bytearray()

        def late_reader(port: Any) -> bytes:
            if held:  # what sat in the OS buffer while the thread was held up, and more
                out = bytes(held) + real(port)
                held.clear()
                return out
            data = real(port)
            if len(data) > 1 and not clock.skipped:
                held.extend(data[len(data) // 2 :])
                clock.skipped = 0.4  # past the 0.3 s stall timeout
                return data[: len(data) // 2]
            return data

        d._read_some = late_reader  # type: ignore[method-assign]
        ks = [_which(d.read_scan()) for _ in range(5)]
        assert clock.skipped
        assert (d.stats.timeouts, d.stats.stream_restarts) == (0, 0), d.stats.last_error
    assert ks == list(range(k0 + 1, k0 + 6))  # none lost: the device's output waited for it


def test_a_restart_counts_the_whole_scans_it_throws_away() -> None:
    """Scans the device sent that the driver had not read when it restarted the stream are
    not lost uncounted: the drain counts them (``discarded``)."""
    with _pattern_driver(Faults()) as (e, d):
        d.read_scan()
        read = d.stats.scans
        sent = e.stats.scans_sent
        assert e.wait_for(lambda c: c.scans_sent >= sent + 4)  # four more wait unread
        waiting = e.stats.scans_sent - read
        d.restart()
        after = e.stats.scans_sent
        # every one sent before QT took effect is thrown away and counted: those waiting at
        # least, at most those sent until the new stream began (one may be cut mid-reply)
        assert waiting - 1 <= d.stats.discarded <= after - read, (waiting, after, d.stats)
        assert d.stats.discarded >= 3
        d.read_scan()  # and the stream goes on


def test_stall_times_out_and_restarts_the_stream(emu: Emulator) -> None:
    with UrgDriver(emu.path) as d:
        d.read_scan()
        emu.faults.stall_next(0.5)
        for _ in range(3):
            d.read_scan()
        assert d.stats.timeouts >= 1
        assert d.stats.stream_restarts >= 1


def test_hardware_error_in_stream_restarts_it(emu: Emulator) -> None:
    with UrgDriver(emu.path) as d:
        d.read_scan()
        emu.faults.hardware_error_next("50")
        # the device's next reply carries it (a loaded machine may read a scan or two sent
        # before it first), then the stream restarts and scans flow again
        for _ in range(6):
            d.read_scan()
            if d.stats.stream_errors:
                break
        d.read_scan()
        assert d.stats.stream_errors == 1
        assert "50" in d.stats.last_error
        assert d.stats.stream_restarts == 1


@pytest.mark.parametrize("state", ["streaming", "time_adjust"])
def test_start_up_survives_leftover_state(state: str) -> None:
    cfg = DeviceConfig(period=PERIOD, initial_state=state, noise=False)  # type: ignore[arg-type]
    with Emulator(cfg) as e, UrgDriver(e.path) as d:
        assert d.geometry is not None
        assert d.read_scan().reply.values.size == 682


def test_counter_wrap_keeps_device_time_increasing() -> None:
    cfg = DeviceConfig(period=PERIOD, clock_start=(1 << 24) - 300, noise=False)
    with Emulator(cfg) as e, UrgDriver(e.path, calibration_samples=0) as d:
        # RS zeroes the counter, so start the stream without resetting again
        scans = [d.read_scan() for _ in range(5)]
    ms = [s.device_ms for s in scans]
    assert ms == sorted(ms)


def test_unplug_raises_disconnected_and_replug_resumes(emu: Emulator) -> None:
    d = UrgDriver(str(emu.link))
    d.open()
    try:
        d.read_scan()
        emu.unplug()
        with pytest.raises(ScannerDisconnected):
            for _ in range(50):
                d.read_scan()
    finally:
        d.close()
    with pytest.raises(ScannerDisconnected):
        d.open()  # the link is gone while unplugged
    emu.replug()
    with d:
        assert d.read_scan().reply.values.size == 682


def test_close_stops_the_stream_and_leaks_nothing(emu: Emulator) -> None:
    before = Snapshot.take()
    for _ in range(3):
        with UrgDriver(emu.path) as d:
            d.read_scan()
    assert before.new_fds() == {} and before.new_threads() == []
    # QT reached the device: it is no longer streaming and the laser is off
    dev = emu.device
    assert isinstance(dev, ScipDevice)
    assert emu.wait_for(lambda c: not dev.streaming and not dev.laser_on)


def test_constructor_is_cheap_and_validates() -> None:
    d = UrgDriver("/nonexistent/port")
    assert not d.is_open
    with pytest.raises(ScannerAbsent, match="cannot open"):
        d.open()
    with pytest.raises(ValueError):
        UrgDriver("x", cluster=100)
    with pytest.raises(ValueError):
        UrgDriver("x", skip=10)


def test_cluster_and_skip() -> None:
    with Emulator(DeviceConfig(period=PERIOD, noise=False)) as e:
        with UrgDriver(e.path, cluster=3, skip=1) as d:
            a, b = d.read_scan(), d.read_scan()
    assert a.reply.values.size == math.ceil(682 / 3)
    assert a.reply.cluster == 3
    assert b.device_ms - a.device_ms >= 2 * PERIOD * 1000 * 0.9
