"""The mapper's odometry: recent samples, judged one by one, and the pose at any time.

Pure (no Zenoh, no clock: ``now_ns`` is passed in), so the tests can feed it any sequence; the
interpolation itself is common.trajectory's, which the emulator can drive a robot with.

A sample is *refused* (counted by kind, never used) when it cannot be the robot's pose now:

- ``odom_future``: stamped more than ``max_future_s`` ahead of now (a wrong clock);
- ``odom_old``: stamped more than ``max_age_s`` before now (a stalled or replayed source);
- ``odom_out_of_order``: not newer than the newest sample kept;
- ``odom_jump``: implying a speed above ``max_speed`` or a turn rate above ``max_turn_rate``
  since the newest sample, or carrying such a twist. Samples that agree with each other but
  not with the track are a reset of the odometry (a robot re-initialised, a relocalisation)
  once they span :func:`reset_span` with no sample of the track among them: the track restarts
  from them (counted as ``odom_reset``). A second publisher's own plausible track, interleaved
  with the real one, never spans it (each real sample breaks its chain), so it never takes
  the pose over: its samples stay jumps;
- ``odom_other_source``: from another source (frame names ``frame_id``, ``child_frame_id``)
  than the one held. One source at a time: the first whose sample is kept; another takes over
  only once the held one has been silent for ``source_silent_s`` (a base restarted under other
  names), and then it starts a track as the first did (counted in ``source_changes``). A frame
  change alone never resets the track.

Poses between samples are interpolated (x, y linearly, yaw on the shortest arc); past the
newest sample they are extrapolated from its twist (or, without one, from the last two samples)
for at most ``extrapolate_s``; earlier than the oldest sample or later than that: no pose.

How far is honest (:meth:`OdometryBuffer.horizon_s`, docs/mapper.md, On a moving robot): the
odometry's own rate says how long the next sample may take, so the horizon is
HORIZON_INTERVALS times the longest interval between the samples kept (the last KEEP_S), at
least the scanner's period, at most MAX_HORIZON_S, and never so long that the newest velocity
would carry the pose more than MAX_CARRY_M or turn it more than MAX_CARRY_RAD.
:meth:`OdometryBuffer.locate` says how a scan's times were placed: interpolated, extrapolated,
or held (at the nearest sample's pose, with the cause).
"""

from __future__ import annotations

import collections
import itertools
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from common.odometry import Odometry
from common.pose import Pose
from common.trajectory import F64, Track, interpolate, wrap

__all__ = [
    "HORIZON_INTERVALS",
    "MAX_CARRY_M",
    "MAX_CARRY_RAD",
    "MAX_HORIZON_S",
    "Located",
    "OdometryBuffer",
    "Placement",
]

MAX_SPEED = 10.0  # m/s: what no robot needing a 12 m local map drives
MAX_TURN_RATE = 20.0  # rad/s (about 3 turns a second)
MAX_FUTURE_S = 0.5
MAX_AGE_S = 5.0
KEEP_S = 2.0  # how much history a lookup can reach back
SOURCE_SILENT_S = 1.0  # the held source's silence before another may take over (10 periods)
MIN_RESET_SPAN_S = 0.2  # a reset's samples span at least this, and two of the track's periods
_MAX_SAMPLES = 4096  # at most, whatever the rate (2 s at 2 kHz)
# The extrapolation horizon (docs/mapper.md says why each): the next sample may come this many
# of the longest recent intervals late...
HORIZON_INTERVALS = 1.5
MAX_HORIZON_S = 0.5  # ...but the odometry carries the pose no further than this...
MAX_CARRY_M = 0.5  # ...nor further than the newest velocity moves it this far...
MAX_CARRY_RAD = math.pi / 4  # ...or turns it this much

Placement = Literal["interpolated", "extrapolated", "held", "unplaced"]


@dataclass(frozen=True, slots=True)
class Located:
    """How a scan's times were placed: ``poses`` at each time (interpolated: all between the
    oldest and the newest sample; extrapolated: some past the newest, within ``horizon_s``),
    or, held, None and the ``held`` pose (the nearest sample's) with its ``cause``:
    ``before_odometry`` (a time before the oldest sample kept), ``stale_odometry`` (past the
    horizon), ``no_velocity`` (past the newest sample, with no velocity to carry it)."""

    placement: Placement
    poses: tuple[F64, F64, F64] | None
    held: Pose | None
    horizon_s: float
    cause: str = ""


class OdometryBuffer:
    """Recent odometry samples of one source; not thread-safe (the service holds a lock)."""

    def __init__(
        self,
        *,
        max_speed: float = MAX_SPEED,
        max_turn_rate: float = MAX_TURN_RATE,
        max_future_s: float = MAX_FUTURE_S,
        max_age_s: float = MAX_AGE_S,
        keep_s: float = KEEP_S,
        source_silent_s: float = SOURCE_SILENT_S,
    ) -> None:
        self.max_speed = max_speed
        self.max_turn_rate = max_turn_rate
        self.max_future_ns = int(max_future_s * 1e9)
        self.max_age_ns = int(max_age_s * 1e9)
        self.keep_ns = int(keep_s * 1e9)
        self.source_silent_ns = int(source_silent_s * 1e9)
        # (stamp ns, x, y, unwrapped yaw, world-frame velocity or None)
        self._samples: collections.deque[
            tuple[int, float, float, float, tuple[float, float, float] | None]
        ] = collections.deque(maxlen=_MAX_SAMPLES)
        # samples that agree with each other and not with the track: a reset, once they span
        # reset_span with none of the track's among them
        self._chain: list[Odometry] = []
        self._track: Track | None = None
        self.frame_id = ""
        self.source: tuple[str, str] | None = None  # (frame_id, child_frame_id) held
        self._last_kept_ns = 0  # when the held source's last sample was kept (now_ns)
        self.used = 0
        self.resets = 0
        self.source_changes = 0

    def __len__(self) -> int:
        return len(self._samples)

    @property
    def newest_ns(self) -> int | None:
        return self._samples[-1][0] if self._samples else None

    def add(self, odom: Odometry, now_ns: int) -> str | None:
        """Take one sample; return the kind it was refused for, or None if it was kept."""
        if odom.stamp_ns > now_ns + self.max_future_ns:
            return "odom_future"
        if odom.stamp_ns < now_ns - self.max_age_ns:
            return "odom_old"
        if odom.has_twist and not self._plausible_twist(odom):
            return "odom_jump"
        source = (odom.frame_id, odom.child_frame_id)
        if self.source is not None and source != self.source:
            if now_ns - self._last_kept_ns <= self.source_silent_ns:
                return "odom_other_source"  # one source at a time (see the module docstring)
            self._restart()  # the held one went silent: this one starts afresh
            self._chain = []
            self.source_changes += 1
        if self._samples:
            last = self._samples[-1]
            if odom.stamp_ns <= last[0]:
                return "odom_out_of_order"
            if not self._consistent(last[0], last[1], last[2], last[3], odom):
                chain = self._chain
                if chain and chain[-1].stamp_ns < odom.stamp_ns and self._agrees(chain[-1], odom):
                    chain.append(odom)
                else:
                    self._chain = chain = [odom]
                if chain[-1].stamp_ns - chain[0].stamp_ns < self.reset_span_ns():
                    return "odom_jump"
                self._restart()  # they agree, alone, long enough: the odometry was reset
                self.resets += 1
                for c in chain[:-1]:
                    self._append(c)
        self._chain = []  # the track goes on: what disagreed with it was no reset
        self.source = source
        self._last_kept_ns = now_ns
        self._append(odom)
        self.used += 1
        return None

    def reset_span_ns(self) -> int:
        """How long samples that disagree with the track must agree among themselves, alone,
        to be a reset: two of the track's periods (its median spacing), at least
        MIN_RESET_SPAN_S."""
        recent = list(itertools.islice(reversed(self._samples), 9))
        gaps = sorted(a[0] - b[0] for a, b in itertools.pairwise(recent))
        period = gaps[len(gaps) // 2] if gaps else 0
        return max(int(MIN_RESET_SPAN_S * 1e9), 2 * period)

    def _agrees(self, a: Odometry, b: Odometry) -> bool:
        return self._consistent(a.stamp_ns, a.x, a.y, a.yaw, b)

    def _plausible_twist(self, odom: Odometry) -> bool:
        assert odom.vx is not None and odom.vy is not None and odom.wz is not None
        speed_ok = math.hypot(odom.vx, odom.vy) <= self.max_speed
        return speed_ok and abs(odom.wz) <= self.max_turn_rate

    def _consistent(self, t_ns: int, x: float, y: float, yaw: float, odom: Odometry) -> bool:
        dt = (odom.stamp_ns - t_ns) * 1e-9
        if dt <= 0:
            return False
        speed = math.hypot(odom.x - x, odom.y - y) / dt
        turn = abs(wrap(odom.yaw - yaw)) / dt
        return speed <= self.max_speed and turn <= self.max_turn_rate

    def _restart(self) -> None:
        self._samples.clear()
        self._track = None

    def _append(self, odom: Odometry) -> None:
        yaw = odom.yaw
        if self._samples:
            prev = self._samples[-1][3]
            yaw = prev + wrap(odom.yaw - prev)
        velocity = None
        if odom.has_twist:
            assert odom.vx is not None and odom.vy is not None and odom.wz is not None
            c, s = math.cos(odom.yaw), math.sin(odom.yaw)
            velocity = (c * odom.vx - s * odom.vy, s * odom.vx + c * odom.vy, odom.wz)
        elif self._samples:
            t, x, y, w, _ = self._samples[-1]
            dt = (odom.stamp_ns - t) * 1e-9
            velocity = ((odom.x - x) / dt, (odom.y - y) / dt, (yaw - w) / dt)
        self.frame_id = odom.frame_id
        self._samples.append((odom.stamp_ns, odom.x, odom.y, yaw, velocity))
        while self._samples[0][0] < odom.stamp_ns - self.keep_ns:
            self._samples.popleft()
        self._track = None

    def track(self) -> Track | None:
        """The samples as arrays (None without any), rebuilt only after a change."""
        if self._track is None and self._samples:
            s = self._samples
            t0 = s[-1][0]
            self._track = Track(
                t0_ns=t0,
                t=np.array([(p[0] - t0) * 1e-9 for p in s]),
                x=np.array([p[1] for p in s]),
                y=np.array([p[2] for p in s]),
                yaw=np.array([p[3] for p in s]),
                velocity=s[-1][4],
            )
        return self._track

    def poses(
        self, base_ns: int, offsets_s: F64, extrapolate_s: float
    ) -> tuple[F64, F64, F64] | None:
        """The poses at ``base_ns + offsets_s``, or None (see :func:`interpolate`)."""
        track = self.track()
        return None if track is None else interpolate(track, base_ns, offsets_s, extrapolate_s)

    def horizon_s(self, floor_s: float) -> float:
        """How far past the newest sample its pose may be carried (0 without samples): the
        next sample may be HORIZON_INTERVALS of the longest interval between the samples
        kept away (at least ``floor_s``, the scanner's period, which is what a scan's sweep
        and delivery need of fast odometry), never more than MAX_HORIZON_S, and never so far
        that the newest velocity moves the pose more than MAX_CARRY_M or turns it more than
        MAX_CARRY_RAD (a robot that stopped at the newest sample is then placed that far off
        at most)."""
        track = self.track()
        if track is None:
            return 0.0
        longest = float(np.diff(track.t).max()) if track.t.size > 1 else 0.0
        horizon = min(MAX_HORIZON_S, max(floor_s, HORIZON_INTERVALS * longest))
        if track.velocity is not None:
            vx, vy, wz = track.velocity
            if (speed := math.hypot(vx, vy)) > 0:
                horizon = min(horizon, MAX_CARRY_M / speed)
            if (turn := abs(wz)) > 0:
                horizon = min(horizon, MAX_CARRY_RAD / turn)
        return horizon

    def locate(self, base_ns: int, offsets_s: F64, floor_s: float) -> Located | None:
        """The poses at ``base_ns + offsets_s`` by the horizon (:meth:`horizon_s` of
        ``floor_s``), or the pose they are held at and why; None without any sample."""
        track = self.track()
        if track is None:
            return None
        horizon = self.horizon_s(floor_s)
        t = (base_ns - track.t0_ns) * 1e-9 + np.asarray(offsets_s, dtype=np.float64)
        if t.size and float(t.min()) < track.t[0]:
            first = Pose(float(track.x[0]), float(track.y[0]), float(track.yaw[0]))
            return Located("held", None, first, horizon, "before_odometry")
        newest = Pose(float(track.x[-1]), float(track.y[-1]), float(track.yaw[-1]))
        ahead = float(t.max()) - float(track.t[-1]) if t.size else 0.0
        if ahead > horizon:
            return Located("held", None, newest, horizon, "stale_odometry")
        if ahead > 0 and track.velocity is None:
            return Located("held", None, newest, horizon, "no_velocity")
        if (poses := interpolate(track, base_ns, offsets_s, horizon)) is None:
            return Located("held", None, newest, horizon, "stale_odometry")  # (rounding)
        return Located("extrapolated" if ahead > 0 else "interpolated", poses, None, horizon)
