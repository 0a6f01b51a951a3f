"""Device clock: 24-bit unwrap, offset + drift estimation, strictly increasing stamps; a scan's
stamp is its first beam's time."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from common.messages import DeviceInfo
from scanner_service.clock import WRAP, DeviceClock, Unwrapper
from scanner_service.geometry import Geometry
from scanner_service.scan import build_scan
from scanner_service.scip import ScanReply


def test_unwrap_across_the_24_bit_wrap() -> None:
    u = Unwrapper()
    raw = [WRAP - 150, WRAP - 50, 50, 150, 250]
    assert [u(r) for r in raw] == [WRAP - 150, WRAP - 50, WRAP + 50, WRAP + 150, WRAP + 250]


@given(st.integers(0, WRAP - 1), st.lists(st.integers(0, 5000), min_size=1, max_size=200))
def test_unwrap_recovers_any_forward_sequence(start: int, steps: list[int]) -> None:
    u = Unwrapper()
    true = start
    assert u(start) == start
    for d in steps:
        true += d
        assert u(true % WRAP) == true


def test_filter_tracks_offset_and_drift_through_jitter() -> None:
    rng = np.random.default_rng(1)
    base_ns = 1_700_000_000_000_000_000
    drift = 50e-6  # the device clock runs 50 ppm slow
    latency_ns = 75_000_000
    clock = DeviceClock(default_latency_s=0.075)
    errors = []
    for k in range(600):
        device_ms = 1000 + 100 * k
        true_step0 = base_ns + int(device_ms * 1e6 * (1 + drift))
        arrival = true_step0 + latency_ns + int(rng.exponential(2e6))  # USB / scheduler jitter
        stamp = clock.observe(device_ms, arrival)
        if k > 100:
            errors.append(abs(stamp - true_step0))
    # a single-sample estimate would carry the jitter (mean 2 ms); the filter removes most of it
    assert np.median(errors) < 2_500_000
    assert max(errors) < 6_000_000


def _stamp_errors_ms(jitter_ms: float, *, drift: float = 0.0, seed: int = 5) -> list[float]:
    """A clock TM-calibrated (with no ``drift``) or told the latency (with): 100 calm scans
    (delays of 0.5 ms on average), then 500 on a loaded machine (``jitter_ms`` on average, never
    negative); its stamps' errors in the last 300, the device clock ``drift`` off the host's."""
    rng = np.random.default_rng(seed)
    base = 1_700_000_000_000_000_000
    clock = DeviceClock(default_latency_s=0.1 if drift == 0 else 0.0043)
    for i in range(8 if drift == 0 else 0):
        clock.calibrate(5 + i, base + (5 + i) * 1_000_000 + int(rng.uniform(0, 1e6)), 300_000)
    errors = []
    for k in range(600):
        device_ms = 1000 + 100 * k
        true_step0 = base + int(device_ms * 1e6 * (1 + drift))
        delay = rng.exponential(0.5e6 if k < 100 else jitter_ms * 1e6)
        stamp = clock.observe(device_ms, true_step0 + 4_300_000 + int(delay))
        if k >= 300:
            errors.append((stamp - true_step0) / 1e6)
    return errors


def test_a_loaded_machine_s_late_arrivals_do_not_make_stamps_late() -> None:
    # A fit of arrival times stamps every scan late by the mean delay (17 ms here): 1.7 cm of
    # wall a metre away when the robot turns at 1 rad/s. The envelope keeps the prompt ones.
    errors = _stamp_errors_ms(20.0)
    assert abs(float(np.median(errors))) < 4.0, np.median(errors)
    assert max(abs(e) for e in errors) < 8.0


@pytest.mark.parametrize("drift", [-500e-6, 500e-6])
def test_the_envelope_follows_a_drifting_clock(drift: float) -> None:
    # 500 ppm: NTP's fastest slew, beyond any crystal; 30 s of it moves the offset 15 ms. (The
    # latency measured at start-up takes in the drift of its first 5 s: 0.5 ms at a crystal's
    # 100 ppm, so this clock is told the latency.)
    errors = _stamp_errors_ms(2.0, drift=drift)
    assert abs(float(np.median(errors))) < 3.0, np.median(errors)
    assert max(abs(e) for e in errors) < 6.0


def test_tm_calibration_measures_latency() -> None:
    base_ns = 1_700_000_000_000_000_000
    clock = DeviceClock(default_latency_s=0.0)
    for i, rtt in enumerate([3_000_000, 400_000, 2_000_000]):
        device_ms = 10 + i
        clock.calibrate(device_ms, base_ns + device_ms * 1_000_000, rtt)
    for k in range(40):
        device_ms = 100 + 100 * k
        clock.observe(device_ms, base_ns + device_ms * 1_000_000 + 72_000_000)
    assert abs(clock.latency_s - 0.072) < 0.002
    stamp = clock.host_ns(5000)
    assert abs(stamp - (base_ns + 5000 * 1_000_000)) < 2_000_000


def test_a_stamp_is_never_after_its_scans_arrival() -> None:
    # Fast scans with little latency, most arrivals late by up to 8 ms: the fit runs above the
    # few early ones, which must still be stamped before they came.
    rng = np.random.default_rng(3)
    clock = DeviceClock(default_latency_s=0.001)
    t = 1_700_000_000_000_000_000
    early = 0
    for k in range(300):
        device_ms = 20 * k
        late = int(rng.uniform(0, 8e6)) if k % 10 else 0
        arrival = t + device_ms * 1_000_000 + 1_000_000 + late
        early += late == 0
        assert clock.observe(device_ms, arrival) < arrival, k
    assert early == 30


def test_stamps_strictly_increase_even_when_device_time_repeats_or_resets() -> None:
    clock = DeviceClock()
    t = 1_700_000_000_000_000_000
    stamps = [clock.observe(100, t), clock.observe(100, t + 1), clock.observe(99, t + 2)]
    clock.reset()  # RS after a reconnect restarts the device counter
    stamps.append(clock.observe(0, t + 3))
    assert all(b > a for a, b in itertools.pairwise(stamps))


def test_clock_warp_restarts_the_fit() -> None:
    clock = DeviceClock()
    t = 1_700_000_000_000_000_000
    for k in range(20):
        clock.observe(100 * k, t + k * 100_000_000)
    jump = 3_600 * 1_000_000_000  # the host clock was stepped by an hour (NTP)
    for k in range(20, 30):
        s = clock.observe(100 * k, t + jump + k * 100_000_000)
    assert abs(s - (t + jump + 29 * 100_000_000)) < 10_000_000


@pytest.mark.parametrize(
    ("echo", "first", "cluster"),
    [("MD0044072501000", 44, 1), ("MD0100065003000", 100, 3), ("GD0000076801", 0, 1)],
)
def test_a_scans_stamp_is_its_first_transmitted_beams_time(
    echo: str, first: int, cluster: int
) -> None:
    """The device stamps step 0; the message's ``stamp_ns`` is the first beam it carries,
    ``first`` steps later, and beam i is ``i · cluster`` steps after that (time_increment)."""
    g = Geometry("URG", 20, 5600, 1024, 44, 725, 384, 600)
    n = (726 - first) // cluster if first else 769
    reply = ScanReply(echo, "99", 1234, np.full(n, 1000, np.uint32))
    step0 = 1_765_000_000_000_000_000
    scan = build_scan(
        reply,
        geometry=g,
        seq=0,
        stamp_ns=step0,
        device_ms=1234,
        frame_id="laser",
        skip=0,
        device=DeviceInfo(),
    )
    step_ns = 0.1 / 1024 * 1e9
    assert scan.stamp_ns == step0 + int(first * step_ns)
    assert scan.time_increment == pytest.approx(cluster * 0.1 / 1024)
    if first == 44:
        assert scan.stamp_ns - step0 == 4_296_875  # 4.3 ms: the URG-04LX's first data step
