"""The mapper's core, sans-I/O: events in, what to publish out. No Zenoh, no threads, no clock.

Each event comes with the time it happens; each returns a :class:`Step` (the grids to publish,
in order, each with its age layer; the lines to log):

- :meth:`MapperCore.scan`: a scan payload, its scanner and its arrival;
- :meth:`MapperCore.token`: a scanner's liveliness token appeared or went away;
- :meth:`MapperCore.tick`: time passed (a scanner silent for ``stale_timeout`` drops out);
- :meth:`MapperCore.odometry` (and :meth:`~MapperCore.odometry_payload`,
  :meth:`~MapperCore.odometry_refused`): an odometry sample and when it arrived.

Times: ``now_ns`` and ``arrived_ns`` on one monotonic clock (the service's mailbox clock,
``perf_counter_ns``), ``wall_ns`` on the UNIX clock (a scan's stamp is judged against it, the
stale grid is stamped with it). ``stopwatch`` (injected) times the kernel for the status and
says how long a scan's mapping took; a test drives it.

A scan's way, in :data:`STAGES` order: admit (decode, the integer ranges, a scanner whose token
went, the costly-scan gate) → filter (shadows, speckles) → place (each beam by its time and
its scanner's mount: :mod:`~mapper_service.motion`) → fuse (with every other fresh scanner's
newest: :mod:`~mapper_service.fusion`) → layers (footprint, memory, costmap:
:mod:`~mapper_service.layers`) → outputs (the grid, its age layer, and its costmap to be made
after the grid went out, only by an output with a listener).

The event methods run on one thread (the service's mapping thread); the odometry ones and
:meth:`MapperCore.status_fields` may be called from any thread.
"""

from __future__ import annotations

import functools
import logging
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from common.grid_age import GridAge
from common.messages import Grid, OdomPose, Scan
from common.odometry import Odometry
from mapper_service.admission import Admission
from mapper_service.config import MapperSettings
from mapper_service.deskew import FanMaker
from mapper_service.filters import ScanFilters
from mapper_service.fusion import Fusion
from mapper_service.grid import Cells
from mapper_service.grid.scan import prepare
from mapper_service.grid.tables import TableMaker
from mapper_service.grid.traversal import traced_grid
from mapper_service.layers import Layer, Mapped, layers_of
from mapper_service.memory import AGE_UNIT_S, Ages
from mapper_service.motion import RobotMotion
from mapper_service.notes import Note
from mapper_service.tf_options import FUSED_FRAME
from mapper_service.timings import Timings

_WARM_BEAMS = 1024  # the made-up scan of MapperCore.warm_up: more beams than most scanners

__all__ = ["STAGES", "MapperCore", "Publish", "Step", "map_scan"]

# A scan's way through the mapper, in order (docs/architecture.md draws the same list).
STAGES = ("admit", "filter", "place", "fuse", "layers", "outputs")


@dataclass(frozen=True, slots=True)
class Publish:
    """One grid to publish, and its age layer (None: no memory, or no odometry yet); and
    its costmap, not made yet (None: no costmap layer): called, it makes it (once), so an
    output calls it after the grid went out, and only while someone listens."""

    grid: Grid
    age: GridAge | None = None
    costmap: Callable[[], Grid] | None = None


@dataclass(slots=True)
class Step:
    """What one event asks of the service: grids to publish, in order; lines to log; the scans
    taken and not mapped, as (scanner, cause), for the loss ledger; whether a scan was mapped;
    whether tables were built since the last step (their peak memory can be given back)."""

    grids: list[Publish] = field(default_factory=list)
    notes: list[Note] = field(default_factory=list)
    lost: list[tuple[str, str]] = field(default_factory=list)
    mapped: bool = False
    tables_built: bool = False

    def extend(self, other: Step) -> Step:
        self.grids += other.grids
        self.notes += other.notes
        self.lost += other.lost
        self.mapped = self.mapped or other.mapped
        self.tables_built = self.tables_built or other.tables_built
        return self


@dataclass(frozen=True, slots=True)
class _Taken:
    """A scan being mapped: its scanner, its arrival, when it was taken, and the stopwatch
    then."""

    source: str
    arrived_ns: int
    now_ns: int
    started: int


class MapperCore:
    """The mapper, events in, grids out (see the module's docstring)."""

    def __init__(
        self,
        settings: MapperSettings,
        *,
        stopwatch: Callable[[], int],
        builder: Executor | None = None,
        pause: Callable[[], None] | None = None,
        make: TableMaker | None = None,
        make_fan: FanMaker | None = None,
    ) -> None:
        self.settings = settings
        self.spec = spec = settings.spec
        self._stopwatch = stopwatch
        self._timeout_ns = round(settings.stale_timeout * 1e9)
        self.fusion = Fusion(
            spec, settings.scanners, builder=builder, pause=pause, make=make, make_fan=make_fan
        )
        self.names = tuple(self.fusion.mounts)
        self.admission = Admission(
            self.names, max_beams=settings.max_beams, timeout_ns=self._timeout_ns
        )
        self.filters = ScanFilters(settings.shadow, settings.speckle)
        self.motion = RobotMotion(settings)  # odometry and deskew: a moving robot
        self.layers = layers_of(settings, stopwatch)
        self._last_valid = dict.fromkeys(self.names, 0)  # per scanner, its last valid scan
        self._newest: dict[str, Scan] = {}  # per scanner, its last scan mapped
        self._missing: dict[str, str] = {}  # scanners out of the fused grid, and why
        self._refused = 0  # scans refused as too costly since the last one mapped
        self._built_seen = 0
        # A fused grid is in the robot's frame, whatever frame each scan is in; one unnamed
        # scanner's grids are in its scans' frame unless --frame-id names one.
        self._frame_id = settings.frame_id or (FUSED_FRAME if settings.scanners else "laser")
        self._frame_of_scan = not (settings.frame_id or settings.scanners)
        ox, oy = spec.origin
        self._position = (ox, oy, 0.0)
        self._lock = threading.Lock()  # guards the counters below for status_fields()
        self.scans_in = 0
        self.rejected: dict[str, int] = {}
        self.errors = 0
        self.traced = 0  # scans answered by tracing while their table was being built
        self.uncorrected = 0  # scans taken moving, mapped uncorrected while their fan was built
        self.stale = False
        self.stale_reason = ""
        self._grid_seq = -1
        self._last_scan_seq = -1
        self._build_ns = Timings()  # the kernel's time per scan, the last scans only

    # --- time --------------------------------------------------------------------------

    def start(self, now_ns: int) -> None:
        """Start-up counts as every scanner's valid scan: none is missing before the timeout."""
        self._last_valid = dict.fromkeys(self.names, now_ns)

    def warm_up(self) -> None:
        """Trace one made-up scan (a full turn of no-echo beams, at the grid's own size) and
        throw its grid away, so the first real scan, traced while its table is built, does
        not also pay for the first call's cold memory (~2x a warm trace)."""
        spec = self.spec
        angles = np.linspace(-np.pi, np.pi, _WARM_BEAMS, endpoint=False, dtype=np.float32)
        ranges = np.full(angles.size, np.inf, dtype=np.float32)
        reach = float(np.hypot(spec.width, spec.height) * spec.resolution) / 2
        traced_grid(ranges, angles, spec, limits=(0.0, reach, reach))

    def wait_s(self, now_ns: int) -> float | None:
        """Seconds until the next :meth:`tick` can change anything (None: none can, stale)."""
        if self.stale:
            return None
        due = min(self._last_valid[n] for n in self.fusion.held or self.names)
        return (due + self._timeout_ns - now_ns) / 1e9

    def tick(self, *, now_ns: int, wall_ns: int) -> Step:
        """Drop the scanners silent for ``stale_timeout`` at ``now_ns``."""
        return self._expire(set(), now_ns, wall_ns)

    def token(self, source: str, present: bool, *, now_ns: int, wall_ns: int) -> Step:
        """Scanner ``source``'s liveliness token appeared (True) or went away (False): gone, it
        drops out at once and stays out until its token is back."""
        self.admission.token(source, present)
        return Step() if present else self._expire({source}, now_ns, wall_ns)

    # --- odometry (any thread) -----------------------------------------------------------

    def odometry(self, odom: Odometry, *, wall_ns: int) -> Step:
        return _noted(self.motion.odometry(odom, wall_ns))

    def odometry_payload(self, payload: bytes, *, wall_ns: int) -> Step:
        return _noted(self.motion.odometry_payload(payload, wall_ns))

    def odometry_refused(self, kind: str, detail: str) -> Step:
        return _noted(self.motion.refuse(kind, detail))

    # --- a scan --------------------------------------------------------------------------

    def scan(
        self, payload: bytes, source: str, *, arrived_ns: int, now_ns: int, wall_ns: int
    ) -> Step:
        """Scanner ``source``'s payload, arrived at ``arrived_ns``, taken at ``now_ns``."""
        # A late take (a loaded machine) changes nothing: what was silent for the timeout
        # before this scan arrived goes missing (or stale) first, its cost judged then.
        step = self._expire(set(), arrived_ns, wall_ns)
        taken = _Taken(source, arrived_ns, now_ns, self._stopwatch())
        if (mapped_at := self._map(payload, taken, wall_ns, step)) is not None:
            self._last_valid[source] = mapped_at
        return step

    def _map(self, payload: bytes, taken: _Taken, wall_ns: int, step: Step) -> int | None:
        """One scan through :data:`STAGES`; when it was mapped (on the monotonic clock), None
        if it was refused or could not be mapped."""
        source, fusion = taken.source, self.fusion
        # admit
        scan = self.admission.admit(payload, source, wall_ns)
        if isinstance(scan, tuple):
            step.extend(self._reject(source, *scan))
            return None
        cache = fusion.caches[source]
        cached = fusion.cached(source, scan)
        if (why := self.admission.affordable(scan, cached, source, taken.arrived_ns)) is not None:
            self._refused += 1
            step.extend(self._reject(source, *why))
            return None
        try:
            # filter: mixed pixels and speckles become no data
            scan = self.filters.apply(scan)
            t0 = self._stopwatch()
            traced = cache.traced
            mapped = map_scan(self.motion, fusion, self.layers, source, scan)
            t1 = self._stopwatch()
            # outputs: the grid and its age layer
            odom = mapped.placed.odom_pose()
            step.grids.append(self._grid(scan, mapped.data, odom, mapped.age))
        except Exception as e:  # a bug must not stop the map: count it and carry on
            with self._lock:
                self.errors += 1
            step.lost.append((source, "error"))
            step.notes.append(
                Note("error", logging.ERROR, "could not map scan %d: %r", (scan.seq, e))
            )
            return None
        if (built := sum(c.built for c in fusion.caches.values())) != self._built_seen:
            self._built_seen = built
            step.tables_built = True  # building a table peaks at ~3x its size
        mapped_at = taken.now_ns + (t1 - taken.started)  # valid from now (cheap if cached)
        # its table asked for now: the next scans of these angles will be cheap
        if cached or fusion.cached(source, scan):
            self.admission.mapped_cheap(source, mapped_at)
        self._newest[source] = scan
        if self._missing.pop(source, None) is not None and source:  # (a name to log)
            step.notes.append(Note(f"back:{source}", logging.INFO, "scanner %s is back", (source,)))
        self._refused = 0
        step.mapped = True
        with self._lock:
            self.scans_in += 1
            self.traced += cache.traced != traced
            self.uncorrected += mapped.uncorrected
            self._build_ns.add(t1 - t0)
            resumed = self.stale
            self.stale = False
            self.stale_reason = ""
        if resumed:
            step.notes.append(
                Note("resumed", logging.INFO, "resumed: mapping scans again (scan %d)", (scan.seq,))
            )
        return mapped_at

    def _reject(self, source: str, kind: str, detail: str) -> Step:
        with self._lock:
            self.rejected[kind] = self.rejected.get(kind, 0) + 1
        step = _noted(Note(kind, logging.WARNING, "rejected scan (kind=%s): %s", (kind, detail)))
        step.lost.append((source, kind))
        return step

    # --- scanners dropping out -----------------------------------------------------------

    def _expire(self, gone: set[str], now_ns: int, wall_ns: int) -> Step:
        """Drop the scanners gone or silent for ``stale_timeout`` at ``now_ns``; the grid of
        the rest at once, or the stale grid when none is left."""
        step = Step()
        fusion = self.fusion
        timeout = self.settings.stale_timeout
        dropped = False
        for n in self.names:
            if n in gone:
                why = (
                    "its liveliness token went away"
                    if n
                    else "the scanner's liveliness token went away"
                )
            elif now_ns - self._last_valid[n] >= self._timeout_ns and n not in self._missing:
                why = f"no valid scan for {timeout:g} s"
            else:
                continue
            self._missing[n] = why
            if n in fusion.held:
                fusion.drop(n)
                dropped = True
                if n:  # (the unnamed scanner has no name to log: its absence is the stale's)
                    step.notes.append(
                        Note(f"missing:{n}", logging.WARNING, "scanner %s missing: %s", (n, why))
                    )
        if fusion.held:
            if dropped:
                newest = max((self._newest[n] for n in fusion.held), key=lambda s: s.stamp_ns)
                step.grids.append(self._grid(newest, fusion.grid()))
        # (the unnamed scanner's reason is the stale reason itself: a later one replaces it)
        elif (not self.stale and (gone or all(n in self._missing for n in self.names))) or (
            "" in gone
        ):
            self._go_stale(self._stale_reason(bool(gone)), wall_ns, step)
        return step

    def _stale_reason(self, gone: bool) -> str:
        """Why no scanner is left: each scanner's reason by its name, or the one unnamed
        scanner's own (it has no name); the scans refused as too costly meanwhile, unless a
        token went."""
        refused = f" ({self._refused} refused as too costly)" if self._refused else ""
        if "" in self._missing:
            return self._missing[""] + ("" if gone else refused)
        whys = "; ".join(f"{n}: {self._missing.get(n, '?')}" for n in self.names)
        return f"no scanner fresh ({whys}){refused}"

    def _go_stale(self, reason: str, wall_ns: int, step: Step) -> None:
        """One all-unknown stale grid (once per stale spell; a later reason is noted)."""
        with self._lock:
            was, self.stale, self.stale_reason = self.stale, True, reason
        if was:
            return
        data = np.full(self.spec.size, self.spec.values.unknown, dtype=np.int8)
        step.grids.append(self._grid(None, data, stamp_ns=wall_ns))
        step.notes.append(
            Note("stale", logging.WARNING, "stale: %s; published an all-unknown grid", (reason,))
        )

    # --- outputs -------------------------------------------------------------------------

    def sources(self) -> dict[str, str]:
        """Each named scanner: "fresh" (its newest scan is in the grid) or "missing"."""
        held = self.fusion.held
        return {n: "fresh" if n in held else "missing" for n in self.names if n}

    def _grid(
        self,
        scan: Scan | None,
        data: Cells,
        odom: OdomPose | None = None,
        age: Ages | None = None,
        stamp_ns: int = 0,
    ) -> Publish:
        """The grid of ``scan`` (placed at odometry pose ``odom``, with the age layer ``age``),
        or (None) an all-unknown stale grid stamped ``stamp_ns``."""
        with self._lock:
            self._grid_seq += 1
            if scan is not None:
                self._last_scan_seq = scan.seq
                if self._frame_of_scan:
                    self._frame_id = scan.frame_id
        spec = self.spec
        grid = Grid(
            seq=self._grid_seq,
            stamp_ns=scan.stamp_ns if scan is not None else stamp_ns,
            frame_id=self._frame_id,
            resolution=spec.resolution,
            width=spec.width,
            height=spec.height,
            position=self._position,
            data=data,
            values=spec.values,
            scan_seq=self._last_scan_seq,
            stale=scan is None,
            sources=self.sources(),
            odom=odom,
        )
        layer = None
        if age is not None:
            layer = GridAge(
                seq=grid.seq,
                stamp_ns=grid.stamp_ns,
                width=grid.width,
                height=grid.height,
                unit_s=AGE_UNIT_S,
                age=age,
            )
        return Publish(grid, layer, self._costmap_of(grid))

    def _costmap_of(self, grid: Grid) -> Callable[[], Grid] | None:
        """The costmap of ``grid``, made when called (at most once), by the layer feeding it."""
        maker = next((la for la in self.layers if "costmap" in la.feeds), None)
        if maker is None:
            return None

        @functools.cache
        def made() -> Grid:
            if (out := maker.make(grid)) is None:
                raise ValueError(f"layer {maker.name} feeds the costmap and made none")
            return out

        return made

    # --- status (any thread) -------------------------------------------------------------

    def status_fields(self) -> dict[str, Any]:
        """The core's MapperStatus fields (common/status.py declares the same names)."""
        with self._lock:
            fields: dict[str, Any] = {
                "scans_in": self.scans_in,
                "rejected": dict(self.rejected),
                "errors": self.errors,
                "build_ms_p50": self._build_ns.percentile_ms(50),
                "build_ms_p99": self._build_ns.percentile_ms(99),
                "traced": self.traced,
                "uncorrected": self.uncorrected,
                "stale": self.stale,
                "stale_reason": self.stale_reason,
                "last_scan_seq": self._last_scan_seq,
                "grid_seq": self._grid_seq,
            }
        fields["tables_built"] = sum(c.built for c in self.fusion.caches.values())
        fields["sources"] = self.sources()
        for layer in self.layers:
            fields |= layer.status()
        return fields | self.motion.status_fields() | self.filters.status()


def map_scan(
    motion: RobotMotion, fusion: Fusion, layers: Sequence[Layer], source: str, scan: Scan
) -> Mapped:
    """The middle of :data:`STAGES` for one admitted, filtered scan of scanner ``source``."""
    # place: each beam by its time and its scanner's mount (the scan prepared once for its spec)
    spec = fusion.spec_of(source)
    ready = prepare(scan, spec)
    placed = motion.place(scan)
    again = motion.replace(source, scan, placed, fusion.held)
    # fuse: with every other fresh scanner's newest
    waited = fusion.fans[source].waited
    data = fusion.fuse(source, scan, motion=placed.beams, ready=ready, again=again)
    # layers: each in turn over the fused grid
    uncorrected = fusion.fans[source].waited != waited  # (its fan table on its way)
    mapped = Mapped(data, scan.stamp_ns, ready, spec, placed, uncorrected=uncorrected)
    for layer in layers:
        layer.update(mapped)
    return mapped


def _noted(note: Note | None) -> Step:
    return Step(notes=[note] if note is not None else [])
