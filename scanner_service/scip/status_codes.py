"""What each SCIP 2.0 status code means, per command (URG-04LX spec tables)."""

from __future__ import annotations

import enum

# Error statuses any command can return.
COMMON: dict[str, str] = {
    "0A": "cannot build the reply",
    "0B": "buffer shortage, or the command repeats one already being handled",
    "0C": "parameters missing (type 1)",
    "0D": "undefined command (type 1)",
    "0E": "undefined command (type 2)",
    "0F": "parameters missing (type 2); on a UST: command not supported",
    "0G": "string longer than 16 characters",
    "0H": "invalid characters in the string",
    "0I": "firmware-update mode: only VV, II, RS and SCIP2.0 are accepted",
    "0L": "abnormal state (UST)",
    "0M": "unstable (UST)",
}

_SCAN_PARAMS: dict[str, str] = {
    "01": "start step is not numeric",
    "02": "end step is not numeric",
    "03": "cluster count is not numeric",
    "04": "end step out of range",
    "05": "end step is smaller than start step",
}

PER_COMMAND: dict[str, dict[str, str]] = {
    "BM": {"01": "laser malfunction", "02": "laser already on"},
    "TM": {
        "01": "invalid control code",
        "02": "already in time-adjust mode",
        "03": "already out of time-adjust mode",
        "04": "TM1 while not in time-adjust mode",
    },
    "SS": {
        "01": "bit rate is not numeric",
        "02": "invalid bit rate",
        "03": "already at that bit rate",
        "04": "not supported",
    },
    "CR": {
        "01": "invalid motor speed",
        "02": "motor speed out of range",
        "03": "already at that speed",
        "04": "not supported",
    },
    "HS": {"01": "invalid parameter", "02": "already in that mode", "03": "not supported"},
    "GD": {**_SCAN_PARAMS, "10": "laser is off"},
    "GS": {**_SCAN_PARAMS, "10": "laser is off"},
    "MD": {
        **_SCAN_PARAMS,
        "06": "scan interval is not numeric",
        "07": "number of scans is not numeric",
        "98": "resumed after the laser was confirmed normal",
    },
}
PER_COMMAND["MS"] = PER_COMMAND["MD"]
for _stream in ("ME", "ND", "NE"):  # with intensities, multi-echo (docs/scip.md §5.4, §5.5)
    PER_COMMAND[_stream] = PER_COMMAND["MD"]
for _single in ("GE", "HD", "HE"):
    PER_COMMAND[_single] = PER_COMMAND["GD"]

# Commands whose success status is 00; streams (MD/MS/ME, ND/NE) also send 99 with each scan.
SCAN_ATTACHED = "99"
STREAMS = ("M", "N")


def meaning(command: str, code: str) -> str:
    """Human-readable meaning of ``code`` as a reply to ``command``."""
    if code == "00":
        return "ok"
    if code == SCAN_ATTACHED and command.startswith(STREAMS):
        return "scan attached"
    specific = PER_COMMAND.get(command[:2], {})
    if code in specific:
        return specific[code]
    if code in COMMON:
        return COMMON[code]
    if len(code) == 2 and code.isdigit():
        n = int(code)
        if command.startswith(("G", "H", *STREAMS)) and 50 <= n <= 97:
            return "hardware trouble (laser, motor or other device fault)"
        if command.startswith(STREAMS) and 21 <= n <= 49:
            return "processing stopped to verify an error"
    return "unknown status"


def is_ok(command: str, code: str) -> bool:
    """Whether ``code`` is a success status for ``command``."""
    return code == "00" or (code == SCAN_ATTACHED and command.startswith(STREAMS))


class Outcome(enum.Enum):
    """What a reply to a mode command (CR, HS, SS, BM) means for the caller: only REFUSED is
    a mistake of the request; the others leave the device in a state it can scan in."""

    SET = "set"
    ALREADY = "already so"
    UNSUPPORTED = "not supported by this model or firmware"
    REFUSED = "refused"


# The status that says "already so", and those that say "not on this device", per command
# (URG-04LX spec; the real URG-04LX answers CR00 with 03, the UTM-30LX CR00 with 04).
_ALREADY = {"CR": "03", "HS": "02", "SS": "03", "BM": "02"}
_UNSUPPORTED = {"CR": "04", "HS": "03", "SS": "04"}
# Undefined command: a firmware older than the command (HS before 3.2.00) may say so instead;
# a UST says 0F, "command not supported" (hokuyolx's status table; docs/scip.md §10). The
# driver's mode commands are always well formed, so 0F's URG meaning cannot be theirs.
_UNDEFINED = frozenset({"0D", "0E", "0F"})


def outcome(command: str, code: str) -> Outcome:
    """The :class:`Outcome` of status ``code`` in reply to mode command ``command``."""
    name = command[:2]
    if code == "00":
        return Outcome.SET
    if _ALREADY.get(name) == code:
        return Outcome.ALREADY
    if _UNSUPPORTED.get(name) == code or code in _UNDEFINED:
        return Outcome.UNSUPPORTED
    return Outcome.REFUSED
