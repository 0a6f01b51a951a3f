"""Fault injection and counters, shared between test threads and the emulated device.

Tests arm faults from any thread (``faults.corrupt_next(2)``); the device takes them when it
next sends the kind of reply they apply to. :class:`Stats` counts what really went out, so a
driver test can assert e.g. "scans published == ``clean_scans_sent``". Both objects outlive a
simulated power cycle, so counts accumulate across ``unplug()``/``replug()``.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace

import numpy as np


@dataclass(slots=True)
class Counters:
    """What the device has sent so far. :meth:`Stats.snapshot` hands out consistent copies.

    ``scans_sent`` counts every scan message and GD/GS scan reply, however damaged;
    ``clean_scans_sent`` those a correct parser accepts (not corrupted and not merged with a
    neighbour by a dropped LF LF). ``errors_injected`` counts hardware-error statuses sent in
    place of a scan. ``inflight_scans`` counts scans sent between a QT and its reply.
    """

    commands: int = 0
    replies: int = 0
    scans_sent: int = 0
    clean_scans_sent: int = 0
    corrupted_scans: int = 0
    dropped_terminators: int = 0
    errors_injected: int = 0
    stalls: int = 0
    inflight_scans: int = 0
    overflows: int = 0  # times output was discarded because the host did not read it
    last_scan_timestamp: int | None = None


class Stats:
    """Thread-safe counters; ``wait()`` blocks until a condition on them holds."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._live = Counters()

    def snapshot(self) -> Counters:
        with self._cond:
            return replace(self._live)

    @contextmanager
    def update(self) -> Iterator[Counters]:
        """Mutate the live counters under the lock; waiters are woken afterwards."""
        with self._cond:
            yield self._live
            self._cond.notify_all()

    def wait(self, predicate: Callable[[Counters], bool], timeout: float) -> bool:
        """Block until ``predicate(counters)`` is true; False if ``timeout`` (s) ran out."""
        with self._cond:
            return self._cond.wait_for(lambda: predicate(self._live), timeout)


class Faults:
    """Armed faults. Triggers are thread-safe; the ``take_*`` methods are the device's side.

    * ``corrupt_rate`` / ``corrupt_next(n)``: damage one data character of a scan so its line
      checksum fails (the scan is otherwise well framed).
    * ``stall_next(seconds)``: the next reply of any kind stops mid-line; the device then sends
      nothing and handles nothing for ``seconds``, after which the rest of that reply follows.
      Stream scans due during the stall are lost, as on a device that froze.
    * ``drop_terminator_next(n)``: the next scan(s) lose their final LF, so each merges with
      the reply after it.
    * ``hardware_error_next(status)``: the next scan (stream or GD/GS) is replaced by a
      status-only reply with ``status`` (default ``50``); a stream then stops, laser off.
    * ``inflight_before_next_qt()``: the next QT that stops a stream is preceded by one scan.
    * ``laser_fault``: BM answers ``01`` (laser malfunction) and the laser stays off.
    * ``wedge_on_unsupported``: after ME/HD/ND (unsupported on this model) the device stops
      answering anything until it is power-cycled (``Emulator.replug()``).
    """

    def __init__(
        self,
        *,
        corrupt_rate: float = 0.0,
        seed: int | None = 0,
        laser_fault: bool = False,
        wedge_on_unsupported: bool = False,
    ) -> None:
        self._lock = threading.Lock()
        self._rng = np.random.default_rng(seed)
        self._corrupt_rate = _probability(corrupt_rate)
        self._corrupt_next = 0
        self._drop_next = 0
        self._stall: float | None = None
        self._hw_error: str | None = None
        self._inflight = False
        self._laser_fault = laser_fault
        self._wedge = wedge_on_unsupported

    # --- triggers (any thread) ---

    @property
    def corrupt_rate(self) -> float:
        return self._corrupt_rate

    @corrupt_rate.setter
    def corrupt_rate(self, p: float) -> None:
        with self._lock:
            self._corrupt_rate = _probability(p)

    @property
    def laser_fault(self) -> bool:
        return self._laser_fault

    @laser_fault.setter
    def laser_fault(self, on: bool) -> None:
        self._laser_fault = on

    @property
    def wedge_on_unsupported(self) -> bool:
        return self._wedge

    @wedge_on_unsupported.setter
    def wedge_on_unsupported(self, on: bool) -> None:
        self._wedge = on

    def corrupt_next(self, n: int = 1) -> None:
        with self._lock:
            self._corrupt_next += _count(n)

    def drop_terminator_next(self, n: int = 1) -> None:
        with self._lock:
            self._drop_next += _count(n)

    def stall_next(self, seconds: float) -> None:
        if not seconds > 0:
            raise ValueError(f"stall of {seconds} s must be positive")
        with self._lock:
            self._stall = float(seconds)

    def hardware_error_next(self, status: str = "50") -> None:
        if len(status) != 2 or not status.isdigit() or not 21 <= int(status) <= 98:
            raise ValueError(f"{status!r} is not a stream error status (21..98)")
        with self._lock:
            self._hw_error = status

    def inflight_before_next_qt(self) -> None:
        with self._lock:
            self._inflight = True

    def clear(self) -> None:
        """Disarm everything (rates back to 0, flags off)."""
        with self._lock:
            self._corrupt_rate = 0.0
            self._corrupt_next = self._drop_next = 0
            self._stall = self._hw_error = None
            self._inflight = self._laser_fault = self._wedge = False

    # --- the device's side ---

    def take_corrupt(self) -> bool:
        with self._lock:
            if self._corrupt_next:
                self._corrupt_next -= 1
                return True
            return bool(self._corrupt_rate) and bool(self._rng.random() < self._corrupt_rate)

    def take_drop_terminator(self) -> bool:
        with self._lock:
            if self._drop_next:
                self._drop_next -= 1
                return True
            return False

    def take_stall(self) -> float | None:
        with self._lock:
            s, self._stall = self._stall, None
            return s

    def take_hardware_error(self) -> str | None:
        with self._lock:
            s, self._hw_error = self._hw_error, None
            return s

    def take_inflight(self) -> bool:
        with self._lock:
            f, self._inflight = self._inflight, False
            return f

    def corrupt(self, reply: bytes) -> bytes:
        """``reply`` (a scan) with one data character changed, so that line's checksum fails.

        The new character stays in the SCIP range, so the damage is a checksum error and not
        an encoding error; any change of a single character in 0x30..0x6F changes the sum."""
        lines = reply.split(b"\n")
        data = [i for i in range(3, len(lines)) if len(lines[i]) >= 2]
        if not data:
            return reply
        with self._lock:
            i = data[int(self._rng.integers(len(data)))]
            line = bytearray(lines[i])
            j = int(self._rng.integers(len(line) - 1))  # never the check character itself
            line[j] = 0x30 + (line[j] - 0x30 + int(self._rng.integers(1, 64))) % 64
        lines[i] = bytes(line)
        return b"\n".join(lines)


def _probability(p: float) -> float:
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"probability {p} is not in 0..1")
    return float(p)


def _count(n: int) -> int:
    if n < 0:
        raise ValueError(f"count {n} is negative")
    return n
