"""What the emulated scanner reports of each step beside the geometry: its intensity (ME,
GE), and how adjacent steps are merged (cluster). Pure NumPy, no state but a scan's cache.

The intensity model is shaped on the one real intensity scan we hold, a UTM-30LX's ME reply
(``tests/data/scip/utm30lx_aist_me_scan_status99.bin``; docs/scip.md §5.4): a plain surface
returns about 2900 at 0.5-1 m, falling slowly with range (median 2560 at 1-2 m, 2370 at
2-4 m, 1880 at 4-8 m) and lower again close in (1370 below 0.5 m).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import numpy.typing as npt

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

ERROR_CODES = 20  # values below this are error codes, never distances (docs/scip.md §7)
PEAK = 3000.0  # a plain surface, square to the beam, at 0.7-1 m
FALLOFF = 0.25  # beyond 1 m the intensity goes as range^-FALLOFF (fits 1.5..6 m within 10 %)
NEAR_M = 0.7  # closer than this it drops, to 45 % at 0.3 m
DARK = 0.25  # a dark surface's share of a plain one's intensity [unverified]
SPREAD = 0.05  # relative noise of one reading (σ) [unverified]
MAX_INTENSITY = (1 << 18) - 1  # what 3 SCIP characters hold
# Multi-echo (HD/HE/ND/NE; docs/scip.md §5.5): a beam's spot is wider than a step, so where the
# next step's surface is more than EDGE (relatively) farther, the spot's edge past it returns a
# later echo off that surface, at PARTIAL of the intensity that surface returns in full [model].
EDGE = 0.05
PARTIAL = 0.5
ECHOES = 3  # a step's echoes at most (urg_c's URG_MAX_ECHO)


def intensity(
    distance_m: FloatArray,
    dark: npt.NDArray[np.bool_],
    cos_incidence: FloatArray,
    rng: np.random.Generator | None = None,
) -> IntArray:
    """Each beam's intensity: the model above, times the surface's share (``dark``) and
    0.3 + 0.7·cos(incidence); 0 where nothing was hit [unverified: what a real device sends
    with an error code]. ``rng`` adds the reading's noise (None: exact)."""
    d = np.asarray(distance_m, dtype=np.float64)
    hit = np.isfinite(d) & (d > 0)
    r = np.where(hit, d, 1.0)
    near = np.clip(0.45 + 0.55 * (r - 0.3) / (NEAR_M - 0.3), 0.45, 1.0)
    level = PEAK * near * np.maximum(r, 1.0) ** -FALLOFF
    level *= np.where(dark, DARK, 1.0) * (0.3 + 0.7 * np.clip(cos_incidence, 0.0, 1.0))
    if rng is not None:
        level *= 1.0 + SPREAD * rng.standard_normal(d.shape)
    out: IntArray = np.where(hit, np.clip(np.rint(level), 0, MAX_INTENSITY), 0).astype(np.int64)
    return out


def intensity_of_values(values: IntArray, rng: np.random.Generator | None = None) -> IntArray:
    """The model from the distances alone (a plain surface square to the beam), for a range
    source that casts no rays (a replayed or scripted one)."""
    v = np.asarray(values, dtype=np.int64)
    metres = np.where(v >= ERROR_CODES, v / 1000.0, np.inf)
    return intensity(metres, np.zeros(v.shape, bool), np.ones(v.shape), rng)


def _picked(values: IntArray, cluster: int) -> IntArray:
    """The index of the step each group of ``cluster`` reports: its smallest valid distance,
    or, with none, its lowest error code. The last group may be short."""
    n, c = len(values), max(1, cluster)
    groups = -(-n // c)
    big = np.iinfo(np.int64).max
    padded = np.full(groups * c, big, dtype=np.int64)
    padded[:n] = values
    g = padded.reshape(groups, c)
    valid = np.where((g >= ERROR_CODES) & (g != big), g, big)
    codes = np.where(g < ERROR_CODES, g, big)
    rows = np.arange(groups)
    best = np.argmin(valid, axis=1)
    has_valid = valid[rows, best] != big
    out: IntArray = np.where(has_valid, best, np.argmin(codes, axis=1)) + rows * c
    return out


def merge_clusters(values: npt.ArrayLike, cluster: int) -> IntArray:
    """Merge groups of ``cluster`` adjacent steps as the device does: the minimum valid
    distance in each group, error codes ignored; a group of only errors gives its lowest code.
    The last group may be short."""
    v = np.asarray(values, dtype=np.int64)
    if max(1, cluster) == 1:
        return v.copy()
    out: IntArray = v[_picked(v, cluster)]
    return out


def merge_with_intensities(
    values: npt.ArrayLike, intensities: npt.ArrayLike, cluster: int
) -> tuple[IntArray, IntArray]:
    """:func:`merge_clusters`, each group's intensity the one of the step it reports
    [unverified: the spec does not say which]."""
    v = np.asarray(values, dtype=np.int64)
    i = np.asarray(intensities, dtype=np.int64)
    if max(1, cluster) == 1:
        return v.copy(), i.copy()
    picked = _picked(v, cluster)
    return v[picked], i[picked]


def multi_echo(values: IntArray, strengths: IntArray) -> tuple[IntArray, IntArray]:
    """Each step's echoes (steps × ECHOES; -1 none), in the order a device sends them, nearest
    first: the step's own (its MD value, so the first echo is what MD reports), then each
    neighbour's whose surface lies more than EDGE farther (the spot's edge past this one's),
    with PARTIAL of that neighbour's intensity. Error codes have no further echoes."""
    v = np.asarray(values, dtype=np.int64)
    i = np.asarray(strengths, dtype=np.int64)
    n = v.size
    out = np.full((n, ECHOES), -1, dtype=np.int64)
    power = np.zeros((n, ECHOES), dtype=np.int64)
    out[:, 0], power[:, 0] = v, i
    valid = v >= ERROR_CODES
    right = (slice(0, -1), slice(1, None))
    left = (slice(1, None), slice(0, -1))
    for col, (lo, hi) in ((1, right), (2, left)):
        there, strength = np.full(n, -1, np.int64), np.zeros(n, np.int64)
        there[lo], strength[lo] = v[hi], i[hi]
        here = valid & (there >= ERROR_CODES) & (there > v * (1 + EDGE))
        out[here, col] = there[here]
        power[here, col] = (strength[here] * PARTIAL).astype(np.int64)
    # nearest first among the further ones; a repeat of the same surface is one echo
    far = np.where(out[:, 1:] >= 0, out[:, 1:], np.iinfo(np.int64).max)
    order = np.argsort(far, axis=1, kind="stable")
    out[:, 1:] = np.take_along_axis(out[:, 1:], order, axis=1)
    power[:, 1:] = np.take_along_axis(power[:, 1:], order, axis=1)
    same = out[:, 2] == out[:, 1]
    out[same, 2], power[same, 2] = -1, 0
    return out, power


def for_request(
    raw: IntArray, strengths: IntArray | None, cut: slice, cluster: int, *, echoes: bool
) -> tuple[IntArray, IntArray | None]:
    """What a scan request gets of one scan: the steps ``cut``, merged by ``cluster``, with
    their intensities (None: not asked), and with ``echoes`` each step's (steps × ECHOES)."""
    if strengths is None:
        return merge_clusters(raw[cut], cluster), None
    values, power = merge_with_intensities(raw[cut], strengths[cut], cluster)
    return multi_echo(values, power) if echoes else (values, power)


class RangeSource(Protocol):
    """Anything that can produce one scan of raw device values (mm and error codes)."""

    def measure(self, t0: float, period: float, rng: np.random.Generator | None = None) -> IntArray:
        """Values for every step (0..steps-1) of the scan whose step 0 is at time ``t0``."""
        ...


class Sampler:
    """Each scan's values, and its intensities once asked, measured once per scan index ``k``:
    a GD and a stream in the same scan see the same values."""

    def __init__(self, source: RangeSource, noise: np.random.Generator | None) -> None:
        self.source = source
        self._noise = noise
        self._k: int | None = None
        self._values: IntArray = np.zeros(0, np.int64)
        self._intensities: IntArray | None = None

    def scan(
        self, k: int, t0: float, period: float, *, with_intensity: bool = False
    ) -> tuple[IntArray, IntArray | None]:
        """Scan ``k``'s values (step 0 at ``t0``) and, ``with_intensity``, its intensities:
        cast with its distances when the source casts rays (a :class:`.world.World`), else
        from the distances."""
        cast = getattr(self.source, "measure_intensity", None)
        if self._k != k:
            self._k, self._intensities = k, None
            if with_intensity and cast is not None:
                self._values, self._intensities = cast(t0, period, self._noise)
            else:
                self._values = self.source.measure(t0, period, self._noise)
        if with_intensity and self._intensities is None:
            self._intensities = intensity_of_values(self._values, self._noise)
        return self._values, self._intensities if with_intensity else None
