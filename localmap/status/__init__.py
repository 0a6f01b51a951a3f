"""``localmap status``: every localmap service on the network, on one screen.

A service is found by its liveliness token (``<prefix>/alive/<role>``) or by its status
(``<prefix>/status/<role>``, once a second). :func:`collect` listens for one status period and
returns what it saw; :func:`render` turns that into the table. The viewer reuses
:func:`key_figures` so the page and the terminal name the same numbers.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import zenoh

from common.keys import Keys
from common.messages import MessageError, Status, decode_status

# A status older than this (the services publish once a second) is shown as stale.
STATUS_STALE_S = 3.0


@dataclass(slots=True)
class Service:
    """What is known about one role."""

    role: str
    alive: bool | None = None  # None: no liveliness information
    status: Status | None = None
    received: float | None = None  # time.monotonic() when the status arrived

    def age(self, now: float) -> float | None:
        return None if self.received is None else max(0.0, now - self.received)


def _num(f: dict[str, Any], key: str) -> Any:
    v = f.get(key)
    return v if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def _fmt(v: Any, unit: str = "", digits: int = 0) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}{unit}"
    return f"{v}{unit}"


def key_figures(status: Status | None) -> list[tuple[str, str]]:
    """The figures that matter for a role, as (label, text) pairs, read defensively."""
    if status is None:
        return []
    f = status.fields
    if status.role == "scanner":
        return [
            ("rate", _fmt(_num(f, "rate_hz"), " Hz", 1)),
            ("scans", _fmt(_num(f, "scans"))),
            ("dropped", _fmt(_num(f, "dropped"))),
            ("checksum", _fmt(_num(f, "checksum_errors"))),
            ("framing", _fmt(_num(f, "framing_errors"))),
            ("timeouts", _fmt(_num(f, "timeouts"))),
            ("reconnects", _fmt(_num(f, "reconnects"))),
        ]
    if status.role == "mapper":
        p50, p99 = _num(f, "build_ms_p50"), _num(f, "build_ms_p99")
        build = "-" if p50 is None else f"{p50:.2f}/{_fmt(p99, '', 2)} ms"
        rejected = _num(f, "rejected_total")
        if rejected is None and isinstance(f.get("rejected"), dict):
            rejected = sum(v for v in f["rejected"].values() if isinstance(v, int))
        return [
            ("rate", _fmt(_num(f, "rate_hz"), " Hz", 1)),
            ("scans", _fmt(_num(f, "scans_in"))),
            ("grids", _fmt(_num(f, "grids_out"))),
            ("dropped", _fmt(_num(f, "dropped"))),
            ("rejected", _fmt(rejected)),
            ("build p50/p99", build),
        ]
    if status.role == "viewer":
        return [
            ("clients", _fmt(_num(f, "clients"))),
            ("grids", _fmt(_num(f, "grids_in"))),
            ("sent", _fmt(_num(f, "frames_sent"))),
            ("skipped", _fmt(_num(f, "frames_skipped"))),
        ]
    out = []
    for k, v in f.items():
        if _num(f, k) is not None:
            out.append((k, _fmt(v, "", 2)))
    return out[:8]


def problem(svc: Service, now: float) -> str:
    """Why this service needs attention, or ``""``."""
    if svc.alive is False:
        return "gone (liveliness lost)"
    age = svc.age(now)
    if svc.status is None:
        return "no status yet"
    if age is not None and age > STATUS_STALE_S:
        return f"status {age:.0f} s old"
    f = svc.status.fields
    if f.get("stale") is True:
        reason = f.get("stale_reason")
        return f"map stale: {reason}" if isinstance(reason, str) and reason else "map stale"
    if svc.role == "scanner" and svc.status.state not in ("streaming",):
        err = f.get("last_error")
        return f"{svc.status.state}: {err}" if isinstance(err, str) and err else ""
    return ""


def render(services: Iterable[Service], now: float, *, prefix: str) -> str:
    """One screen: a row per role, then one line per problem."""
    rows = sorted(services, key=lambda s: s.role)
    if not rows:
        return f"no localmap service found under prefix {prefix!r}\n"
    head = ("role", "alive", "state", "age", "figures")
    table: list[tuple[str, ...]] = []
    for s in rows:
        alive = {True: "yes", False: "GONE", None: "?"}[s.alive]
        age = s.age(now)
        table.append(
            (
                s.role,
                alive,
                s.status.state if s.status else "-",
                "-" if age is None else f"{age:.1f} s",
                "  ".join(f"{k} {v}" for k, v in key_figures(s.status)),
            )
        )
    widths = [max(len(r[i]) for r in (head, *table)) for i in range(len(head) - 1)]
    lines = [f"localmap services under {prefix!r}:"]
    for r in (head, *table):
        cells = [c.ljust(w) for c, w in zip(r[:-1], widths, strict=True)]
        lines.append("  ".join([*cells, r[-1]]).rstrip())
    for s in rows:
        if why := problem(s, now):
            lines.append(f"! {s.role}: {why}")
    return "\n".join(lines) + "\n"


@dataclass(slots=True)
class Collector:
    """Thread-safe accumulator of liveliness and status samples (Zenoh callback threads)."""

    keys: Keys
    clock: Callable[[], float] = time.monotonic
    services: dict[str, Service] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def _role(self, key: str) -> str:
        return key.rsplit("/", 1)[-1]

    def _svc(self, role: str) -> Service:
        if role not in self.services:
            self.services[role] = Service(role)
        return self.services[role]

    def on_alive(self, sample: zenoh.Sample) -> None:
        role = self._role(str(sample.key_expr))
        with self.lock:
            self._svc(role).alive = sample.kind != zenoh.SampleKind.DELETE

    def on_status(self, sample: zenoh.Sample) -> None:
        try:
            status = decode_status(sample.payload.to_bytes())
        except MessageError:
            return
        with self.lock:
            svc = self._svc(status.role or self._role(str(sample.key_expr)))
            svc.status = status
            svc.received = self.clock()

    def snapshot(self) -> list[Service]:
        with self.lock:
            return [Service(s.role, s.alive, s.status, s.received) for s in self.services.values()]

    def complete(self) -> bool:
        """Every service known to be alive has reported a status."""
        with self.lock:
            return bool(self.services) and all(
                s.status is not None for s in self.services.values() if s.alive is not False
            )


def watch(session: zenoh.Session, keys: Keys) -> tuple[Collector, list[Any]]:
    """Start collecting; the returned handles must be undeclared by the caller."""
    c = Collector(keys)
    handles: list[Any] = [
        session.liveliness().declare_subscriber(keys.alive_all, c.on_alive, history=True),
        session.declare_subscriber(keys.status_all, c.on_status),
    ]
    return c, handles


def collect(session: zenoh.Session, keys: Keys, wait: float = 1.5) -> list[Service]:
    """Listen for up to ``wait`` s (a status period and a half), less if everyone reported."""
    c, handles = watch(session, keys)
    try:
        deadline = time.monotonic() + wait
        # Liveliness history arrives first; give it a moment before judging "complete".
        time.sleep(min(0.2, wait))
        while time.monotonic() < deadline and not c.complete():
            time.sleep(0.05)
        return c.snapshot()
    finally:
        for h in handles:
            h.undeclare()
