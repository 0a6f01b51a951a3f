"""How the emulated scanner behaves: the bit rates it takes, and :class:`DeviceConfig`, the
plain values a test or the command line sets. The identity each model reports (VV, PP) is in
:mod:`.models`. Kept apart from the state machine (:mod:`.device`) so the facts read as a
table."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal, get_args

from scanner_service.emulator.echoes import RangeSource
from scanner_service.emulator.models import DEFAULT_MODEL, MODELS, model_named
from scanner_service.emulator.requests import parse_request

InitialState = Literal["idle", "streaming", "time_adjust", "scip1"]
INITIAL_STATES: tuple[str, ...] = get_args(InitialState)
MODEL_NAMES: tuple[str, ...] = tuple(MODELS)

# The VV SERI value: printable ASCII up to the ';' that ends a SCIP info field.
_SERIAL = re.compile(r"[!-:<-~]{1,32}")
DEFAULT_SERIAL = "H1000001"

COUNTER_MASK = 0xFFFFFF  # the device's 24-bit millisecond counter
# The scan periods it takes: 250 Hz at most (what it and two services keep up with on two
# cores; below a millisecond it would only spin and answer nothing), one scan in 10 s at least.
MIN_PERIOD_S, MAX_PERIOD_S = 0.004, 10.0
# CR levels 1..10 slow the motor by this fraction each (unverified: the spec names ten levels,
# not their speeds); 00 and 99 are the default speed.
MOTOR_SLOWDOWN = 0.01
# VV FIRM: 3.4.03(17/Dec./2012); the UTM-30LX's P.1.05(17/Apr./2009) [real] has a letter first.
_FIRMWARE = re.compile(r"(?:(\d+)|[A-Z])\.(\d+)\.(\d+)[!-:<-~]{0,40}")
BIT_RATES = frozenset({19200, 38400, 57600, 115200, 250000, 500000, 750000})
DEFAULT_BIT_RATE = 19200


@dataclass(frozen=True, slots=True)
class DeviceConfig:
    """How the emulated device behaves. All fields are plain values, so tests can build one.

    ``world`` is anything with a ``measure()`` (:class:`~.echoes.RangeSource`; default
    :func:`~.world.default_world`). ``model`` names the Hokuyo model
    (:data:`~.models.MODELS`): its VV/PP replies, sweep, missing commands and boot protocol.
    ``period`` is the scan period in seconds (None: the model's own, 0.1 s on the UG01;
    shorter for fast tests: the ms counter still advances in real milliseconds).
    ``clock_start`` is the counter value at power-on (and never again: RS zeroes it).
    ``initial_state`` picks what a previous process left behind: ``"streaming"`` runs
    ``stale_command`` from power-on; ``"time_adjust"`` is inside TM0; ``"scip1"`` boots in
    SCIP 1.1 like a classic URG-04LX (the URG-04LX model does so at every power-on).
    ``qt_inflight`` is the chance that a QT stopping a stream is preceded by one more scan.
    ``noise=False`` gives exact geometry. ``firmware`` is what VV reports as FIRM (None: the
    model's); on a model with HS, firmware before its HS version is refused HS (status 03).
    """

    world: RangeSource | None = None
    model: str = DEFAULT_MODEL
    period: float | None = None
    clock_start: int = 0
    initial_state: InitialState = "idle"
    seed: int | None = 0
    noise: bool = True
    qt_inflight: float = 0.25
    serial: str = DEFAULT_SERIAL
    stale_command: str = "MD0044072501000"
    firmware: str | None = None

    def __post_init__(self) -> None:
        model_named(self.model)
        if self.period is not None and not self.period > 0:
            raise ValueError(f"scan period {self.period} s must be positive")
        if self.period is not None and not MIN_PERIOD_S <= self.period <= MAX_PERIOD_S:
            msg = (
                f"scan period {self.period:.6g} s is not in {MIN_PERIOD_S:g}..{MAX_PERIOD_S:g} s "
                "(the emulator sends at most 250 scans a second)"
            )
            raise ValueError(msg)
        if not 0 <= self.clock_start <= COUNTER_MASK:
            raise ValueError(f"clock start {self.clock_start} is not a 24-bit value")
        if self.initial_state not in INITIAL_STATES:
            raise ValueError(f"initial state {self.initial_state!r} is not one of {INITIAL_STATES}")
        if not 0.0 <= self.qt_inflight <= 1.0:
            raise ValueError(f"qt_inflight {self.qt_inflight} is not a probability")
        if not _SERIAL.fullmatch(self.serial):
            msg = f"serial {self.serial!r}: use 1-32 printable ASCII characters, no ';' or space"
            raise ValueError(msg)
        if self.firmware is not None:
            firmware_version(self.firmware)
        body = self.stale_command.split(";", 1)[0]
        req = parse_request(body[:2], body[2:], 13) if body[:2] in ("MD", "MS") else "0E"
        if isinstance(req, str):
            raise ValueError(f"stale command {self.stale_command!r} is not a valid MD/MS")


def firmware_version(text: str) -> tuple[int, ...]:
    """(3, 4, 3) for VV's ``3.4.03(17/Dec./2012)``, (0, 1, 5) for ``P.1.05(17/Apr./2009)``;
    a ``ValueError`` for anything else."""
    m = _FIRMWARE.fullmatch(text)
    if m is None:
        msg = f"firmware {text!r}: use MAJOR.MINOR.PATCH, e.g. 3.1.04(02/Aug./2007)"
        raise ValueError(msg)
    return tuple(int(n or 0) for n in m.groups())
