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

from common.door import STATUS_DOOR, Door
from common.keys import Keys
from common.messages import MessageError, Status
from common.status import STATUS_STALE_S, RoleStatus, StatusError, receive_status


@dataclass(slots=True)
class Service:
    """What is known about one role."""

    role: str
    alive: bool | None = None  # None: no liveliness information
    status: Status | None = None
    received: float | None = None  # time.monotonic() when the status arrived
    typed: RoleStatus | None = None  # the status read with its role's definition, if known
    seen: float | None = None  # time.monotonic() of the last status or liveliness change

    def age(self, now: float) -> float | None:
        return None if self.received is None else max(0.0, now - self.received)


def _generic(status: Status) -> list[tuple[str, str]]:
    """A role this version does not know: its numeric fields, as they are."""
    out = []
    for k, v in status.fields.items():
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            out.append((str(k), f"{v:.2f}" if isinstance(v, float) else str(v)))
    return out[:8]


def key_figures(svc: Service | None) -> list[tuple[str, str]]:
    """The figures that matter for a role, as (label, text) pairs."""
    if svc is None or svc.status is None:
        return []
    if svc.typed is not None:
        return svc.typed.figures()
    return _generic(svc.status)


def problem(svc: Service, now: float) -> str:
    """Why this service needs attention, or ``""``."""
    if svc.alive is False:
        return "gone (liveliness lost)"
    age = svc.age(now)
    if svc.status is None:
        return "no status yet"
    if age is not None and age > STATUS_STALE_S:
        return f"status {age:.0f} s old"
    return svc.typed.problem() if svc.typed is not None else ""


def printable(text: str) -> str:
    """``text`` safe for a terminal: control characters (ESC, BEL, C1 …) shown escaped, so a
    status cannot set the title, write the clipboard (OSC 52) or move the cursor."""
    return "".join(
        c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in text
    )


def render(services: Iterable[Service], now: float, *, prefix: str, where: str = "") -> str:
    """One screen: a row per role, then one line per problem. ``where`` (the session's
    endpoint, for instance) is named when nothing was found."""
    rows = sorted(services, key=lambda s: s.role)
    if not rows:
        at = f" ({where})" if where else ""
        return f"no localmap service found under prefix {prefix!r}{at}\n"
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
                "  ".join(f"{k} {v}" for k, v in key_figures(s)),
            )
        )
    lines = [f"localmap services under {prefix!r}:"]
    table = [tuple(printable(c) for c in row) for row in table]
    widths = [max(len(r[i]) for r in (head, *table)) for i in range(len(head) - 1)]
    for r in (head, *table):
        cells = [c.ljust(w) for c, w in zip(r[:-1], widths, strict=True)]
        lines.append("  ".join([*cells, r[-1]]).rstrip())
    for s in rows:
        if why := problem(s, now):
            lines.append(printable(f"! {s.role}: {why}"))
    lines += ledger_lines(rows)
    return "\n".join(lines) + "\n"


def ledger_lines(rows: Iterable[Service]) -> list[str]:
    """The loss ledger (common.ledger) of every service that reports one: a line per stream
    and end, the stream first, so a stream's producer and its consumers stand together."""
    entries = sorted(
        (name, s.role, counts.describe())
        for s in rows
        if s.typed is not None
        for name, counts in s.typed.streams.items()
    )
    if not entries:
        return []
    widths = [max(len(printable(e[i])) for e in entries) for i in range(2)]
    return [
        "streams (published / received / gaps / lost by cause):",
        *(
            printable(f"  {name.ljust(widths[0])}  {role.ljust(widths[1])}  {text}")
            for name, role, text in entries
        ),
    ]


# Bounds on what a network can make a consumer remember: roles under one prefix (scanners,
# mapper, viewers, recorders: a robot has a handful), and how long one that went quiet stays.
MAX_ROLES = 32
ROLE_EXPIRY_S = 30.0


def admit(services: dict[str, Service], role: str) -> Service | None:
    """The entry for ``role``, made if there is room; ``None`` past :data:`MAX_ROLES`."""
    svc = services.get(role)
    if svc is None and len(services) < MAX_ROLES:
        svc = services[role] = Service(role)
    return svc


def expire(services: dict[str, Service], now: float) -> list[str]:
    """Forget roles not known to be alive that have said nothing (no status, no liveliness
    change) for :data:`ROLE_EXPIRY_S`; the roles forgotten."""
    old = [
        r
        for r, s in services.items()
        if s.alive is not True and s.seen is not None and now - s.seen > ROLE_EXPIRY_S
    ]
    for r in old:
        del services[r]
    return old


@dataclass(slots=True)
class Collector:
    """Thread-safe accumulator of liveliness and status samples (Zenoh callback threads)."""

    keys: Keys
    clock: Callable[[], float] = time.monotonic
    services: dict[str, Service] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)
    rejected: int = 0  # status payloads that did not fit their key's role, or their door
    door: Door = field(default_factory=lambda: Door(STATUS_DOOR))

    def _role(self, key: str) -> str:
        return key.rsplit("/", 1)[-1]

    def on_alive(self, sample: zenoh.Sample) -> None:
        role = self._role(str(sample.key_expr))
        with self.lock:
            if (svc := admit(self.services, role)) is not None:
                svc.alive = sample.kind != zenoh.SampleKind.DELETE
                svc.seen = self.clock()

    def on_status(self, sample: zenoh.Sample) -> None:
        if self.door.refusal(len(sample.payload)) is not None:  # never copied nor read
            with self.lock:
                self.rejected += 1
            return
        try:
            status, typed = receive_status(str(sample.key_expr), sample.payload.to_bytes())
        except (MessageError, StatusError):
            with self.lock:
                self.rejected += 1
            return
        with self.lock:
            svc = admit(self.services, status.role)
            if svc is None:
                self.rejected += 1
                return
            svc.status = status
            svc.typed = typed
            svc.received = svc.seen = self.clock()

    def snapshot(self) -> list[Service]:
        with self.lock:
            expire(self.services, self.clock())
            return [
                Service(s.role, s.alive, s.status, s.received, s.typed, s.seen)
                for s in self.services.values()
            ]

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
