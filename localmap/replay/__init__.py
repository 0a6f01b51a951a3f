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

A recording with odometry (``nav_msgs/msg/Odometry`` on ``/odom``, or ``odom_topic``) puts it
back as Odometry v1 on ``<prefix>/odom`` (and, as recorded, on the bridge key ``odom``), in
``log_time`` order with the scans, on the same :class:`Pace`. The mapper judges odometry against
its own clock (a sample stamped more than 5 s ago is refused as ``odom_old``), so with odometry
every stamp moves onto the replay's clock (:class:`Clock`): a message recorded at ``stamp``
goes out stamped ``w0 + (stamp - l0) / rate``, where ``l0`` is the pass's first ``log_time``
and ``w0`` the UNIX time it went out. At ``rate`` 1 that is one offset for the whole pass, so
every interval between a scan and an odometry sample is as recorded and the mapper places each
beam exactly where it was placed live. At another rate the recording's time is scaled: scans'
``time_increment`` and ``scan_time`` divided by ``rate``, odometry's twist multiplied by it, so
the robot takes the recorded path at each recorded stamp, ``rate`` times as fast. Without
odometry the stamps are the recorded ones.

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
import dataclasses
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
from common.odometry import Odometry, encode_odometry
from common.pubsub import latched_publisher
from common.ratelimit import RateLimitedLog
from common.ros2.cdr import (
    CdrError,
    decode_laser_scan,
    decode_occupancy_grid,
    decode_odometry,
    decode_tf_message,
    encode_laser_scan,
    encode_occupancy_grid,
)
from common.ros2.cdr import encode_odometry as encode_ros_odometry
from common.ros2.conversions import (
    grid_from_occupancy_grid,
    laser_scan_from_scan,
    odometry_from_ros,
    scan_from_laser_scan,
)
from common.ros2.keys import CDR, Ros2Keys
from common.ros2.messages import LASER_SCAN, OCCUPANCY_GRID, ODOMETRY, TF_MESSAGE, Time
from common.settings import InvalidValue, positive
from localmap.record.bag import (
    COSTMAP_TOPIC,
    GRID_TOPIC,
    ODOM_TOPIC,
    SCAN_TOPIC,
    TF_STATIC_TOPIC,
    BagMessage,
)
from localmap.scanner_slots import ScannerSlots

__all__ = [
    "MAX_SPAN_S",
    "RATES",
    "Clock",
    "Pace",
    "PlayOptions",
    "Player",
    "ScheduleError",
    "rate_factor",
]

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


class Clock:
    """A pass's stamps on the replay's clock (see the module docstring): ``w0 + (stamp - l0) /
    rate``, ``l0`` the first ``log_time`` of the pass and ``w0`` the UNIX time (ns) its first
    message went out, both given by the caller (:meth:`start`). No clock read."""

    def __init__(self, rate: float) -> None:
        self.rate = rate
        self.started = False
        self._w0 = self._l0 = 0

    def start(self, first_log_ns: int, unix_ns: int) -> None:
        self._l0, self._w0, self.started = first_log_ns, unix_ns, True

    @property
    def offset_ns(self) -> int:
        """What is added to a stamp at rate 1 (``w0 - l0``)."""
        return self._w0 - self._l0

    def stamp(self, recorded_ns: int) -> int:
        if self.rate == 1.0:  # one integer offset: every interval exactly as recorded
            return recorded_ns + self.offset_ns
        return self._w0 + round((recorded_ns - self._l0) / self.rate)

    def scan(self, scan: Scan) -> Scan:
        """A scan restamped, its timing scaled by the rate."""
        if self.rate == 1.0:
            return dataclasses.replace(scan, stamp_ns=self.stamp(scan.stamp_ns))
        return dataclasses.replace(
            scan,
            stamp_ns=self.stamp(scan.stamp_ns),
            time_increment=scan.time_increment / self.rate,
            scan_time=scan.scan_time / self.rate,
        )

    def odometry(self, odom: Odometry) -> Odometry:
        """A sample restamped, its twist scaled by the rate (the same path, that much faster)."""
        r = self.rate

        def scaled(v: float | None) -> float | None:
            return None if v is None else v * r

        return dataclasses.replace(
            odom,
            stamp_ns=self.stamp(odom.stamp_ns),
            vx=scaled(odom.vx),
            vy=scaled(odom.vy),
            wz=scaled(odom.wz),
        )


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
    odom_topic: str = ODOM_TOPIC
    # the recording holds odometry: replay it, with every stamp on the replay's clock (Clock)
    odometry: bool = False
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
        self._clock: Clock | None = None  # this pass's, when odometry is replayed

    @property
    def topics(self) -> _Topics:
        """The recorded topics played: the scans (named scanners' ``SCAN/NAME`` too), the grids
        with ``grids``, the odometry with ``odometry``, and the static transform unless ROS 2
        output is off."""
        o = self.options
        tf = (TF_STATIC_TOPIC,) if self.ros2 is not None else ()
        grids = (o.grid_topic, COSTMAP_TOPIC) if o.grids else ()
        odom = (o.odom_topic,) if o.odometry else ()
        names = (o.scan_topic, *grids, *odom, *tf)
        return _Topics(names, scans=o.scan_topic)

    @property
    def keys_out(self) -> list[str]:
        """Every key this player publishes on."""
        out = [self.keys.scan]
        if self.ros2 is not None:
            out.append(self.ros2.scan)
        if self.options.odometry:
            out.append(self.keys.odom)
            if self.ros2 is not None:
                out.append(self.ros2.odom)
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
        if self.options.odometry:
            self._pubs["odometry"] = self._publisher(self.keys.odom, Odometry.ENCODING)
            if self.ros2 is not None:
                self._pubs["odometry_cdr"] = self._publisher(self.ros2.odom, CDR, ODOMETRY)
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
        self._clock = Clock(self.options.rate) if self.options.odometry else None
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
            if self._clock is not None and not self._clock.started:
                self._clock.start(m.log_time_ns, time.time_ns())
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
            costmap = grid_from_occupancy_grid(msg, seq=seq, values=COSTMAP_VALUES)
            return encode_grid(self._restamped_grid(costmap))
        grid = grid_from_occupancy_grid(msg, seq=self._grid_seq, values=self.options.values)
        self._grid_seqs[stamp] = grid.seq
        while len(self._grid_seqs) > _PAIRED:
            self._grid_seqs.popitem(last=False)
        return encode_grid(self._restamped_grid(grid))

    def _restamped_grid(self, grid: Grid) -> Grid:
        if self._clock is None:
            return grid
        return dataclasses.replace(grid, stamp_ns=self._clock.stamp(grid.stamp_ns))

    def _cdr_out(self, m: BagMessage, scan: Scan | None, odom: Any) -> bytes:
        """The CDR copy for the bridge key: the recorded bytes, or with odometry replayed, the
        message again with its stamp (and timing) on the replay's clock."""
        clock = self._clock
        if clock is None:
            return m.data
        if scan is not None:
            return encode_laser_scan(laser_scan_from_scan(scan))
        if odom is not None:
            twist = odom.twist.twist
            r = clock.rate
            moved = dataclasses.replace(
                odom,
                header=dataclasses.replace(
                    odom.header, stamp=Time.from_ns(clock.stamp(odom.header.stamp.ns))
                ),
                twist=dataclasses.replace(
                    odom.twist,
                    twist=dataclasses.replace(
                        twist,
                        linear=dataclasses.replace(
                            twist.linear, x=twist.linear.x * r, y=twist.linear.y * r
                        ),
                        angular=dataclasses.replace(twist.angular, z=twist.angular.z * r),
                    ),
                ),
            )
            return encode_ros_odometry(moved)
        grid = decode_occupancy_grid(m.data)
        stamp = Time.from_ns(clock.stamp(grid.header.stamp.ns))
        return encode_occupancy_grid(
            dataclasses.replace(grid, header=dataclasses.replace(grid.header, stamp=stamp))
        )

    def _release(self, stamp: int) -> int:
        """The held costmap of the grid just replayed (if any), and the oldest ones past the
        bound; how many went out."""
        out = [self._held.pop(stamp)] if stamp in self._held else []
        while len(self._held) > _PAIRED:
            out.append(self._held.popitem(last=False)[1])
        return sum(self._publish(m, hold=False) for m in out)

    def _publish_odometry(self, m: BagMessage) -> int:
        """A recorded ``nav_msgs/msg/Odometry``: an Odometry v1 on ``<prefix>/odom`` (and the
        CDR on the bridge key), on the replay's clock."""
        try:
            if m.encoding != "cdr" or m.type_name not in ("", ODOMETRY):
                detail = f"{m.type_name or 'no schema'} in {m.encoding!r}, not {ODOMETRY} in 'cdr'"
                raise ValueError(detail)
            ros = decode_odometry(m.data)
            odom = odometry_from_ros(ros)
            if self._clock is not None:
                odom = self._clock.odometry(odom)
            payload = encode_odometry(odom)
            cdr = self._cdr_out(m, None, ros) if "odometry_cdr" in self._pubs else b""
        except (CdrError, ValueError) as e:  # (MessageError is a ValueError)
            self.skipped["odometry"] += 1
            self._rl.log(
                "odometry", logging.WARNING, "skipped a recorded odometry on %s: %s", m.topic, e
            )
            return 0
        self._pubs["odometry"].put(payload)
        if cdr:
            self._pubs["odometry_cdr"].put(cdr)
        self.sent["odometry"] += 1
        return 1

    def _publish(self, m: BagMessage, *, hold: bool = True) -> int:
        if m.topic == TF_STATIC_TOPIC:
            return self._publish_tf(m)
        if self.options.odometry and m.topic == self.options.odom_topic:
            return self._publish_odometry(m)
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
            scan = None
            if is_scan:
                seq = self._scan_seqs[name]
                scan = scan_from_laser_scan(decode_laser_scan(m.data), seq=seq)
                if self._clock is not None:
                    scan = self._clock.scan(scan)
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
            cdr.put(self._cdr_out(m, scan, None))  # the recorded CDR bytes, or restamped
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
