"""Device clock → host UNIX time.

The URG stamps each scan with a 24-bit millisecond counter (wraps every ~4.66 h, reset by RS)
taken at step 0. Host arrival times are jittered by USB and scheduling, so the mapping is a
filter over many samples: exponentially-forgetting least squares of arrival time against device
time (offset and drift), shifted by the pipeline latency measured against TM1 at start-up.
"""

from __future__ import annotations

from dataclasses import dataclass

WRAP = 1 << 24  # the device's millisecond counter is 24 bits (docs/scip.md §8)
NS_PER_MS = 1_000_000
NS_PER_S = 1_000_000_000
# Forgetting factor of the fit: a memory of about 1 / (1 − 0.995) = 200 scans, 20 s at 10 Hz;
# long enough to average USB jitter out, short enough to follow a drifting crystal.
FORGET = 0.995
# A fitted rate further than this from 1 is no quartz clock (those are good to about 100 ppm):
# the fit is ill-conditioned (too few or too close samples) and the nominal rate is used.
MAX_DRIFT = 0.01
MIN_VARIANCE = 1e-6  # ms²: below this the samples are too close together to fit a slope
FIT_MIN_SAMPLES = 5  # before this many arrivals a clock warp cannot be told from jitter
LATENCY_SAMPLES = 50  # arrivals compared against the TM1 offset to measure the latency
# An arrival this far from the fit's prediction means the host clock jumped (NTP step, suspend).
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


@dataclass
class _Fit:
    """Recursive least squares on y = a + b·x with forgetting; x, y centred for precision."""

    forget: float
    n: float = 0.0
    sx: float = 0.0
    sy: float = 0.0
    sxx: float = 0.0
    sxy: float = 0.0

    def add(self, x: float, y: float) -> None:
        f = self.forget
        self.n = self.n * f + 1.0
        self.sx = self.sx * f + x
        self.sy = self.sy * f + y
        self.sxx = self.sxx * f + x * x
        self.sxy = self.sxy * f + x * y

    def predict(self, x: float) -> float:
        if self.n == 0:
            msg = "no samples"
            raise ValueError(msg)
        mx, my = self.sx / self.n, self.sy / self.n
        var = self.sxx / self.n - mx * mx
        b = (self.sxy / self.n - mx * my) / var if var > MIN_VARIANCE else 1.0
        if not 1.0 - MAX_DRIFT < b < 1.0 + MAX_DRIFT:
            b = 1.0
        return my + b * (x - mx)


class DeviceClock:
    """Estimates the host time (ns) of device millisecond stamps.

    ``calibrate(device_ms, host_ns)`` takes a TM1 sample (host time at the midpoint of the round
    trip); ``observe(device_ms, arrival_ns)`` takes each scan's arrival. ``host_ns(device_ms)``
    maps a device time to host time; stamps handed out are strictly increasing.
    """

    WARP_NS = WARP_NS

    def __init__(self, default_latency_s: float = 0.0, forget: float = FORGET) -> None:
        self._unwrap = Unwrapper()
        self._forget = forget
        self.default_latency_s = default_latency_s  # used until TM1 samples measure it
        self._last_stamp = 0  # kept across resets: stamps never go back, even over reconnects
        self.reset()

    def reset(self) -> None:
        """Forget everything (after RS or a reconnect: the device counter restarts)."""
        self._unwrap.reset()
        self._fit = _Fit(self._forget)
        self._origin_ns: int | None = None
        self._calib: list[tuple[int, int, int]] = []  # (device ms, host ns, round trip ns)
        self._tm_offset_ns: int | None = None
        self._latency_samples: list[int] = []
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
        if self._origin_ns is None:
            self._origin_ns = arrival_ns - device_ms * NS_PER_MS
        x = float(device_ms)
        y = float(arrival_ns - self._origin_ns) / NS_PER_MS
        if (
            self._fit.n >= FIT_MIN_SAMPLES
            and abs(self._fit.predict(x) - y) * NS_PER_MS > self.WARP_NS
        ):
            self._fit = _Fit(self._forget)  # clock warp: start the fit afresh
        self._fit.add(x, y)
        if self._tm_offset_ns is not None and len(self._latency_samples) < LATENCY_SAMPLES:
            lag = arrival_ns - (self._tm_offset_ns + device_ms * NS_PER_MS)
            self._latency_samples.append(lag)
            ordered = sorted(self._latency_samples)
            self._measured_ns = max(0, ordered[len(ordered) // 4])  # lower quartile: least jitter
        return self.host_ns(device_ms, before=arrival_ns)

    def host_ns(self, device_ms: int, before: int | None = None) -> int:
        """Host UNIX ns of device time ``device_ms``, strictly increasing across calls, and
        earlier than ``before`` (its scan's arrival: a fit pulled up by late arrivals, on a
        loaded machine, must not stamp an early one after it came)."""
        if self._origin_ns is None:
            msg = "no arrival observed yet"
            raise ValueError(msg)
        predicted = self._origin_ns + int(self._fit.predict(float(device_ms)) * NS_PER_MS)
        stamp = predicted - self._latency_ns
        if before is not None:
            stamp = min(stamp, before - 1)
        if stamp <= self._last_stamp:
            stamp = self._last_stamp + 1
        self._last_stamp = stamp
        return stamp
