"""The emulator's robot, from its settings: a drive that moves the scanner through the world
and, with ``--odom``, the robot's wheel odometry published over Zenoh (docs/emulator.md,
"A driving robot").

Both run off one start time, so every emulator of one robot (the demo's front and rear) can be
given the same ``--drive-start`` and move as one body.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from common.keys import Keys
from common.settings import (
    InvalidValue,
    choice,
    finite,
    in_range,
    int_in,
    setting,
    setting_from,
)
from scanner_service.emulator.drive import DRIVES, Drive, Driven, Odometer
from scanner_service.emulator.odom_publisher import OdometryPublisher, read_together
from scanner_service.emulator.world import World

__all__ = ["Robot", "RobotSettings"]

MAX_ODOM_RATE_HZ = 1000.0
MAX_SPEED = 5.0  # m/s: beyond it, a typo rather than an indoor robot
# Odometry a wheel encoder could give: beyond a metre (or radian) of noise per reading, or a
# radian a second of drift, it is no odometry, and 1e308 overflows the dead reckoning.
MAX_ODOM_NOISE = 1.0
MAX_ODOM_DRIFT = 1.0


def _turn_rate(text: str) -> float:
    v = finite(text)
    if not 0 < abs(v) <= 2 * math.tau:
        raise InvalidValue(f"{text} rad/s: use a non-zero turn rate within ±{2 * math.tau:.2f}")
    return v


_odom_noise = in_range(0.0, MAX_ODOM_NOISE, "(m on x and y, rad on yaw)")
_odom_drift = in_range(-MAX_ODOM_DRIFT, MAX_ODOM_DRIFT, "rad/s")


# (the longer helps, so that each setting below is one line)
_TURN_RATE_HELP = "drive turn rate (rad/s, + = counter-clockwise; spin and circle)"
_NOISE_HELP = "odometry noise: σ of each reading (m on x and y, rad on yaw; at most 1)"
_DRIFT_HELP = "odometry heading drift (rad/s, at most ±1; the position is dead-reckoned along it)"


@dataclass(frozen=True, slots=True)
class RobotSettings:
    """The emulator's drive and odometry settings; each field is its option's one declaration
    (``--drive``, ``LOCALMAP_DRIVE``, ``drive`` in ``[emulator]``, ...)."""

    drive: str | None = setting(
        None,
        "drive the robot: " + ", ".join(DRIVES) + " (default: it stands still)",
        parse=choice(*DRIVES),
        metavar="PATTERN",
    )
    speed: float = setting_from(
        Drive, "speed", "drive speed (m/s)", in_range(0.0, MAX_SPEED, "m/s"), "M/S"
    )
    turn_rate: float = setting_from(Drive, "turn_rate", _TURN_RATE_HELP, _turn_rate, "RAD/S")
    # One start for every emulator of one robot (the demo's front and rear).
    drive_start: int | None = setting(
        None,
        "UNIX time (ns) the robot sets off at (default: when the emulator starts); give "
        "every emulator of one robot the same",
        parse=int_in(0, 2**63 - 1, "ns (a UNIX time)"),
        metavar="NS",
    )
    odom: bool = setting(False, "publish the robot's odometry on PREFIX/odom (Zenoh)", flag=True)
    odom_rate: float = setting_from(
        OdometryPublisher, "rate", "odometry rate (Hz)", in_range(1.0, MAX_ODOM_RATE_HZ, "Hz"), "HZ"
    )
    odom_noise: float = setting_from(Odometer, "noise", _NOISE_HELP, _odom_noise, "SIGMA")
    odom_drift: float = setting_from(Odometer, "drift", _DRIFT_HELP, _odom_drift, "RAD/S")

    def __post_init__(self) -> None:
        if self.odom and self.drive is None:
            raise ValueError("--odom needs --drive (a robot's odometry is of its motion)")
        given = [k for k in ("odom_noise", "odom_drift") if getattr(self, k)]
        if given and not self.odom:
            raise ValueError(f"--{given[0].replace('_', '-')} needs --odom")


class Robot:
    """The drive and odometry settings made real. ``clock`` is the device's clock (the pty
    server's) and ``unix_ns`` the host's, read together once to place ``--drive-start``."""

    def __init__(
        self,
        settings: RobotSettings,
        *,
        seed: int | None = 0,
        clock: Callable[[], float] = time.monotonic,
        unix_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.drive = None
        if settings.drive is not None:
            self.drive = Drive(settings.drive, speed=settings.speed, turn_rate=settings.turn_rate)
        now, now_ns = read_together(clock, unix_ns)
        start_ns = settings.drive_start
        self.start = now if start_ns is None else now + (start_ns - now_ns) / 1e9
        self._settings, self._seed, self._clock, self._unix_ns = settings, seed, clock, unix_ns
        self.publisher: OdometryPublisher | None = None

    def place(self, world: World) -> World:
        """``world`` with the scanner on the driving robot (as is, standing still)."""
        if self.drive is None:
            return world
        return dataclasses.replace(world, robot=Driven(self.drive, self.start))

    @property
    def publishes(self) -> bool:
        """Whether this robot publishes odometry (``--odom``): it needs a Zenoh session."""
        return self.drive is not None and self._settings.odom

    def publish(self, session: zenoh.Session, keys: Keys) -> None:
        """With ``--odom``, start publishing odometry on ``session``."""
        s = self._settings
        if not self.publishes or self.drive is None:
            return
        odometer = Odometer(self.drive, noise=s.odom_noise, drift=s.odom_drift, seed=self._seed)
        self.publisher = OdometryPublisher(
            session,
            keys.odom,
            odometer,
            Driven(self.drive, self.start),
            rate=s.odom_rate,
            clock=self._clock,
            unix_ns=self._unix_ns,
        ).start()

    def stop(self) -> None:
        if self.publisher is not None:
            self.publisher.stop()
            self.publisher = None
