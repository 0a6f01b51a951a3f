"""``localmap record``: the scans and grids on the network, into an MCAP file that ``ros2 bag
play``, Foxglove and rosbags open (see :mod:`localmap.record.bag` for the format).

The recorder subscribes to the msgpack keys (``<prefix>/scan``, ``<prefix>/grid``, the
costmap ``<prefix>/costmap`` on ``/local_costmap``, and the robot's odometry ``<prefix>/odom``,
Odometry v1, on ``/odom`` as ``nav_msgs/msg/Odometry``, beside the scans it places), so it works
whether or not the services publish their ROS 2 copies, and converts each message with our own
CDR encoder (:mod:`common.ros2.cdr`): the file holds exactly what the bridge keys carry. The
static transform has no msgpack twin: it is recorded from the bridge key ``tf_static`` (or
``NS/tf_static``) as it is, through a subscriber that also fetches the mapper's cached one, so a
recording started after the mapper still has it.

Threads: Zenoh's callbacks only stamp the receive time and queue the payload; the caller of
:meth:`Recorder.pump` decodes, converts and writes, so the file is touched by one thread only.
The queue is bounded by bytes (:data:`QUEUE_BYTES`): when messages come faster than the file
takes them, the oldest waiting grids go first, then the oldest scans, then the oldest
odometry (the static transform, one small message, is never dropped), each drop counted by
topic in :attr:`Recorder.dropped` and reported in the summary line. Memory stays bounded
instead of growing with the backlog.

Named scanners (``<prefix>/scan/NAME``, each on its own topic ``/scan/NAME``) are recorded while
they hold a slot (:mod:`localmap.scanner_slots`): the scanners the mapper fuses (its status' mounts,
followed on ``<prefix>/status/mapper``) always, any other from its first valid scan, at most
:data:`~common.keys.MAX_SCANNERS` at a time, each losing its slot after ``IDLE_S`` without a
valid scan. A flood of invented names with payloads that do not decode takes no slot.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import zenoh
import zenoh.ext

from common.door import MAX_GRID_BYTES, MAX_ODOM_BYTES, MAX_SCAN_BYTES
from common.keys import Keys
from common.ledger import SeqLedger, StreamLedger
from common.messages import MAX_STATUS_BYTES, MessageError, decode_grid, decode_scan, peek_seq
from common.odometry import decode_odometry
from common.ratelimit import RateLimitedLog
from common.ros2.cdr import (
    CdrError,
    decode_tf_message,
    encode_laser_scan,
    encode_occupancy_grid,
    encode_odometry,
)
from common.ros2.conversions import laser_scan_from_scan, occupancy_grid_from_grid, ros_odometry
from common.ros2.keys import Ros2Keys, ros2_namespace
from common.settings import Option
from common.status import StatusError
from localmap.record.bag import (
    COSTMAP_TOPIC,
    GRID_TOPIC,
    ODOM_TOPIC,
    SCAN_TOPIC,
    TF_STATIC_TOPIC,
    BagWriter,
    scan_topic_of,
)
from localmap.scanner_slots import ScannerSlots

__all__ = ["NAMESPACE_OPTION", "Recorder"]

# For ``localmap record --ros2-namespace NS`` (the services' setting of the same name): where the
# static transform is read from. Pass its value as Recorder(..., ros2_namespace=...).
NAMESPACE_OPTION = Option(
    "ros2_namespace",
    ros2_namespace,
    "",
    "ROS 2 namespace of the bridge keys, as the services': the static transform is recorded "
    "from NS/tf_static instead of tf_static",
    metavar="NS",
)

log = logging.getLogger("localmap.record")

QUEUE_BYTES = 64 << 20  # payloads waiting for the writer: four of the largest grids (16 MB)
ENTRY_BYTES = 256  # what a waiting payload costs beyond its bytes (so tiny ones are bounded too)


_KINDS = (SCAN_TOPIC, GRID_TOPIC, COSTMAP_TOPIC, TF_STATIC_TOPIC, ODOM_TOPIC)
_UNLEDGERED = (TF_STATIC_TOPIC, ODOM_TOPIC)  # no seq to count them by (Odometry v1 has none)


def _kind(topic: str) -> str:
    return topic if topic in _KINDS else SCAN_TOPIC  # /scan/NAME: a scan


def _ledgered(topic: str) -> bool:
    return topic not in _UNLEDGERED


class _Inbox:
    """Payloads waiting for the writer, under a byte budget (see the module docstring): one
    queue per kind (grids, scans of every scanner, odometry, the static transform), taken in arrival
    order across them. Each payload costs its length plus :data:`ENTRY_BYTES`."""

    def __init__(self, budget: int, on_drop: Callable[[str], None] | None = None) -> None:
        self.budget = budget
        self._on_drop = on_drop  # told of the topic of each payload dropped, under the lock
        self._queues: dict[str, collections.deque[tuple[int, str, bytes, int]]] = {
            t: collections.deque() for t in _KINDS
        }
        self._order = 0
        self._bytes = 0
        self._cond = threading.Condition()
        self.dropped: Counter[str] = Counter()

    def put(self, topic: str, payload: bytes, received_ns: int) -> None:
        cost = len(payload) + ENTRY_BYTES
        with self._cond:
            # grids first (the large ones), then the oldest scans, of any scanner, then odometry;
            # never tf_static
            for victim in (GRID_TOPIC, COSTMAP_TOPIC, SCAN_TOPIC, ODOM_TOPIC):
                q = self._queues[victim]
                while q and self._bytes + cost > self.budget:
                    _, dropped, old, _ = q.popleft()
                    self._bytes -= len(old) + ENTRY_BYTES
                    self._drop(dropped)
            if self._bytes + cost > self.budget and topic != TF_STATIC_TOPIC:
                self._drop(topic)  # larger than the whole budget
                return
            self._order += 1
            self._queues[_kind(topic)].append((self._order, topic, payload, received_ns))
            self._bytes += cost
            self._cond.notify()

    def _drop(self, topic: str) -> None:
        self.dropped[topic] += 1
        if self._on_drop is not None:
            self._on_drop(topic)

    def _pop(self) -> tuple[str, bytes, int] | None:
        heads = [(q[0][0], k) for k, q in self._queues.items() if q]
        if not heads:
            return None
        _, kind = min(heads)
        _, topic, payload, received_ns = self._queues[kind].popleft()
        self._bytes -= len(payload) + ENTRY_BYTES
        return topic, payload, received_ns

    def get(self, timeout: float | None) -> tuple[str, bytes, int] | None:
        """The oldest waiting payload; None if none came within ``timeout`` (0: do not wait)."""
        with self._cond:
            item = self._pop()
            if item is None and timeout:
                self._cond.wait(timeout)
                item = self._pop()
            return item


class Recorder:
    """Subscribes to one prefix's scans, grids and odometry and writes them into a
    :class:`BagWriter`."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        writer: BagWriter,
        *,
        ros2_namespace: str = "",
        queue_bytes: int = QUEUE_BYTES,
    ) -> None:
        self.keys = keys
        self.tf_static_key = Ros2Keys(ros2_namespace).tf_static
        self.writer = writer
        self._session = session
        self._q = _Inbox(queue_bytes, self._on_drop)
        # The loss ledger (common.ledger) of what came in, per stream: written, dropped,
        # rejected, and the seq numbers that never came.
        self._ledger = SeqLedger()
        self._subs: list[Any] = []
        self._rl = RateLimitedLog(log)
        self.rejected: Counter[str] = Counter()
        self.slots = ScannerSlots()  # which named scanners are recorded
        self._rejected_lock = threading.Lock()

    def open(self) -> None:
        for key, topic in (
            (self.keys.scan, SCAN_TOPIC),
            (self.keys.grid, GRID_TOPIC),
            (self.keys.costmap, COSTMAP_TOPIC),  # the mapper's costmap, if it makes one
            (self.keys.odom, ODOM_TOPIC),  # the robot's odometry, if something publishes it
        ):
            self._subs.append(self._session.declare_subscriber(key, self._callback(topic)))
        self._subs.append(self._session.declare_subscriber(self.keys.scan_all, self._on_named))
        mapper = self.keys.status("mapper")
        self._subs.append(self._session.declare_subscriber(mapper, self._on_mapper_status))
        self._subs.append(
            zenoh.ext.declare_advanced_subscriber(
                self._session,
                self.tf_static_key,
                self._callback(TF_STATIC_TOPIC),
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
            )
        )

    def _callback(self, topic: str) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            if self._fits(topic, sample):
                self._arrived(topic, sample.payload.to_bytes(), time.time_ns())

        return on_sample

    def _fits(self, topic: str, sample: zenoh.Sample) -> bool:
        """Whether the sample is no larger than its message's largest (common.door); one
        larger is refused unread (``too_large``), in the ledger too."""
        most = MAX_GRID_BYTES if topic in (GRID_TOPIC, COSTMAP_TOPIC) else MAX_SCAN_BYTES
        if topic == ODOM_TOPIC:
            most = MAX_ODOM_BYTES
        if (size := len(sample.payload)) <= most:
            return True
        if _ledgered(topic):
            with self._rejected_lock:
                stream = self._stream(topic)
                self._ledger.received(stream, None)
                self._ledger.lost(stream, "too_large")
        self._refuse("too_large", f"{sample.key_expr} ({size} bytes, at most {most})")
        return False

    def _on_named(self, sample: zenoh.Sample) -> None:
        """A named scanner's scan (``<prefix>/scan/NAME``): queued for ``/scan/NAME`` if the
        name holds a slot or could take one (it does once the writer has decoded it); under a
        key that is not a name, or with no slot free, refused."""
        key = str(sample.key_expr)
        try:
            name = self.keys.scanner_of(key)
        except ValueError:
            self._refuse("bad_name", f"a scan on {key}")
            return
        if not self.slots.may_take(name):
            self._refuse("too_many_scanners", f"a scan on {key}")
            return
        if self._fits(topic := scan_topic_of(name), sample):
            self._arrived(topic, sample.payload.to_bytes(), time.time_ns())

    def _on_mapper_status(self, sample: zenoh.Sample) -> None:
        """The mapper's status: the scanners it fuses are always recorded."""
        if len(sample.payload) > MAX_STATUS_BYTES:  # never copied (decode_status refuses it)
            self._rl.log("status", logging.WARNING, "ignored a mapper status over 64 KiB")
            return
        try:
            self.slots.configure_from_status(str(sample.key_expr), sample.payload.to_bytes())
        except (MessageError, StatusError) as e:
            self._rl.log("status", logging.WARNING, "ignored a bad mapper status: %s", e)

    def _stream(self, topic: str) -> str:
        """A topic's stream in the ledger: the key it was recorded from, less the prefix."""
        if topic == GRID_TOPIC:
            return self.keys.stream_of(self.keys.grid)
        if topic == COSTMAP_TOPIC:
            return self.keys.stream_of(self.keys.costmap)
        return self.keys.stream_of(self.keys.scan_of(topic[len(SCAN_TOPIC) + 1 :]))

    def _arrived(self, topic: str, payload: bytes, received_ns: int) -> None:
        """A message came (Zenoh's thread): in the ledger by its seq, in arrival order, before
        it is queued for the writer (which decodes it, or finds it malformed)."""
        if _ledgered(topic):
            with self._rejected_lock:
                self._ledger.received(self._stream(topic), peek_seq(payload))
        self._q.put(topic, payload, received_ns)

    def _on_drop(self, topic: str) -> None:
        """A message the queue let go (the file fell behind): it came, and is counted so."""
        if _ledgered(topic):
            with self._rejected_lock:
                self._ledger.lost(self._stream(topic), "dropped")

    def streams(self) -> dict[str, StreamLedger]:
        """The loss ledger of what arrived, per stream (the static transform has no seq)."""
        with self._rejected_lock:
            return self._ledger.snapshot()

    def _refuse(self, kind: str, what: str) -> None:
        with self._rejected_lock:
            self.rejected[kind] += 1
        self._rl.log(kind, logging.WARNING, "not recorded (%s): %s", kind, what)

    @property
    def scanners(self) -> list[str]:
        """The named scanners holding a slot now (recorded in the last ``IDLE_S`` or fused)."""
        return self.slots.names

    def close(self) -> None:
        """Stop receiving (what is already queued is still written by the next :meth:`pump`)."""
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:
                log.debug("undeclare failed", exc_info=True)
        self._subs.clear()

    def pump(self, timeout: float) -> int:
        """Write what has arrived, waiting up to ``timeout`` s for the first; how many were
        written."""
        written = 0
        wait: float | None = timeout
        while (item := self._q.get(wait)) is not None:
            wait = 0
            written += self._write(*item)
        return written

    @property
    def dropped(self) -> Counter[str]:
        """Messages dropped by topic because the queue was full (the file fell behind)."""
        return self._q.dropped

    def _write(self, topic: str, payload: bytes, received_ns: int) -> int:
        try:
            if topic == SCAN_TOPIC or topic.startswith(SCAN_TOPIC + "/"):
                scan = decode_scan(payload)
                name = topic[len(SCAN_TOPIC) + 1 :]
                if not self.slots.take(name):  # the slots filled while it waited
                    self._refuse("too_many_scanners", f"a scan on {self.keys.scan_of(name)}")
                    with self._rejected_lock:
                        self._ledger.lost(self._stream(topic), "too_many_scanners")
                    return 0
                cdr, stamp = encode_laser_scan(laser_scan_from_scan(scan)), scan.stamp_ns
            elif topic == TF_STATIC_TOPIC:
                tf = decode_tf_message(payload)  # recorded as it came, once it is known good
                stamps = [t.header.stamp.ns for t in tf.transforms]
                cdr, stamp = payload, min(stamps, default=received_ns)
            elif topic == ODOM_TOPIC:
                odom = decode_odometry(payload)
                cdr, stamp = encode_odometry(ros_odometry(odom)), odom.stamp_ns
            else:
                grid = decode_grid(payload)
                cdr, stamp = encode_occupancy_grid(occupancy_grid_from_grid(grid)), grid.stamp_ns
        except (MessageError, CdrError) as e:
            kind = e.kind if isinstance(e, MessageError) else "cdr"
            with self._rejected_lock:
                self.rejected[kind] += 1
                if _ledgered(topic):
                    self._ledger.lost(self._stream(topic), "malformed")
            self._rl.log(kind, logging.WARNING, "not recorded (%s on %s): %s", kind, topic, e)
            return 0
        self.writer.write(topic, cdr, log_time_ns=received_ns, publish_time_ns=max(stamp, 0))
        return 1
