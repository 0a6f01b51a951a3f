"""Device clock → host UNIX time.

The URG stamps each scan with a 24-bit millisecond counter (wraps every ~4.66 h, reset by RS)
taken at step 0. A scan's host arrival is its true time plus a fixed pipeline latency plus a
delay that is never negative (USB, and the reading thread woken late on a loaded machine), so
the offset is the lower envelope of arrival − device time, not its mean: a least-squares fit
stamps every scan late by the mean delay (20 ms of it is 2 cm of wall at 1 m when the robot
turns at 1 rad/s). The envelope (Olson, "A passive solution to the sensor synchronization
problem", IROS 2010) drops to each arrival below it and rises no faster than clocks can drift
apart, so it follows a drifting crystal and forgets no early arrival. The pipeline latency, the
least arrival delay measured against TM1 at start-up, is taken off it.
"""

from __future__ import annotations

WRAP = 1 << 24  # the device's millisecond counter is 24 bits (docs/scip.md §8)
NS_PER_MS = 1_000_000
NS_PER_S = 1_000_000_000
# How fast the envelope may rise: the rate two clocks can drift apart. A quartz crystal is good
# to about 100 ppm and NTP slews the host clock by at most 500 ppm; past its rising, the envelope
# waits at most (this rate × the time since the last prompt arrival) above the true offset.
MAX_DRIFT = 1e-3
LATENCY_SAMPLES = 50  # arrivals compared against the TM1 offset to measure the latency
# An arrival this far from the envelope means the host clock jumped (NTP step, suspend).
# urg_node (ROS 1) calls 0.1 s a warp (docs/scip.md §8); 0.5 s leaves room for a stalled USB
# transfer.
WARP_NS = 500_000_000


class Unwrapper:
    """Turns the 24-bit counter into a monotonically increasing millisecond count."""

    def __init__(self) -> None:
        self._last_raw: int | None = None
        self._value = 0

    def reset(self) -> None:
        self._last_raw = None
        self._value = 0

    def __call__(self, raw: int) -> int:
        raw &= WRAP - 1
        if self._last_raw is None:
            self._value = raw
        else:
            delta = (raw - self._last_raw) & (WRAP - 1)
            if delta > WRAP // 2:  # went backwards a little (reordering): do not wrap forward
                delta -= WRAP
            self._value += delta
        self._last_raw = raw
        return self._value


class DeviceClock:
    """Estimates the host time (ns) of device millisecond stamps.

    ``calibrate(device_ms, host_ns)`` takes a TM1 sample (host time at the midpoint of the round
    trip); ``observe(device_ms, arrival_ns)`` takes each scan's arrival. ``host_ns(device_ms)``
    maps a device time to host time; stamps handed out are strictly increasing.
    """

    WARP_NS = WARP_NS

    def __init__(self, default_latency_s: float = 0.0, max_drift: float = MAX_DRIFT) -> None:
        self._unwrap = Unwrapper()
        self._max_drift = max_drift
        self.default_latency_s = default_latency_s  # used until TM1 samples measure it
        self._last_stamp = 0  # kept across resets: stamps never go back, even over reconnects
        self.reset()

    def reset(self) -> None:
        """Forget everything (after RS or a reconnect: the device counter restarts)."""
        self._unwrap.reset()
        self._offset_ns: int | None = None  # the envelope of arrival − device time
        self._offset_at = 0  # the arrival it was last moved at
        self._calib: list[tuple[int, int, int]] = []  # (device ms, host ns, round trip ns)
        self._tm_offset_ns: int | None = None
        self._latency_samples = 0
        self._measured_ns: int | None = None

    def unwrap(self, raw_ms: int) -> int:
        return self._unwrap(raw_ms)

    @property
    def _latency_ns(self) -> int:
        if self._measured_ns is not None:
            return self._measured_ns
        return int(self.default_latency_s * NS_PER_S)

    def calibrate(self, device_ms: int, host_ns: int, round_trip_ns: int) -> None:
        """A TM1 sample. The least-delayed sample gives the device-to-host offset."""
        self._calib.append((device_ms, host_ns, round_trip_ns))
        best = min(self._calib, key=lambda s: s[2])
        self._tm_offset_ns = best[1] - best[0] * NS_PER_MS

    @property
    def latency_s(self) -> float:
        """Estimated delay from step 0 being measured to its scan's timestamp line arriving."""
        return self._latency_ns / NS_PER_S

    def observe(self, device_ms: int, arrival_ns: int) -> int:
        """Feed one scan's (unwrapped) device stamp and host arrival; return the step-0 host ns."""
        sample = arrival_ns - device_ms * NS_PER_MS
        if self._offset_ns is None:
            self._offset_ns = sample
        else:
            risen = self._offset_ns + int(self._max_drift * max(0, arrival_ns - self._offset_at))
            # far above the envelope: the host clock jumped, start afresh
            self._offset_ns = sample if sample - risen > self.WARP_NS else min(sample, risen)
        self._offset_at = arrival_ns
        if self._tm_offset_ns is not None and self._latency_samples < LATENCY_SAMPLES:
            lag = max(0, sample - self._tm_offset_ns)
            self._latency_samples += 1
            self._measured_ns = lag if self._measured_ns is None else min(self._measured_ns, lag)
        return self.host_ns(device_ms)

    def host_ns(self, device_ms: int) -> int:
        """Host UNIX ns of device time ``device_ms``, strictly increasing across calls. A scan's
        is never after its arrival: the envelope is at or below it."""
        if self._offset_ns is None:
            msg = "no arrival observed yet"
            raise ValueError(msg)
        stamp = self._offset_ns + device_ms * NS_PER_MS - self._latency_ns
        if stamp <= self._last_stamp:
            stamp = self._last_stamp + 1
        self._last_stamp = stamp
        return stamp
