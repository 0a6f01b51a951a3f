"""Device clock → host UNIX time.

The URG stamps each scan with a 24-bit millisecond counter (wraps every ~4.66 h, reset by RS)
taken at step 0. Host arrival times are jittered by USB and scheduling, so the mapping is a
filter over many samples: exponentially-forgetting least squares of arrival time against device
time (offset and drift), shifted by the pipeline latency measured against TM1 at start-up.
"""

from __future__ import annotations

from dataclasses import dataclass

WRAP = 1 << 24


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
        b = (self.sxy / self.n - mx * my) / var if var > 1e-6 else 1.0
        if not 0.99 < b < 1.01:  # a drift over 1 % is not a crystal: trust the nominal rate
            b = 1.0
        return my + b * (x - mx)


class DeviceClock:
    """Estimates the host time (ns) of device millisecond stamps.

    ``calibrate(device_ms, host_ns)`` takes a TM1 sample (host time at the midpoint of the round
    trip); ``observe(device_ms, arrival_ns)`` takes each scan's arrival. ``host_ns(device_ms)``
    maps a device time to host time; stamps handed out are strictly increasing.
    """

    WARP_NS = 500_000_000  # an arrival this far from the prediction means the clock jumped

    def __init__(self, default_latency_s: float = 0.0, forget: float = 0.995) -> None:
        self._unwrap = Unwrapper()
        self._forget = forget
        self.default_latency_s = default_latency_s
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
        self._latency_ns = int(self.default_latency_s * 1e9)

    def unwrap(self, raw_ms: int) -> int:
        return self._unwrap(raw_ms)

    @property
    def default_latency_s(self) -> float:
        return self._default_latency_s

    @default_latency_s.setter
    def default_latency_s(self, value: float) -> None:
        self._default_latency_s = value
        if not getattr(self, "_latency_samples", None):
            self._latency_ns = int(value * 1e9)

    def calibrate(self, device_ms: int, host_ns: int, round_trip_ns: int) -> None:
        """A TM1 sample. The least-delayed sample gives the device-to-host offset."""
        self._calib.append((device_ms, host_ns, round_trip_ns))
        best = min(self._calib, key=lambda s: s[2])
        self._tm_offset_ns = best[1] - best[0] * 1_000_000

    @property
    def latency_s(self) -> float:
        """Estimated delay from step 0 being measured to its scan's timestamp line arriving."""
        return self._latency_ns / 1e9

    def observe(self, device_ms: int, arrival_ns: int) -> int:
        """Feed one scan's (unwrapped) device stamp and host arrival; return the step-0 host ns."""
        if self._origin_ns is None:
            self._origin_ns = arrival_ns - device_ms * 1_000_000
        x = float(device_ms)
        y = float(arrival_ns - self._origin_ns) / 1e6
        if self._fit.n >= 5 and abs(self._fit.predict(x) - y) * 1e6 > self.WARP_NS:
            self._fit = _Fit(self._forget)  # clock warp: start the fit afresh
        self._fit.add(x, y)
        if self._tm_offset_ns is not None and len(self._latency_samples) < 50:
            lag = arrival_ns - (self._tm_offset_ns + device_ms * 1_000_000)
            self._latency_samples.append(lag)
            ordered = sorted(self._latency_samples)
            self._latency_ns = max(0, ordered[len(ordered) // 4])  # lower quartile: least jitter
        return self.host_ns(device_ms)

    def host_ns(self, device_ms: int) -> int:
        """Host UNIX ns of device time ``device_ms``, strictly increasing across calls."""
        if self._origin_ns is None:
            msg = "no arrival observed yet"
            raise ValueError(msg)
        predicted = self._origin_ns + int(self._fit.predict(float(device_ms)) * 1e6)
        stamp = predicted - self._latency_ns
        if stamp <= self._last_stamp:
            stamp = self._last_stamp + 1
        self._last_stamp = stamp
        return stamp
