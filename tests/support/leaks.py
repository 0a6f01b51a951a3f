"""What a block of test code left open: file descriptors and threads it made that outlive it.

A count of ``/proc/self/fd`` is not enough in a worker that ran other tests first: the garbage
collector may close an earlier test's port in the middle of this one, and the count drops by
the same one a leak would add. So a snapshot records each descriptor with what it points at
(a reused number pointing elsewhere is new) and each live thread, and only what is new counts.
"""

from __future__ import annotations

import gc
import os
import threading
from dataclasses import dataclass


def _open_fds() -> dict[int, str]:
    fds: dict[int, str] = {}
    for name in os.listdir("/proc/self/fd"):
        try:
            fds[int(name)] = os.readlink(f"/proc/self/fd/{name}")
        except OSError:  # the listing's own descriptor, or one closed meanwhile
            continue
    return fds


@dataclass(frozen=True)
class Snapshot:
    fds: dict[int, str]
    threads: frozenset[threading.Thread]

    @classmethod
    def take(cls) -> Snapshot:
        gc.collect()  # earlier tests' unreachable ports close now, not during the block
        return cls(_open_fds(), frozenset(threading.enumerate()))

    def new_fds(self) -> dict[int, str]:
        """Descriptors open now that were not open (to the same thing) at the snapshot."""
        gc.collect()
        return {fd: to for fd, to in _open_fds().items() if self.fds.get(fd) != to}

    def new_threads(self) -> list[threading.Thread]:
        return [t for t in threading.enumerate() if t not in self.threads]
