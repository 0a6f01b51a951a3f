"""From a checked SCIP scan to the Scan v1 message: the one place device values become metres.

Values below DMIN are URG error codes, never distances. By default every code means the beam did
not come back (+inf, "no echo", as the original design treats them); ``no_echo_codes`` narrows
that set and the other codes become NaN (invalid, REP 117). The raw values always travel too.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from common.messages import DeviceInfo, Scan
from scanner_service.geometry import Geometry
from scanner_service.scip import ScanReply

ALL_CODES = frozenset(range(20))


def parse_codes(text: str) -> frozenset[int]:
    """``"0,6"`` → {0, 6}; ``"all"`` → every code 0..19; ``"none"`` → no code."""
    t = text.strip().lower()
    if t == "all":
        return ALL_CODES
    if t in ("", "none"):
        return frozenset()
    try:
        codes = frozenset(int(x) for x in t.split(","))
    except ValueError:
        msg = f"{text!r}: expected comma-separated error codes 0..19, 'all' or 'none'"
        raise ValueError(msg) from None
    bad = sorted(c for c in codes if not 0 <= c <= 19)
    if bad:
        msg = f"error codes {bad} are not 0..19"
        raise ValueError(msg)
    return codes


def to_ranges(
    raw: npt.NDArray[np.uint32], dmin: int, no_echo_codes: Iterable[int]
) -> npt.NDArray[np.float32]:
    ranges = raw.astype(np.float32)
    ranges *= np.float32(0.001)
    codes = raw < dmin
    if codes.any():
        ranges[codes] = _code_table(dmin, frozenset(no_echo_codes))[raw[codes]]
    return ranges


@functools.lru_cache(maxsize=8)
def _code_table(dmin: int, no_echo_codes: frozenset[int]) -> npt.NDArray[np.float32]:
    """What each error code becomes: +inf for no-echo codes, NaN for the rest."""
    lut = np.full(dmin, np.nan, dtype=np.float32)
    lut[[c for c in no_echo_codes if c < dmin]] = np.inf
    lut.flags.writeable = False
    return lut


def build_scan(
    reply: ScanReply,
    *,
    geometry: Geometry,
    seq: int,
    stamp_ns: int,
    device_ms: int,
    frame_id: str,
    skip: int,
    device: DeviceInfo,
    no_echo_codes: Iterable[int] = ALL_CODES,
    echo: str = "first",
) -> Scan:
    """The Scan v1 of ``reply``; a multi-echo reply's ``echo`` (first, last, strongest) goes
    into ``ranges``, and every echo into ``echo_ranges``."""
    g, codes = geometry, frozenset(no_echo_codes)
    values, strengths, echoes = reply.values, reply.intensities, _Echoes()
    if reply.echoes is not None:
        values, strengths, echoes = _echoes(reply, echo, g.dmin, codes)
    cluster = reply.cluster
    angles = g.angles(reply.start_step, values.size, cluster)
    # Step 0 is when the device clock was read; the first value is AMIN steps later.
    first_beam_ns = stamp_ns + int(reply.start_step * g.step_time * 1e9)
    return Scan(
        seq=seq,
        stamp_ns=first_beam_ns,
        device_stamp_ms=device_ms,
        frame_id=frame_id,
        angle_min=float(angles[0]) if angles.size else 0.0,
        angle_max=float(angles[-1]) if angles.size else 0.0,
        angle_increment=cluster * 2.0 * np.pi / g.ares,
        time_increment=cluster * g.step_time,
        scan_time=g.scan_period * (skip + 1),
        range_min=g.dmin / 1000.0,
        range_max=g.dmax / 1000.0,
        ranges=to_ranges(values, g.dmin, codes),
        angles=angles,
        raw=np.minimum(values, 0xFFFF).astype(np.uint16),
        device=device,
        intensities=_f32(strengths),
        echo_ranges=echoes.ranges,
        echo_intensities=echoes.intensities,
        echo=echoes.echo,
    )


def _f32(values: npt.NDArray[np.uint32] | None) -> npt.NDArray[np.float32]:
    """The device's intensities as Scan v1 carries them (float32, exact), or none."""
    return np.zeros(0, np.float32) if values is None else values.astype(np.float32)


@dataclass(frozen=True, slots=True)
class _Echoes:
    """Scan v1's multi-echo fields (none by default)."""

    ranges: npt.NDArray[np.float32] = field(default_factory=lambda: np.zeros(0, np.float32))
    intensities: npt.NDArray[np.float32] = field(default_factory=lambda: np.zeros(0, np.float32))
    echo: str = ""


def _echoes(
    reply: ScanReply, echo: str, dmin: int, codes: frozenset[int]
) -> tuple[npt.NDArray[np.uint32], npt.NDArray[np.uint32] | None, _Echoes]:
    """The chosen echo of each step (its value, its intensity) and every echo as Scan v1's
    fields: a further column's 0 is no echo (NaN), the first column always one."""
    table, power = reply.echoes, reply.echo_intensities
    assert table is not None
    present = table != 0
    present[:, 0] = True
    if echo == "last":
        pick = present.sum(axis=1) - 1
    elif echo == "strongest" and power is not None:
        pick = np.argmax(np.where(present, power.astype(np.int64), -1), axis=1)
    else:
        pick = np.zeros(len(table), dtype=np.int64)
    rows = np.arange(len(table))
    ranges = to_ranges(table.ravel(), dmin, codes).reshape(table.shape)
    fields = _Echoes(
        ranges=np.where(present, ranges, np.float32(np.nan)).astype(np.float32).ravel(),
        intensities=np.zeros(0, np.float32)
        if power is None
        else np.where(present, power, np.nan).astype(np.float32).ravel(),
        echo=echo,
    )
    return table[rows, pick], None if power is None else power[rows, pick], fields
