"""``localmap replay``: a recording's scans back on Zenoh at the recorded pace, so a mapper (or
the viewer, or RViz through the bridge) runs on it as on a live scanner.

Each recorded ``sensor_msgs/msg/LaserScan`` goes out as a Scan v1 on ``<prefix>/scan`` and, as
recorded, on the bridge key (``scan`` or ``NS/scan``). A LaserScan has no ``angles`` array and no
raw device values, so the Scan's ``angles`` are rebuilt as ``angle_min + i · angle_increment``
(exactly the scanner's own, see :func:`common.ros2.conversions.beam_angles`) and ``raw`` is
empty; its seq counts the replayed scans. With grids on, each ``nav_msgs/msg/OccupancyGrid``
goes out as a Grid v1 on ``<prefix>/grid`` and on ``local_map`` (cached for late joiners, as
the mapper does); an OccupancyGrid does not say which cell value means what, so the cell values
are a preset. A recorded costmap (``/local_costmap``) goes out with the grids, as a Grid v1 on
``<prefix>/costmap`` (nav2's published values; the seq of the grid of the same stamp) and on
``local_costmap``. A recorded ``/tf_static`` goes out as it is on ``tf_static`` (latched), unless
ROS 2 output is off.

Timing follows the messages' ``log_time`` (when the recorder received them), divided by
``rate``, which lies in :data:`RATES` (1/1000 to 1000 times the recorded pace). A replay that
falls behind (a slow disk, a loaded machine) never catches up in a burst: its clock slips by the
delay, so no two messages go out closer together than they were recorded (at ``rate``), and a
mapper's scan-rate ceiling is never tripped by a replay of a scanner that kept under it; the
total slip is :attr:`Player.behind_s`, and the closing line says it. A message whose
``log_time`` is more than :data:`MAX_SPAN_S` (30 days) after the first one's cannot be scheduled
(the longest wait is then 30 days x 1000, well within what a timer holds): the pass stops there
with a :class:`ScheduleError`, as at damage, and what came before has been played.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import zenoh
import zenoh.ext

from common.keys import MAX_SCANNERS, Keys, scanner_name
from common.messages import COSTMAP_VALUES, CellValues, Grid, Scan, encode_grid, encode_scan
from common.pubsub import latched_publisher
from common.ratelimit import RateLimitedLog
from common.ros2.cdr import CdrError, decode_laser_scan, decode_occupancy_grid, decode_tf_message
from common.ros2.conversions import grid_from_occupancy_grid, scan_from_laser_scan
from common.ros2.keys import CDR, Ros2Keys
from common.ros2.messages import LASER_SCAN, OCCUPANCY_GRID, TF_MESSAGE
from common.settings import InvalidValue, positive
from localmap.record.bag import COSTMAP_TOPIC, GRID_TOPIC, SCAN_TOPIC, TF_STATIC_TOPIC, BagMessage
from localmap.scanner_slots import ScannerSlots

__all__ = ["MAX_SPAN_S", "RATES", "Pace", "PlayOptions", "Player", "ScheduleError", "rate_factor"]

log = logging.getLogger("localmap.replay")
_PAIRED = 64  # recent grid stamps kept for pairing costmaps with their grids

RATES = (1e-3, 1e3)  # the speed factors a replay takes: a scan a 100 s, or 10 kHz at most
MAX_SPAN_S = 30 * 86400  # recorded time after the first message a replay schedules


def rate_factor(text: str) -> float:
    """A ``--rate``: a number in :data:`RATES` (InvalidValue, a ValueError, otherwise)."""
    v = positive(text)
    low, high = RATES
    if not low <= v <= high:
        msg = f"{text} is outside {low:g} to {high:g}"
        raise InvalidValue(msg)
    return v


class Pace:
    """When each message of a pass goes out: at its ``log_time`` after the first one's, divided
    by ``rate``; a message found late slips the clock by its delay instead of going out in a
    burst with the next ones (see the module docstring). No clock read: the caller says when
    it asks."""

    def __init__(self, rate: float) -> None:
        self.rate = rate
        self.behind_s = 0.0  # the clock's slip so far
        self._first: int | None = None
        self._t0 = 0.0

    def span_s(self, log_time_ns: int) -> float:
        """Recorded seconds from the pass's first message (0 for the first)."""
        return 0.0 if self._first is None else (log_time_ns - self._first) / 1e9

    def wait_s(self, log_time_ns: int, now: float) -> float:
        """How long to wait at ``now`` (s, monotonic) before sending the message logged at
        ``log_time_ns``: 0 if it is due or late (and then the clock slips by the lateness)."""
        if self._first is None:
            self._first, self._t0 = log_time_ns, now
        delay = self._t0 + self.span_s(log_time_ns) / self.rate - now
        if delay >= 0:
            return delay
        self._t0 -= delay
        self.behind_s -= delay
        return 0.0


class ScheduleError(ValueError):
    """A message whose time cannot be scheduled (see the module docstring)."""

    def __init__(self, reason: str, *, messages: int) -> None:
        super().__init__(reason)
        self.reason = reason
        self.messages = messages  # how many messages were played before it


@dataclass(frozen=True, slots=True)
class PlayOptions:
    rate: float = 1.0
    grids: bool = False
    ros2: bool = True
    ros2_namespace: str = ""
    scan_topic: str = SCAN_TOPIC
    grid_topic: str = GRID_TOPIC
    values: CellValues = field(default_factory=CellValues)


class _Topics(frozenset[str]):
    """A set of topics that also holds every ``SCANS/NAME`` under its scan topic."""

    scans: str

    def __new__(cls, names: Iterable[str], *, scans: str) -> _Topics:
        self = super().__new__(cls, names)
        self.scans = scans
        return self

    def __contains__(self, topic: object) -> bool:
        named = isinstance(topic, str) and topic.startswith(self.scans + "/")
        return named or super().__contains__(topic)


class Player:
    """Publishes recorded messages; :meth:`play` one pass, as often as the caller likes."""

    def __init__(self, session: zenoh.Session, keys: Keys, options: PlayOptions) -> None:
        rate_factor(repr(options.rate))
        self.keys = keys
        self.options = options
        self.ros2 = Ros2Keys(options.ros2_namespace) if options.ros2 else None
        self._session = session
        self._pubs: dict[str, Any] = {}
        self._rl = RateLimitedLog(log)
        self.sent: Counter[str] = Counter()
        self.behind_s = 0.0  # how far the replay's clock slipped behind the recording's pace
        self.skipped: Counter[str] = Counter()
        self._scan_seqs: Counter[str] = Counter()  # each scanner counts its own (as live)
        # Named scanners' publishers, by the live consumers' rule on the recorded clock: at
        # most MAX_SCANNERS at a time, each undeclared after IDLE_S of recorded time without a
        # scan, so a recording in which names came and went replays every one of them.
        self._log_s = 0.0
        self._slots = ScannerSlots(clock=lambda: self._log_s)
        self._grid_seq = 0
        # stamp → seq of the grids replayed lately: a costmap takes its grid's seq. One
        # recorded before its grid waits for it (at most _PAIRED of them; the rest, and those
        # left at the end of a pass, go out with the next grid's seq).
        self._grid_seqs: collections.OrderedDict[int, int] = collections.OrderedDict()
        self._held: collections.OrderedDict[int, BagMessage] = collections.OrderedDict()

    @property
    def topics(self) -> _Topics:
        """The recorded topics played: the scans (named scanners' ``SCAN/NAME`` too), the grids
        with ``grids``, and the static transform unless ROS 2 output is off."""
        o = self.options
        tf = (TF_STATIC_TOPIC,) if self.ros2 is not None else ()
        grids = (o.grid_topic, COSTMAP_TOPIC) if o.grids else ()
        names = (o.scan_topic, *grids, *tf)
        return _Topics(names, scans=o.scan_topic)

    @property
    def keys_out(self) -> list[str]:
        """Every key this player publishes on."""
        out = [self.keys.scan]
        if self.ros2 is not None:
            out.append(self.ros2.scan)
        if self.options.grids:
            out += [self.keys.grid, self.keys.costmap]
            if self.ros2 is not None:
                out += [self.ros2.local_map, self.ros2.local_costmap]
        if self.ros2 is not None:
            out.append(self.ros2.tf_static)
        return out

    def _publisher(self, key: str, encoding: str, schema: str = "") -> Any:
        # A replay is paced by the file, not by a sensor: a congested link delays it rather
        # than losing messages (the live services drop instead, to stay current).
        enc = zenoh.Encoding(encoding).with_schema(schema) if schema else zenoh.Encoding(encoding)
        return self._session.declare_publisher(
            key, encoding=enc, express=True, congestion_control=zenoh.CongestionControl.BLOCK
        )

    def open(self) -> None:
        s = self._session
        block = zenoh.CongestionControl.BLOCK

        self._pubs["scan"] = self._publisher(self.keys.scan, Scan.ENCODING)
        if self.ros2 is not None:
            self._pubs["scan_cdr"] = self._publisher(self.ros2.scan, CDR, LASER_SCAN)
        if self.options.grids:
            self._pubs["grid"] = self._publisher(self.keys.grid, Grid.ENCODING)
            self._pubs["costmap"] = self._publisher(self.keys.costmap, Grid.ENCODING)
            if self.ros2 is not None:
                for kind, key in (
                    ("grid", self.ros2.local_map),
                    ("costmap", self.ros2.local_costmap),
                ):
                    self._pubs[f"{kind}_cdr"] = latched_publisher(
                        s,
                        key,
                        zenoh.Encoding(CDR).with_schema(OCCUPANCY_GRID),
                        congestion_control=block,
                    )

    def _scan_publishers(self, name: str) -> tuple[Any, Any]:
        """(msgpack, CDR or None) publishers of scanner ``name``'s scans: the unnamed one's are
        declared by :meth:`open`, a named one's on its first scan (on ``<prefix>/scan/NAME``
        and the bridge key ``scan/NAME``), undeclared once idle (see ``_slots``). ValueError for
        a name no scanner could have, or one past MAX_SCANNERS at once."""
        if not name:
            return self._pubs["scan"], self._pubs.get("scan_cdr")
        kind = f"scan:{scanner_name(name)}"
        for gone in self._slots.expired():
            for pub in [self._pubs.pop(f"scan:{gone}{cdr}", None) for cdr in ("", "_cdr")]:
                if pub is not None:
                    pub.undeclare()
        if not self._slots.take(name):
            msg = f"more than {MAX_SCANNERS} named scanners at once in the recording"
            raise ValueError(msg)
        if kind not in self._pubs:
            self._pubs[kind] = self._publisher(self.keys.scan_of(name), Scan.ENCODING)
            if self.ros2 is not None:
                self._pubs[f"{kind}_cdr"] = self._publisher(
                    self.ros2.scan_of(name), CDR, LASER_SCAN
                )
        return self._pubs[kind], self._pubs.get(f"{kind}_cdr")

    def _publish_tf(self, m: BagMessage) -> int:
        """A recorded static transform, as it is, on the bridge key (latched, like the
        mapper's)."""
        try:
            decode_tf_message(m.data)
        except CdrError as e:
            self.skipped["tf_static"] += 1
            self._rl.log("tf", logging.WARNING, "skipped a recorded transform: %s", e)
            return 0
        if "tf_cdr" not in self._pubs:
            assert self.ros2 is not None
            self._pubs["tf_cdr"] = latched_publisher(
                self._session, self.ros2.tf_static, zenoh.Encoding(CDR).with_schema(TF_MESSAGE)
            )
        self._pubs["tf_cdr"].put(m.data)
        self.sent["tf_static"] += 1
        return 1

    def wait_for_subscriber(self, stop: threading.Event) -> bool:
        """Block until something subscribes to ``<prefix>/scan`` (True), or ``stop`` is set."""
        matched = threading.Event()
        pub = self._pubs["scan"]

        def on_matching(status: Any) -> None:
            if status.matching:
                matched.set()

        listener = pub.declare_matching_listener(on_matching)
        try:
            if pub.matching_status.matching:
                return True
            while not stop.is_set():
                if matched.wait(0.1):
                    return True
            return False
        finally:
            listener.undeclare()

    def close(self) -> None:
        for pub in self._pubs.values():
            try:
                pub.undeclare()
            except Exception:
                log.debug("undeclare failed", exc_info=True)
        self._pubs.clear()

    def play(self, messages: Iterable[BagMessage], stop: threading.Event) -> int:
        """One pass at the recorded pace; how many messages were published. Returns early
        (with what was sent so far) once ``stop`` is set; raises :class:`ScheduleError` at a
        message more than :data:`MAX_SPAN_S` after the first."""
        pace = Pace(self.options.rate)
        sent = 0
        for m in messages:
            if stop.is_set():
                break
            if m.topic not in self.topics:
                continue
            span = pace.span_s(m.log_time_ns)
            if span > MAX_SPAN_S:
                reason = (
                    f"a message's log_time {m.log_time_ns} ns is {span:.3g} s after the first "
                    f"one's, more than the {MAX_SPAN_S // 86400} days a replay schedules"
                )
                raise ScheduleError(reason, messages=sent)
            delay = pace.wait_s(m.log_time_ns, time.monotonic())
            self.behind_s = pace.behind_s
            if delay > 0 and stop.wait(delay):
                break
            sent += self._publish(m)
        while self._held:  # costmaps whose grid never came
            sent += self._publish(self._held.popitem(last=False)[1], hold=False)
        return sent

    def _grid_payload(self, kind: str, m: BagMessage, hold: bool) -> bytes | None:
        """A recorded grid (or costmap) as a Grid v1; a costmap takes the seq of the grid of
        its stamp (the mapper's pairing) and nav2's published values, or (None) is held until
        that grid has gone out."""
        msg = decode_occupancy_grid(m.data)
        stamp = msg.header.stamp.ns
        if kind == "costmap":
            if hold and stamp not in self._grid_seqs:
                self._held[stamp] = m
                return None
            seq = self._grid_seqs.get(stamp, self._grid_seq)
            return encode_grid(grid_from_occupancy_grid(msg, seq=seq, values=COSTMAP_VALUES))
        grid = grid_from_occupancy_grid(msg, seq=self._grid_seq, values=self.options.values)
        self._grid_seqs[stamp] = grid.seq
        while len(self._grid_seqs) > _PAIRED:
            self._grid_seqs.popitem(last=False)
        return encode_grid(grid)

    def _release(self, stamp: int) -> int:
        """The held costmap of the grid just replayed (if any), and the oldest ones past the
        bound; how many went out."""
        out = [self._held.pop(stamp)] if stamp in self._held else []
        while len(self._held) > _PAIRED:
            out.append(self._held.popitem(last=False)[1])
        return sum(self._publish(m, hold=False) for m in out)

    def _publish(self, m: BagMessage, *, hold: bool = True) -> int:
        if m.topic == TF_STATIC_TOPIC:
            return self._publish_tf(m)
        scans = self.options.scan_topic
        is_scan = m.topic == scans or m.topic.startswith(scans + "/")
        want = LASER_SCAN if is_scan else OCCUPANCY_GRID
        kind = "scan" if is_scan else ("costmap" if m.topic == COSTMAP_TOPIC else "grid")
        name = m.topic[len(scans) + 1 :] if is_scan and m.topic != scans else ""
        self._log_s = m.log_time_ns / 1e9
        try:
            if m.encoding != "cdr" or m.type_name not in ("", want):
                detail = f"{m.type_name or 'no schema'} in {m.encoding!r}, not {want} in 'cdr'"
                raise ValueError(detail)
            if is_scan:
                seq = self._scan_seqs[name]
                scan = scan_from_laser_scan(decode_laser_scan(m.data), seq=seq)
                payload = encode_scan(scan)
                out = self._scan_publishers(name)  # once the scan is known good
            else:
                held = self._grid_payload(kind, m, hold)
                if held is None:
                    return 0  # (a costmap waiting for its grid)
                payload = held
        except (CdrError, ValueError) as e:
            self.skipped[kind] += 1
            self._rl.log(kind, logging.WARNING, "skipped a recorded %s on %s: %s", kind, m.topic, e)
            return 0
        msgpack_pub, cdr = out if is_scan else (self._pubs[kind], self._pubs.get(f"{kind}_cdr"))
        msgpack_pub.put(payload)
        if cdr is not None:
            cdr.put(m.data)  # the recorded CDR bytes, as they are
        if is_scan:
            self._scan_seqs[name] += 1
        self.sent[kind] += 1
        if kind == "grid":
            self._grid_seq += 1
            return 1 + self._release(_cdr_stamp(m.data))
        return 1


def _cdr_stamp(data: bytes) -> int:
    """The header stamp (ns) of a little-endian CDR message that starts with a Header (after
    the 4-byte encapsulation): sec int32, nanosec uint32."""
    sec = int.from_bytes(data[4:8], "little", signed=True)
    return sec * 1_000_000_000 + int.from_bytes(data[8:12], "little")
