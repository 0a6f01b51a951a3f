"""MCAP files in the ``ros2`` profile, the format ``ros2 bag`` writes by default since Iron.

The file layout is the ``mcap`` library's (Foxglove's reference implementation); this module
only decides what goes in it:

- header profile ``ros2``; one schema per message type, encoding ``ros2msg``, holding the
  ``.msg`` text (:func:`common.ros2.schema.msgdef`); one channel per topic, message
  encoding ``cdr``;
- topics ``/scan`` (``sensor_msgs/msg/LaserScan``), ``/local_map``
  (``nav_msgs/msg/OccupancyGrid``), ``/tf_static`` (``tf2_msgs/msg/TFMessage``) and, once the
  first sample comes, ``/odom`` (``nav_msgs/msg/Odometry``);
- each channel's metadata as rosbag2's MCAP storage plugin writes it: ``offered_qos_profiles``
  (the topic's QoS in rosbag2's YAML, :mod:`common.ros2.qos`) and ``topic_type_hash`` (the
  type's RIHS01 hash, :mod:`common.ros2.typehash`), so ``ros2 bag play`` offers the recorded
  QoS (a TRANSIENT_LOCAL map) and matches types by hash;
- on close, a ``rosbag2`` metadata record: ``ROS_DISTRO`` and ``serialized_metadata``, the bag's
  metadata (version 8: storage ``mcap``, duration, starting time, message counts, each topic with
  its type, serialization format, QoS and type hash) in the YAML of rosbag2's
  ``metadata.yaml``;
- each message's ``log_time`` is when the recorder received it and its ``publish_time`` is the
  message's own stamp;
- zstd-compressed chunks, closed at least once a second (:meth:`BagWriter.flush`), so a
  recorder that is killed loses at most its last second.

:func:`read_bag` reads the messages back in file order, one chunk at a time, and raises
:class:`BagError` where the file stops making sense: a truncated tail or a damaged chunk still
yields every message before it. Memory stays bounded whatever the file says: a chunk may hold at
most :data:`CHUNK_LIMIT` bytes uncompressed, checked against the size it declares before
anything is decompressed, and decompression (zstd, lz4) stops as soon as it produces more than
that declared size, so a small file that expands to gigabytes (a "zip bomb") is refused at a
few megabytes. Across chunks only a schema's name and a channel's topic, encoding and schema id
are kept, under :data:`DECLARED_LIMIT` (1 MiB), and no metadata or attachment record at all, so
a file that declares a fresh large schema in every chunk cannot pile them up.
"""

from __future__ import annotations

import importlib.metadata
import io
import json
import struct
import zlib
from collections import Counter
from collections.abc import Collection, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import lz4.frame  # type: ignore[import-untyped]
import zstandard
from mcap.exceptions import EndOfFile, InvalidMagic
from mcap.records import Channel, Chunk, Header, McapRecord, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from common.ros2.messages import LaserScan, OccupancyGrid, Odometry, TFMessage
from common.ros2.qos import MAP_QOS, ODOM_QOS, SCAN_QOS, TF_STATIC_QOS, QoS, rosbag2_yaml
from common.ros2.schema import msgdef
from common.ros2.typehash import type_hash

PROFILE = "ros2"
SCAN_TOPIC = "/scan"
GRID_TOPIC = "/local_map"
COSTMAP_TOPIC = "/local_costmap"  # the mapper's costmap, when it publishes one
TF_STATIC_TOPIC = "/tf_static"
ODOM_TOPIC = "/odom"  # the robot's odometry, when something publishes it
ROS_DISTRO = "kilted"  # the distribution whose type hashes and formats the file follows
METADATA_VERSION = 8  # rosbag2's bag metadata version (offered_qos_profiles as a string)


@dataclass(frozen=True, slots=True)
class Topic:
    """A recorded topic: its message class and the QoS it is offered with."""

    message: type[LaserScan | OccupancyGrid | TFMessage | Odometry]
    qos: QoS

    @property
    def type_name(self) -> str:
        return self.message.TYPE


TOPICS = {
    SCAN_TOPIC: Topic(LaserScan, SCAN_QOS),
    GRID_TOPIC: Topic(OccupancyGrid, MAP_QOS),
    COSTMAP_TOPIC: Topic(OccupancyGrid, MAP_QOS),
    TF_STATIC_TOPIC: Topic(TFMessage, TF_STATIC_QOS),
    ODOM_TOPIC: Topic(Odometry, ODOM_QOS),  # (a base's odometry: reliable, depth 10)
}
LATE_TOPICS = (COSTMAP_TOPIC, ODOM_TOPIC)  # channels opened with their first message


def scan_topic_of(name: str = "") -> str:
    """The recorded topic of scanner ``name``'s scans: ``/scan``, or ``/scan/NAME``."""
    return f"{SCAN_TOPIC}/{name}" if name else SCAN_TOPIC


def topic_of(topic: str) -> Topic:
    """What a recorded topic holds: one of :data:`TOPICS`, or a named scanner's ``/scan/NAME``
    (a LaserScan, offered as the unnamed scanner's is); KeyError for anything else."""
    if topic.startswith(SCAN_TOPIC + "/"):
        return TOPICS[SCAN_TOPIC]
    return TOPICS[topic]


# What one chunk may hold uncompressed: ours are 1 MiB plus at most one message (a grid of the
# 16 M cells Grid v1 allows is 16 MB), rosbag2's 4 MiB by default. Reading one costs about twice
# this (the bytes, then the records cut from them).
CHUNK_LIMIT = 32 << 20
RECORD_LIMIT = 2 * CHUNK_LIMIT  # no record of ours comes near it; a larger length is damage
# What the reader keeps across chunks of the schemas and channels a file declares: only what a
# message needs (a schema's name; a channel's topic, encoding and schema id, each entry counted
# at its strings' length plus ENTRY_BYTES), never a schema's text or a channel's metadata. Ours
# declare three schemas and a few channels (under 2 kB); past this budget the file is refused,
# so a small file that declares a fresh 30 MiB schema in every chunk cannot pile them up.
DECLARED_LIMIT = 1 << 20
ENTRY_BYTES = 100  # a kept entry's own cost (dict slot, tuple, str headers), roughly


def _library() -> str:
    try:
        version = importlib.metadata.version("localmap")
    except importlib.metadata.PackageNotFoundError:
        version = "dev"
    return f"localmap/{version}; {LIBRARY_IDENTIFIER}"


class BagWriter:
    """Writes CDR messages on :data:`TOPICS` (and named scanners' ``/scan/NAME``, whose
    channels open on their first message) into an MCAP stream; :meth:`close` finishes it
    (summary and footer) but leaves the stream open."""

    def __init__(self, stream: IO[bytes], *, chunk_size: int = 1 << 20, name: str = "") -> None:
        self._stream = stream
        # the file name the rosbag2 metadata lists
        self.name = name or Path(str(getattr(stream, "name", "recording.mcap"))).name
        self._w = Writer(stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile=PROFILE, library=_library())
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        for topic in TOPICS:
            if topic not in LATE_TOPICS:  # (a costmap's or odometry's: with its first message)
                self._channel(topic)
        self.counts: Counter[str] = Counter()
        self.first_log_ns: int | None = None
        self.last_log_ns: int | None = None
        self.data_bytes = 0
        self.closed = False

    def _channel(self, topic: str) -> int:
        if topic not in self._channels:
            t = topic_of(topic)
            if t.type_name not in self._schemas:
                text = msgdef(t.message).encode()
                self._schemas[t.type_name] = self._w.register_schema(t.type_name, "ros2msg", text)
            self._channels[topic] = self._w.register_channel(
                topic, "cdr", self._schemas[t.type_name], metadata=channel_metadata(t)
            )
        return self._channels[topic]

    def write(self, topic: str, payload: bytes, *, log_time_ns: int, publish_time_ns: int) -> None:
        self._w.add_message(
            self._channel(topic),
            log_time=log_time_ns,
            data=payload,
            publish_time=publish_time_ns,
            sequence=self.counts[topic] & 0xFFFFFFFF,
        )
        self.counts[topic] += 1
        self.data_bytes += len(payload)
        if self.first_log_ns is None or log_time_ns < self.first_log_ns:
            self.first_log_ns = log_time_ns
        if self.last_log_ns is None or log_time_ns > self.last_log_ns:
            self.last_log_ns = log_time_ns

    def flush(self) -> None:
        """Close the chunk in progress and hand everything to the OS."""
        self._w.flush()  # type: ignore[no-untyped-call]

    @property
    def file_bytes(self) -> int:
        """Bytes in the file so far (as of the last chunk written)."""
        return self._stream.tell()

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._w.add_metadata(
                "rosbag2",
                {"ROS_DISTRO": ROS_DISTRO, "serialized_metadata": self.serialized_metadata()},
            )
            self._w.finish()  # type: ignore[no-untyped-call]
            self._stream.flush()

    def serialized_metadata(self) -> str:
        """The bag's metadata as rosbag2 serializes it (``metadata.yaml``'s YAML)."""
        start = self.first_log_ns or 0
        duration = (self.last_log_ns or start) - start
        total = sum(self.counts.values())
        topics = "".join(
            f"    - topic_metadata:\n        name: {topic}\n        type: {t.type_name}\n"
            "        serialization_format: cdr\n"
            f"        offered_qos_profiles: {json.dumps(rosbag2_yaml([t.qos]))}\n"
            f"        type_description_hash: {type_hash(t.message)}\n"
            f"      message_count: {self.counts[topic]}\n"
            for topic, t in ((name, topic_of(name)) for name in self._channels)
        )
        name = json.dumps(self.name)
        return (
            "rosbag2_bagfile_information:\n"
            f"  version: {METADATA_VERSION}\n  storage_identifier: mcap\n"
            f"  duration:\n    nanoseconds: {duration}\n"
            f"  starting_time:\n    nanoseconds_since_epoch: {start}\n"
            f"  message_count: {total}\n  topics_with_message_count:\n{topics}"
            '  compression_format: ""\n  compression_mode: ""\n'
            f"  relative_file_paths:\n    - {name}\n"
            f"  files:\n    - path: {name}\n      starting_time:\n"
            f"        nanoseconds_since_epoch: {start}\n"
            f"      duration:\n        nanoseconds: {duration}\n      message_count: {total}\n"
            f"  custom_data: ~\n  ros_distro: {ROS_DISTRO}\n"
        )


def channel_metadata(topic: Topic) -> dict[str, str]:
    """The MCAP channel metadata rosbag2 writes for a topic."""
    return {
        "offered_qos_profiles": rosbag2_yaml([topic.qos]),
        "topic_type_hash": type_hash(topic.message),
    }


class _Declared:
    """The schemas and channels read so far, as little of each as a message needs, under
    :data:`DECLARED_LIMIT` bytes (BagError past it)."""

    def __init__(self, limit: int = DECLARED_LIMIT) -> None:
        self.limit = limit
        self.schemas: dict[int, str] = {}  # id -> name
        self.channels: dict[int, tuple[str, str, int]] = {}  # id -> (topic, encoding, schema)
        self._bytes = 0

    def _charge(self, old: int, new: int) -> None:
        self._bytes += new - old
        if self._bytes > self.limit:
            msg = (
                f"its schemas and channels take more than the {self.limit >> 10} kB a "
                "recording may declare"
            )
            raise BagError(msg, messages=0)

    def schema(self, record: Schema) -> None:
        old = self.schemas.get(record.id)
        self._charge(
            len(old) + ENTRY_BYTES if old is not None else 0, len(record.name) + ENTRY_BYTES
        )
        self.schemas[record.id] = record.name

    def channel(self, record: Channel) -> None:
        old = self.channels.get(record.id)
        before = len(old[0]) + len(old[1]) + ENTRY_BYTES if old is not None else 0
        kept = (record.topic, record.message_encoding, record.schema_id)
        self._charge(before, len(kept[0]) + len(kept[1]) + ENTRY_BYTES)
        self.channels[record.id] = kept


class BagError(Exception):
    """A recording that cannot be read (further): not an MCAP file, or damaged at some point."""

    def __init__(self, reason: str, *, messages: int, not_mcap: bool = False) -> None:
        super().__init__(reason)
        self.reason = reason
        self.messages = messages  # how many messages were read before the damage
        self.not_mcap = not_mcap


@dataclass(frozen=True, slots=True)
class BagMessage:
    topic: str
    type_name: str  # the channel's schema name, e.g. sensor_msgs/msg/LaserScan
    encoding: str  # the channel's message encoding, "cdr" for ROS 2
    log_time_ns: int
    publish_time_ns: int
    data: bytes


def _read_bounded(reader: Any, limit: int) -> bytearray:
    """At most ``limit`` bytes from a decompressing reader, into one buffer of that size (the
    reader never gets to produce more)."""
    buf = bytearray(limit)
    view = memoryview(buf)
    pos = 0
    while pos < limit:
        n = reader.readinto(view[pos : min(limit, pos + (1 << 20))])
        if not n:
            break
        pos += n
    view.release()
    del buf[pos:]
    return buf


def _chunk_records(chunk: Chunk) -> list[McapRecord]:
    """The records of one chunk, decompressed under :data:`CHUNK_LIMIT`; BagError otherwise."""
    declared = chunk.uncompressed_size
    if declared > CHUNK_LIMIT:
        msg = (
            f"a chunk declares {declared} bytes uncompressed, more than the "
            f"{CHUNK_LIMIT >> 20} MiB a chunk may hold"
        )
        raise BagError(msg, messages=0)
    source = io.BytesIO(chunk.data)
    reader: Any
    if chunk.compression == "zstd":
        reader = zstandard.ZstdDecompressor().stream_reader(source, read_across_frames=True)
    elif chunk.compression == "lz4":
        reader = lz4.frame.open(source, "rb")
    elif chunk.compression == "":
        reader = source
    else:
        msg = f"a chunk compressed with {chunk.compression!r}, which MCAP does not define"
        raise BagError(msg, messages=0)
    with reader:
        raw = _read_bounded(reader, declared + 1)  # one byte more tells a lie
    if len(raw) != declared:
        more = "more" if len(raw) > declared else "less"
        msg = f"a chunk expands to {more} than the {declared} bytes it declares"
        raise BagError(msg, messages=0)
    if chunk.uncompressed_crc != 0 and zlib.crc32(raw) != chunk.uncompressed_crc:
        msg = "a chunk's CRC does not match its contents"
        raise BagError(msg, messages=0)
    plain = Chunk(
        compression="",
        data=bytes(raw),
        message_start_time=chunk.message_start_time,
        message_end_time=chunk.message_end_time,
        uncompressed_crc=0,
        uncompressed_size=declared,
    )
    del raw  # only its copy is left
    return breakup_chunk(plain)


def read_bag(stream: IO[bytes], topics: Collection[str] | None = None) -> Iterator[BagMessage]:
    """The messages of an MCAP stream (on ``topics``, or all) in file order.

    Raises :class:`BagError` at the first thing that is not valid MCAP, after yielding every
    message before it.
    """
    # Chunks come out whole and are opened here, under a memory bound (_chunk_records).
    reader = StreamReader(
        stream, emit_chunks=True, validate_crcs=True, record_size_limit=RECORD_LIMIT
    )
    declared = _Declared()
    count = 0
    first = True
    try:
        for outer in reader.records:
            if first and not isinstance(outer, Header):
                msg = f"the file starts with {type(outer).__name__}, not an MCAP header"
                raise BagError(msg, messages=0, not_mcap=True)
            first = False
            inner = _chunk_records(outer) if isinstance(outer, Chunk) else [outer]
            for record in inner:
                if isinstance(record, Schema):
                    declared.schema(record)
                elif isinstance(record, Channel):
                    declared.channel(record)
                elif isinstance(record, Message):
                    ch = declared.channels.get(record.channel_id)
                    if ch is None:
                        msg = f"a message on channel {record.channel_id}, never declared"
                        raise BagError(msg, messages=count)
                    topic, encoding, schema_id = ch
                    if topics is not None and topic not in topics:
                        continue
                    count += 1
                    yield BagMessage(
                        topic=topic,
                        type_name=declared.schemas.get(schema_id, ""),
                        encoding=encoding,
                        log_time_ns=record.log_time,
                        publish_time_ns=record.publish_time,
                        data=bytes(record.data),
                    )
            del inner
    except BagError as e:  # _chunk_records' do not count the messages before them
        raise BagError(e.reason, messages=count, not_mcap=e.not_mcap) from None
    except InvalidMagic:
        reason = "not an MCAP file (it does not start with the MCAP magic)"
        raise BagError(reason, messages=count, not_mcap=count == 0) from None
    except (EndOfFile, struct.error):  # the library's fixed-size reads of a cut-short file
        if first:
            reason = "not an MCAP file (it ends before an MCAP header)"
            raise BagError(reason, messages=0, not_mcap=True) from None
        reason = "the file ends in the middle of a record (truncated?)"
        raise BagError(reason, messages=count, not_mcap=first) from None
    except Exception as e:  # the library and its decompressors raise many unrelated types
        text = str(e).strip().splitlines()
        detail = f": {text[0]}" if text else ""
        raise BagError(f"{type(e).__name__}{detail}", messages=count) from None
