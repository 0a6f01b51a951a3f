"""What ``localmap replay`` reads: a recording of ours, or a bag that ROS 2 itself recorded.

- **An MCAP file** (ours, or one of rosbag2's MCAP storage, the default since Iron):
  :func:`localmap.record.bag.read_bag`, bounded whatever the file says.
- **A rosbag2 sqlite3 file** (``.db3``, the default storage up to Humble): read with the
  standard library's sqlite3, read-only. rosbag2's schema has not changed in what is read here
  since Foxy: ``topics`` (``id``, ``name``, ``type``, ``serialization_format``) and ``messages``
  (``topic_id``, ``timestamp``, ``data``), the timestamp being when the recorder received the
  message (MCAP's ``log_time``; there is no publish time, so it stands for both). Messages come
  in timestamp order (rosbag2 indexes them by it). A message larger than a record of ours may
  be (:data:`~localmap.record.bag.RECORD_LIMIT`) is never read into memory: the bag is refused
  there as damaged.
- **A rosbag2 bag directory** (what ``ros2 bag record -o NAME`` makes: ``metadata.yaml`` and
  one or more storage files, ``NAME_0.db3`` or ``NAME_0.mcap``, split by size or duration):
  its storage files in the order of their index, one after the other. A compressed bag
  (``--compression-mode file`` or ``message``) is refused with the reason: its files, or
  messages, are zstd streams this reader does not open.

The kind is told by the file's first bytes, never by its name. Each reader raises
:class:`~localmap.record.bag.BagError` where the recording stops making sense, after yielding
every message before it, as :func:`~localmap.record.bag.read_bag` does.
"""

from __future__ import annotations

import re
import sqlite3
from collections.abc import Collection, Iterator
from pathlib import Path

from localmap.record.bag import RECORD_LIMIT, BagError, BagMessage, read_bag

__all__ = ["has_topic", "read_recording", "storage_files"]

MCAP_MAGIC = b"\x89MCAP0\r\n"
SQLITE_MAGIC = b"SQLite format 3\x00"
_TOPICS_LIMIT = 10_000  # topics a bag may declare (rosbag2's hold tens)
_NAME_LIMIT = 4096  # characters of a topic's name or type


def _index(path: Path) -> tuple[int, str]:
    """A storage file's place in its bag: the number rosbag2 appends (``NAME_12.db3``)."""
    m = re.search(r"_(\d+)\.(?:db3|mcap)$", path.name)
    return (int(m.group(1)) if m else -1, path.name)


def storage_files(path: Path) -> list[Path]:
    """The files to read for ``path``: itself, or a bag directory's storage files in order.
    BagError (``not_mcap``: nothing of a recording) if the directory holds none, or only
    compressed ones; OSError if it cannot be listed."""
    if not path.is_dir():
        return [path]
    names = sorted(p for p in path.iterdir() if p.is_file())
    files = sorted((p for p in names if p.suffix in (".db3", ".mcap")), key=_index)
    if files:
        return files
    if any(p.name.endswith((".db3.zstd", ".mcap.zstd")) for p in names):
        reason = (
            f"a compressed rosbag2 bag (its storage files are zstd streams); decompress it "
            f"first (ros2 bag convert, or zstd -d on each of {path}'s files)"
        )
        raise BagError(reason, messages=0, not_mcap=True)
    reason = "a directory with no .db3 or .mcap file (not a rosbag2 bag)"
    raise BagError(reason, messages=0, not_mcap=True)


def _compressed(path: Path) -> str | None:
    """A bag directory's compression mode, as its ``metadata.yaml`` says (None: none, or no
    metadata: rosbag2 writes ``compression_mode: ""`` for an uncompressed bag)."""
    meta = path / "metadata.yaml"
    try:
        text = meta.read_text(errors="replace")[: 1 << 20]
    except OSError:
        return None
    m = re.search(r"^\s*compression_mode:\s*[\"']?(\w+)", text, re.MULTILINE)
    return m.group(1) if m and m.group(1).lower() not in ("none", "") else None


def read_recording(path: Path, topics: Collection[str] | None = None) -> Iterator[BagMessage]:
    """The messages of a recording (on ``topics``, or all): an MCAP file, a rosbag2 sqlite3
    file or a rosbag2 bag directory (see the module docstring). BagError where it stops
    making sense, OSError if it cannot be read at all."""
    if path.is_dir() and (mode := _compressed(path)) is not None:
        reason = (
            f"a rosbag2 bag compressed per {mode.lower()} (zstd), which this reader does not "
            "open; decompress it first (ros2 bag convert)"
        )
        raise BagError(reason, messages=0, not_mcap=True)
    before = 0  # the messages of the files before this one
    for file in storage_files(path):
        n = 0
        try:
            for m in _read_file(file, topics):
                n += 1
                yield m
        except BagError as e:
            where = f"{file.name}: " if file != path else ""
            total = before + e.messages
            raise BagError(where + e.reason, messages=total, not_mcap=e.not_mcap) from None
        before += n


def _read_file(path: Path, topics: Collection[str] | None) -> Iterator[BagMessage]:
    """One storage file's messages, by the kind its first bytes say. The ``messages`` of a
    BagError raised here count this file's messages only."""
    with path.open("rb") as f:
        head = f.read(len(SQLITE_MAGIC))
        if head.startswith(MCAP_MAGIC) or not head.startswith(SQLITE_MAGIC):
            f.seek(0)
            yield from read_bag(f, topics)  # (which says what a file that is neither is)
            return
    yield from _read_sqlite(path, topics)


def _read_sqlite(path: Path, topics: Collection[str] | None) -> Iterator[BagMessage]:
    count = 0
    try:
        db = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
    except sqlite3.Error as e:
        raise BagError(f"cannot open it as sqlite3: {e}", messages=0, not_mcap=True) from None
    try:
        try:
            declared = db.execute(
                "SELECT id, name, type, serialization_format FROM topics "
                "WHERE length(name) <= ? AND length(type) <= ? LIMIT ?",
                (_NAME_LIMIT, _NAME_LIMIT, _TOPICS_LIMIT + 1),
            ).fetchall()
        except sqlite3.Error as e:
            reason = f"an sqlite3 file that is not a rosbag2 bag ({e})"
            raise BagError(reason, messages=0, not_mcap=True) from None
        if len(declared) > _TOPICS_LIMIT:
            reason = f"it declares more than {_TOPICS_LIMIT} topics"
            raise BagError(reason, messages=0)
        wanted = {
            int(tid): (str(name), str(kind), str(fmt))
            for tid, name, kind, fmt in declared
            if topics is None or name in topics
        }
        if not wanted:
            return
        ids = ",".join(str(t) for t in wanted)  # (integers from the file: no injection)
        rows = db.execute(
            "SELECT topic_id, timestamp, length(data), "
            "CASE WHEN length(data) <= ? THEN data END "
            f"FROM messages WHERE topic_id IN ({ids}) ORDER BY timestamp, id",
            (RECORD_LIMIT,),
        )
        for tid, stamp, size, data in rows:
            if data is None or not isinstance(data, bytes) or not isinstance(stamp, int):
                what = f"{size} bytes" if isinstance(size, int) else "no data"
                reason = f"a message of {what} at timestamp {stamp!r} (not a rosbag2 message)"
                raise BagError(reason, messages=count)
            topic, kind, fmt = wanted[tid]
            count += 1
            # (rosbag2 keeps one time a message: its log and publish times)
            yield BagMessage(topic, kind, fmt, stamp, stamp, data)
    except sqlite3.Error as e:
        raise BagError(f"sqlite3: {e}", messages=count) from None
    finally:
        db.close()


def has_topic(path: Path, topic: str) -> bool:
    """Whether the recording holds a message on ``topic``: read until the first (an MCAP file
    without one is read to its end, or to its damage)."""
    try:
        for _ in read_recording(path, (topic,)):
            return True
    except (BagError, OSError):
        pass
    return False
