"""What the mapper asks of glibc's heap (a no-op where the C library is another).

A scan traced while its table is built, the correction and the memory allocate megabytes of
temporaries per scan. With glibc's defaults, arrays that large are mapped afresh and unmapped
on every free, and freed heap above a small threshold goes back to the system, so each scan
faults its pages in again (about 2,300 faults, 7 ms, on a first scan here). :func:`keep_freed`
has glibc keep them; :func:`release` gives back what a table build peaked at.
"""

from __future__ import annotations

import contextlib
import ctypes

__all__ = ["KEPT", "keep_freed", "release"]

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)
KEPT = 32 << 20  # bytes of freed heap kept, and the largest array taken from the heap (its max)


def keep_freed() -> None:
    """Keep up to KEPT of freed memory in the heap, and take arrays up to that size from it,
    for the process's life (the mapper calls it before its warm-up trace, whose pages the first
    scans then reuse)."""
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None)
        libc.mallopt(_M_TRIM_THRESHOLD, KEPT)
        libc.mallopt(_M_MMAP_THRESHOLD, KEPT)


def release() -> None:
    """Return freed heap to the system now (after a table build: it peaks at ~3x its table)."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).malloc_trim(0)
