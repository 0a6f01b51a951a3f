"""The emulated robot's wheel odometry on ``<prefix>/odom`` (Odometry v1), as a robot base
publishes it: its own thread, a fixed rate, each sample stamped on the host's UNIX clock.

Scans and odometry share a clock the way they do on a robot: each reading is taken at one
instant, read on both clocks at once: the device clock (``time.monotonic()``, which the pty
server hands the emulated device, so it is the clock the beams are cast at) gives the drive's
pose, the UNIX clock (``time.time_ns()``, the one the scanner service maps each scan's device
stamp onto from its arrival) gives the stamp. The emulator's SCIP side is untouched: this is a
second device on the robot, not a change to the scanner.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from common.odometry import Odometry, encode_odometry
from common.ratelimit import RateLimitedLog
from scanner_service.emulator.drive import Driven, Odometer

__all__ = ["OdometryPublisher", "read_together"]

log = logging.getLogger("scanner_service.emulator")


TOGETHER_NS = 200_000  # two reads of the UNIX clock this close hold the device clock's
TOGETHER_TRIES = 8


def read_together(clock: Callable[[], float], unix_ns: Callable[[], int]) -> tuple[float, int]:
    """``clock()`` and the UNIX time of that instant: the middle of two UNIX reads around it,
    the closest pair of a few tries (a thread preempted between two reads, on a loaded machine,
    would put the instant anywhere in the gap: 10 ms of a 20 ms preemption)."""
    best = (2**63, 0.0, 0)  # (gap, clock, UNIX ns)
    for _ in range(TOGETHER_TRIES):
        before = unix_ns()
        now = clock()
        after = unix_ns()
        if after - before < best[0]:
            best = (after - before, now, (before + after) // 2)
        if best[0] <= TOGETHER_NS:
            break
    return best[1], best[2]


class OdometryPublisher:
    """Publishes ``odometer``'s readings of ``driven`` at ``rate`` Hz on ``key``.

    A failed put is counted and logged (rate-limited); the next tick tries again. A tick that
    falls behind (a stalled host) is skipped, not made up in a burst.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        odometer: Odometer,
        driven: Driven,
        *,
        rate: float = 50.0,  # Hz: a typical robot base's odometry rate
        clock: Callable[[], float] = time.monotonic,
        unix_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        if not rate > 0:
            raise ValueError(f"odometry rate {rate} Hz must be positive")
        self._odometer, self._driven, self._period = odometer, driven, 1.0 / rate
        self._clock, self._unix_ns = clock, unix_ns
        self._pub: Any = session.declare_publisher(
            key, encoding=zenoh.Encoding(Odometry.ENCODING), express=True
        )
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="odometry", daemon=True)
        self._rl = RateLimitedLog(log)
        self.published = 0
        self.errors = 0

    def start(self) -> OdometryPublisher:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        self._pub.undeclare()

    def reading(self) -> Odometry:
        """The reading now: the pose at this instant on the device clock, stamped with this
        instant on the UNIX clock."""
        now, stamp = read_together(self._clock, self._unix_ns)
        r = self._odometer.read(max(0.0, now - self._driven.start))  # before the start: still
        return Odometry(
            stamp_ns=stamp, x=r.pose.x, y=r.pose.y, yaw=r.pose.yaw, vx=r.vx, vy=0.0, wz=r.wz
        )

    def _run(self) -> None:
        due = self._clock()
        while not self._stop.wait(max(0.0, due - self._clock())):
            try:
                self._pub.put(encode_odometry(self.reading()))
                self.published += 1
            except Exception as e:  # a fault must not stop the odometry: count, log, carry on
                self.errors += 1
                self._rl.log("put", logging.WARNING, "odometry not published: %s", e)
            due = max(due + self._period, self._clock() - self._period)
