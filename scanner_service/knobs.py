"""What is asked of the device itself (:class:`Knobs`): the crop, HS, CR, and what each scan
carries beyond one distance a step (intensities, every echo), which picks the stream command:
MD, ME, ND or NE (docs/scip.md §5.2, §5.4, §5.5). No I/O here."""

from __future__ import annotations

import logging
from dataclasses import dataclass

from scanner_service.scip import commands
from scanner_service.scip.status_codes import Outcome

log = logging.getLogger(__name__)

# Which echo of a multi-echo step goes into a scan's ranges (``--echo``).
ECHO_CHOICES = ("first", "last", "strongest")
# Each extra, what a device without it lacks, and what streams instead.
_LACKS = {"intensity": "intensities (no ME)", "multi-echo": "multi-echo (no ND)"}
_INSTEAD = {"intensity": "distances only", "multi-echo": "one echo a step"}


@dataclass(frozen=True, slots=True)
class Knobs:
    """What is asked of the device itself. The crop (rad, scanner frame; None: the device's own
    end) picks the steps MD requests, so only those cross USB. ``high_sensitivity`` sends HS1
    or HS0 (None: left as it is); ``motor_speed`` sends CR with that level (None: no CR; RS has
    put the default speed back); ``intensity`` asks each step's intensity (ME), ``multi_echo``
    every echo of a step (ND; NE with both); ``echo`` which echo goes into the ranges, ``last``
    and ``strongest`` needing every echo and ``strongest`` the intensities too."""

    angle_min: float | None = None
    angle_max: float | None = None
    high_sensitivity: bool | None = None
    motor_speed: int | None = None
    intensity: bool = False
    multi_echo: bool = False
    echo: str = "first"

    def __post_init__(self) -> None:
        if self.echo not in ECHO_CHOICES:
            msg = f"echo {self.echo!r}: choose one of {', '.join(ECHO_CHOICES)}"
            raise ValueError(msg)

    @property
    def extras(self) -> dict[str, bool]:
        """What each scan is asked to carry beyond one distance a step: ``intensity`` and
        ``multi-echo``, each True when wanted (by its flag or by ``echo``)."""
        return {
            "intensity": self.intensity or self.echo == "strongest",
            "multi-echo": self.multi_echo or self.echo != "first",
        }

    def mode_commands(self) -> list[tuple[bytes, str]]:
        """The mode commands to send after each reset, with what each asks for in words."""
        out = []
        if self.high_sensitivity is not None:
            on = self.high_sensitivity
            out.append((commands.hs(on), f"high sensitivity {'on' if on else 'off'}"))
        if self.motor_speed is not None:
            out.append((commands.cr(self.motor_speed), f"motor speed level {self.motor_speed}"))
        return out


def stream_command(*, intensity: bool, multi_echo: bool) -> str:
    """The stream that carries what is granted: MD, ME (intensities), ND (every echo), NE."""
    return ("N" if multi_echo else "M") + ("E" if intensity else "D")


def grant(
    modes: dict[str, Outcome | None], what: str, has: bool, *, model: str = "", why: str = ""
) -> bool:
    """``has``, the device's answer for extra ``what`` (intensity, multi-echo), noted in
    ``modes``; when it turns to no, the one line that says why: ``why`` (a refusal), or that
    ``model`` lacks it."""
    if not has and modes.get(what) is not Outcome.UNSUPPORTED:
        reason = why or f"{model or 'this device'} has no {_LACKS[what]}"
        log.warning("--%s: %s; streaming %s", what, reason, _INSTEAD[what])
    modes[what] = Outcome.SET if has else Outcome.UNSUPPORTED
    return has
