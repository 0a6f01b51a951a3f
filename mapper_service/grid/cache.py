"""The traversal tables kept between scans (read fifth), under a memory budget: which table a
scan uses, and which tables go when the budget is spent. The tables themselves are
:mod:`~mapper_service.grid.tables`; this module only decides their lifetime, and where they
are built: on the caller's thread, or (given a ``builder``) on another, while the caller's
scans are traced meanwhile, so no scan waits behind a build.
"""

from __future__ import annotations

import dataclasses
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Executor, Future

import numpy as np
import numpy.typing as npt

from mapper_service.grid.spec import GridSpec, effective_limits
from mapper_service.grid.tables import BeamTable, TableMaker, build_table, table_bytes
from mapper_service.grid.traversal import kept_beams


class TraversalCache:
    """Traversal tables per (angle set, geometry, depth), under a memory budget.

    The tables (and their keys, which hold the angles) never take more than ``max_bytes``
    together, nor more than ``maxsize`` entries: the least recently used go first. A table that
    alone would exceed the budget is not built: such scans are traced per scan instead (slower,
    but memory stays bounded). Not thread-safe: each mapping thread keeps its own.

    With a ``builder`` (an executor: one worker thread), a missing table is built there; until
    it is done, :meth:`table` returns None (the caller traces the scan: the same grid, a few
    times slower than with the table, several times faster than building it) and counts the
    scan in ``traced``. One build at a time per cache: a second angle set missing meanwhile is
    traced and asked for again with its next scan, so a flood of new angle sets queues nothing.
    ``pause`` is called between the build's stages (see
    :func:`~mapper_service.grid.tables.build_table`). ``make``, if given, builds each table
    instead (on the builder's thread): e.g. in a child process, off this interpreter
    (:class:`~mapper_service.table_worker.ChildTables`), so the scans traced meanwhile do not
    share the GIL with the build.
    """

    def __init__(
        self,
        maxsize: int = 16,
        max_bytes: float = 128e6,
        *,
        builder: Executor | None = None,
        pause: Callable[[], None] | None = None,
        make: TableMaker | None = None,
    ) -> None:
        self.maxsize = maxsize
        self.max_bytes = max_bytes
        self._builder = builder
        self._pause = pause  # called between a build's stages on the builder's thread
        self._make = make
        self._tables: OrderedDict[tuple[object, ...], BeamTable | None] = OrderedDict()
        self._last: tuple[GridSpec, tuple[object, ...], BeamTable | None] | None = None
        self._pending: tuple[tuple[object, ...], Future[BeamTable]] | None = None
        self.nbytes = 0
        self.hits = 0
        self.misses = 0
        self.traced = 0  # scans traced while their table was being built (with a builder)
        self.built = 0  # tables built (by the builder's thread: as soon as each is done)

    @property
    def building(self) -> bool:
        """Whether a table is being built for this cache (with a builder)."""
        return self._pending is not None and not self._pending[1].done()

    def __len__(self) -> int:
        return len(self._tables)

    def clear(self) -> None:
        self._tables.clear()
        self._last = None
        self.nbytes = 0

    @staticmethod
    def _cost(key: tuple[object, ...], table: BeamTable | None) -> int:
        raw = key[-1]
        return (table.nbytes if table is not None else 0) + (
            len(raw) if isinstance(raw, bytes) else 0
        )

    def cached(
        self, angles: npt.NDArray[np.floating], range_min: float, range_max: float, spec: GridSpec
    ) -> bool:
        """Whether a scan with these angles and limits has its table here (or on its way from
        the builder), so that mapping it builds nothing: a service decides first whether a
        scan is worth it."""
        _, rmax, reach = effective_limits(range_min, range_max, spec)
        a = np.ascontiguousarray(angles)
        key = (spec, max(rmax, reach), reach, a.dtype.str, a.tobytes())
        self._collect()
        return self._tables.get(key) is not None or (
            self._pending is not None and self._pending[0] == key
        )

    def _collect(self) -> None:
        """Keep the table the builder finished, if any."""
        pending = self._pending
        if pending is None or not pending[1].done():
            return
        self._pending = None
        key, future = pending
        try:
            table: BeamTable | None = future.result()
        except Exception:  # (a bug in the build) the scans of this angle set stay traced
            table = None
        self._keep(key, table)

    def _keep(self, key: tuple[object, ...], table: BeamTable | None) -> None:
        self._tables[key] = table
        self._tables.move_to_end(key)
        self.nbytes += self._cost(key, table)
        while len(self._tables) > 1 and (
            len(self._tables) > self.maxsize or self.nbytes > self.max_bytes
        ):
            old_key, old = self._tables.popitem(last=False)
            self.nbytes -= self._cost(old_key, old)
        if self.nbytes > self.max_bytes:  # the estimate was short: do not keep this one
            self._tables[key] = None
            self.nbytes = self._cost(key, None)
        self._last = None  # (it may name an entry just dropped)

    def _done(self, future: Future[BeamTable]) -> None:
        if not future.cancelled() and future.exception() is None:
            self.built += 1  # (only the builder's thread writes it meanwhile)

    def _build(
        self, a: npt.NDArray[np.floating], spec: GridSpec, depth: float, reach: float
    ) -> BeamTable:
        beams = kept_beams(a, spec)
        phi = spec.beam_angles(a[beams])
        if self._make is not None:
            table = self._make(beams, phi, depth, reach, spec)
        else:
            table = build_table(beams, phi, depth, reach, spec, pause=self._pause)
        return dataclasses.replace(table, all_kept=True) if beams.size == a.size else table

    def table(
        self, angles: npt.NDArray[np.floating], spec: GridSpec, depth: float, reach: float
    ) -> BeamTable | None:
        """The table for these angles traced to ``depth`` metres (no echo marks to ``reach``),
        or None if it would be too large."""
        a = np.ascontiguousarray(angles)
        raw = a.tobytes()
        last = self._last
        if last is not None and last[0] is spec and last[1] == (depth, reach, a.dtype.str, raw):
            self.hits += 1
            return last[2]
        key = (spec, depth, reach, a.dtype.str, raw)
        self._collect()
        if key in self._tables:
            self._tables.move_to_end(key)
            self.hits += 1
        else:
            pending = self._pending
            if pending is not None and pending[0] == key:
                self.traced += 1  # its table is on its way
                return None
            self.misses += 1
            beams = kept_beams(a, spec)
            phi = spec.beam_angles(a[beams])
            if not beams.size or table_bytes(phi, depth, spec) + len(raw) > self.max_bytes:
                self._keep(key, None)  # too large to keep: traced per scan, always
            elif self._builder is None:
                self._keep(key, self._build(a, spec, depth, reach))
                self.built += 1
            else:
                if pending is None:  # one build at a time (see the class docstring)
                    future = self._builder.submit(self._build, a.copy(), spec, depth, reach)
                    future.add_done_callback(self._done)
                    self._pending = (key, future)
                self.traced += 1
                return None
        # (the newest entry is never the one dropped, so what _last holds is in the budget)
        table = self._tables[key]
        self._last = (spec, (depth, reach, a.dtype.str, raw), table)
        return table
