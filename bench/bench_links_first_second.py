"""What a subscriber never gets of a fresh publisher's stream, in each way the services can meet,
and when: relative to the publisher's session start and to its link events (a transport opened
or closed, as ``session.info`` reports them), under the conditions the suite's losses were
blamed on.

The subscriber runs first (as a test's subscriber or a running viewer does); then a publisher
process opens its session and at once puts numbered messages (express, the drop policy: as the
scanner and the mapper publish). The subscriber counts, by seq: the head it never saw (what was
put before the publisher could reach it: a late joiner's loss, not a gap), the seqs after the
first one received that never came (gaps and tail), repeats and reorderings. The publisher
notes each put made while its matching status said no subscriber. Set-ups, each in fresh
processes on loopback, multicast scouting off:

- ``gossip``: peers of a router with gossip (the services' default rendezvous);
- ``clients``: clients of the router (the system tests' set-up: all data router-relayed);
- ``clients-inproc``: the same, the router in the subscriber's process (as a test's router);
- ``p2p``: two peers, the publisher connecting to the subscriber, no router;
- ``router-no-gossip``: peers of a router whose gossip is off;
- ``no-gossip``: peers of a router, gossip off everywhere.

    python bench/bench_links_first_second.py [--rounds 5] [--write]

(``--role`` runs this file as one of a run's processes.)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import statistics
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import zenoh

from bench.common import Hogs, machine, report
from common.router import LoopbackRouter, free_port, router_config
from common.zenoh_setup import TX_QUEUE, TX_QUEUE_BATCHES, ZenohOptions, open_session

TITLE = "A fresh publisher's stream: what each set-up loses"
KEY = "bench/first"
BULK_KEY = "bench/bulk"  # what else shares the link: a grid's burst after each scan
HEAD = struct.Struct("<qq")  # seq, monotonic ns of the put
IN_PROCESS = "clients-inproc"
ZENOH_DEFAULT_BATCHES = 2  # Zenoh's own data queue (a stock router's)
SCAN = 7122  # a UG01 scan's bytes
GRID, AGE = 90_000, 180_000


@dataclass(frozen=True)
class Stream:
    """What a run streams, and what happens meanwhile."""

    rate: float = 200.0  # ticks a second
    seconds: float = 2.0
    size: int = SCAN  # the numbered message's bytes
    burst: int = 1  # numbered messages a tick
    bulk: tuple[int, ...] = ()  # then these, on BULK_KEY (a grid and its age layer)
    batches: int = TX_QUEUE_BATCHES  # every session's data queue
    router_batches: int | None = None  # the router's, if not the same
    stall: tuple[float, float] | None = None  # (at s, for ms): the subscriber's process stopped
    churn: int = 0  # sessions that join, declare and leave while it streams


class Router(LoopbackRouter):
    """The loopback router, with each link's data queue of ``batches``."""

    def __init__(self, port: int | None = None, *, gossip: bool = True, batches: int) -> None:
        super().__init__(port, gossip=gossip)
        self.batches = batches

    def open(self) -> Router:
        conf = router_config(ZenohOptions(listen=(self.endpoint,), multicast_scouting=False))
        conf.insert_json5("scouting/gossip/enabled", json.dumps(self.gossip))
        conf.insert_json5(TX_QUEUE, str(self.batches))
        self._session = zenoh.open(conf)
        return self


def options(setup: str, role: str, router: str, sub_listen: str, batches: int) -> ZenohOptions:
    """The session options of ``role`` in ``setup``."""
    if setup in ("clients", IN_PROCESS):
        opts = ZenohOptions(mode="client", connect=(router,))
    elif setup == "p2p":
        opts = (
            ZenohOptions(mode="peer", listen=(sub_listen,))
            if role == "sub"
            else ZenohOptions(mode="peer", connect=(sub_listen,))
        )
    else:
        cfg = ("scouting/gossip/enabled:false",) if setup == "no-gossip" else ()
        opts = ZenohOptions(connect=(router,), cfg=cfg)  # a peer, as with -e ROUTER
    return dataclasses.replace(
        opts, multicast_scouting=False, cfg=(*opts.cfg, f"{TX_QUEUE}:{batches}")
    )


class Events:
    """Transports opened and closed, with their monotonic time (ns)."""

    def __init__(self, session: zenoh.Session) -> None:
        self._lock = threading.Lock()
        self.items: list[tuple[int, str, str]] = []  # ns, open|close, zid
        self._listener = session.info.declare_transport_events_listener(self._on, history=True)

    def _on(self, event: Any) -> None:
        kind = "open" if event.kind == zenoh.SampleKind.PUT else "close"
        with self._lock:
            self.items.append((time.monotonic_ns(), kind, str(event.transport.zid)))

    def dump(self) -> list[tuple[int, str, str]]:
        with self._lock:
            return list(self.items)


def run_sub(opts: ZenohOptions, router_port: int | None, batches: int) -> None:
    router = Router(router_port, batches=batches).open() if router_port else None
    got: list[int] = []
    lock = threading.Lock()

    def on(sample: zenoh.Sample) -> None:
        seq, _ = HEAD.unpack_from(sample.payload.to_bytes())
        with lock:
            got.append(seq)

    session = open_session(opts)
    events = Events(session)
    subs = [session.declare_subscriber(KEY, on)]
    subs.append(session.declare_subscriber(BULK_KEY, lambda _s: None))
    print(json.dumps({"ready": str(session.info.zid())}), flush=True)
    sys.stdin.readline()  # the publisher is done: what was on its way has arrived
    for s in subs:
        s.undeclare()
    with lock:
        out = list(got)
    print(json.dumps({"got": out, "events": events.dump()}), flush=True)
    session.close()
    if router is not None:
        router.close()


def run_pub(opts: ZenohOptions, spec: Stream) -> None:
    t_open = time.monotonic_ns()
    session = open_session(opts)
    events = Events(session)
    drop = zenoh.CongestionControl.DROP
    pub = session.declare_publisher(KEY, express=True, congestion_control=drop)
    bulk_pub = session.declare_publisher(BULK_KEY, express=True, congestion_control=drop)
    pad = bytes(max(0, spec.size - HEAD.size))
    bulk = [bytes(n) for n in spec.bulk]
    puts: list[int] = []
    unmatched: list[int] = []  # seqs put while Zenoh knew of no subscriber
    start = time.monotonic()
    for seq in range(round(spec.rate * spec.seconds) * spec.burst):
        delay = start + (seq // spec.burst) / spec.rate - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        now = time.monotonic_ns()
        status: Any = pub.matching_status  # a MatchingStatus, whatever the stub says
        if not status.matching:
            unmatched.append(seq)
        pub.put(HEAD.pack(seq, now) + pad)
        puts.append(now)
        for payload in bulk:
            bulk_pub.put(payload)
    time.sleep(0.3)  # the last puts leave before the session closes
    out = {"open": t_open, "puts": puts, "unmatched": unmatched, "events": events.dump()}
    pub.undeclare()
    bulk_pub.undeclare()
    print(json.dumps(out), flush=True)
    session.close()


def run_churn(opts: ZenohOptions, joins: int) -> None:
    """Sessions that join, declare what a starting service declares (a subscriber on the
    stream's key, a publisher, a queryable, liveliness tokens) and leave, one after another."""
    for i in range(joins):
        session = open_session(opts)
        handles: list[Any] = [session.declare_subscriber(KEY, lambda _s: None)]
        handles.append(session.declare_publisher(f"{KEY}/churn/{i}"))
        handles.append(session.declare_queryable(f"{KEY}/q/{i}", lambda _q: None))
        handles += [session.liveliness().declare_token(f"bench/alive/{i}/{k}") for k in range(20)]
        time.sleep(0.1)
        for h in handles:
            h.undeclare()
        session.close()
    print(json.dumps({"joins": joins}), flush=True)


@dataclass
class Run:
    """One stream, as both ends saw it."""

    sent: int
    seqs: list[int]
    pub: dict[str, Any]
    sub_zid: str

    @property
    def head(self) -> int:
        """Seqs put before the first one received."""
        return min(self.seqs) if self.seqs else self.sent

    @property
    def missing(self) -> list[int]:
        """Seqs after the first one received that never came (gaps and tail)."""
        seen = set(self.seqs)
        return [s for s in range(self.head, self.sent) if s not in seen]

    @property
    def repeats(self) -> int:
        return len(self.seqs) - len(set(self.seqs))

    @property
    def reordered(self) -> int:
        return sum(1 for a, b in zip(self.seqs, self.seqs[1:], strict=False) if b < a)

    def put_ms(self, seq: int) -> float:
        """When ``seq`` was put, in ms after the publisher's open call."""
        return float(self.pub["puts"][seq] - self.pub["open"]) / 1e6

    def direct_ms(self) -> float | None:
        """When the publisher's transport to the subscriber opened (ms after its open call)."""
        for ns, kind, zid in self.pub["events"]:
            if kind == "open" and zid == self.sub_zid:
                return float(ns - self.pub["open"]) / 1e6
        return None

    @property
    def closes(self) -> int:
        """The publisher's transports to the subscriber that closed during the run."""
        return sum(1 for _, k, zid in self.pub["events"] if k == "close" and zid == self.sub_zid)


def _child(role: str, setup: str, router: str, sub_listen: str, extra: Sequence[str]) -> Any:
    return subprocess.Popen(
        [sys.executable, __file__, "--role", role, "--setup", setup, "--router", router,
         "--sub-listen", sub_listen, *extra],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )  # fmt: skip


def one(setup: str, spec: Stream) -> Run:
    """A subscriber, then a publisher (and churn), in fresh processes; both ends' records."""
    gossip = setup not in ("no-gossip", "router-no-gossip")
    router = Router(gossip=gossip, batches=spec.router_batches or spec.batches)
    sub_listen = f"tcp/127.0.0.1:{free_port()}"
    extra = ["--spec", json.dumps(dataclasses.asdict(spec))]
    if setup not in ("p2p", IN_PROCESS):
        router.open()
    try:
        in_sub = ["--router-port", str(router.port)] if setup == IN_PROCESS else []
        sub = _child("sub", setup, router.endpoint, sub_listen, [*extra, *in_sub])
        assert sub.stdout is not None and sub.stdin is not None
        sub_zid = json.loads(sub.stdout.readline())["ready"]
        pub = _child("pub", setup, router.endpoint, sub_listen, extra)
        churn = _child("churn", setup, router.endpoint, sub_listen, extra) if spec.churn else None
        if spec.stall is not None:
            time.sleep(spec.stall[0])
            sub.send_signal(signal.SIGSTOP)
            time.sleep(spec.stall[1] / 1000)
            sub.send_signal(signal.SIGCONT)
        pub_out = json.loads(pub.communicate(timeout=spec.seconds + 60)[0])
        if churn is not None:
            churn.communicate(timeout=60)
        sub.stdin.write("done\n")
        sub.stdin.flush()
        sub_out = json.loads(sub.stdout.readline())
        sub.wait(10)
    finally:
        router.close()
    return Run(len(pub_out["puts"]), sub_out["got"], pub_out, sub_zid)


@dataclass(frozen=True)
class Case:
    name: str
    setups: tuple[str, ...]
    spec: Stream


ALL = ("gossip", "clients", IN_PROCESS, "p2p", "router-no-gossip", "no-gossip")
RELAYED = ("clients", IN_PROCESS, "gossip")
GRIDS = Stream(rate=10, seconds=3, size=GRID, burst=6)  # six grid-sized puts, 10 times a second
MIXED = Stream(rate=50, seconds=3, bulk=(GRID, AGE), stall=(1.0, 150))  # the soak's streams
CASES = (
    Case("scans, 200 Hz", ALL, Stream()),
    Case("scans, 200 Hz, 10 sessions join and leave", RELAYED, Stream(churn=10, seconds=3)),
    Case("6 grids a tick, 10 Hz, 16 batches (ours)", RELAYED, GRIDS),
    Case(
        "6 grids a tick, 10 Hz, 2 batches (Zenoh's)",
        RELAYED,
        dataclasses.replace(GRIDS, batches=ZENOH_DEFAULT_BATCHES),
    ),
    Case(
        "6 grids a tick, 10 Hz, 16 batches, the router 2 (a stock router's)",
        ("clients", IN_PROCESS),
        dataclasses.replace(GRIDS, router_batches=ZENOH_DEFAULT_BATCHES),
    ),
    Case(
        "scans + grid and age layer, 50 Hz, router stopped 150 ms, 16 batches",
        (IN_PROCESS,),
        MIXED,
    ),
    Case(
        "scans + grid and age layer, 50 Hz, router stopped 150 ms, 2 batches",
        (IN_PROCESS,),
        dataclasses.replace(MIXED, batches=ZENOH_DEFAULT_BATCHES),
    ),
)


def _range(values: list[float], fmt: str) -> str:
    return f"{min(values):{fmt}}..{max(values):{fmt}}" if values else "-"


def row(case: Case, setup: str, runs: list[Run]) -> str:
    med = statistics.median
    heads = [r.head for r in runs]
    directs = [d for d in (r.direct_ms() for r in runs) if d is not None]
    lost_at = [r.put_ms(s) for r in runs for s in r.missing]
    vs_direct = [
        r.put_ms(s) - d for r in runs if (d := r.direct_ms()) is not None for s in r.missing
    ]
    head_unmatched = sum(len(set(r.pub["unmatched"]) & set(range(r.head))) for r in runs)
    lost = [len(r.missing) for r in runs]
    sent = runs[0].sent
    return (
        f"| {case.name} | {setup} | {med(heads):g} of {sent} ({sum(heads)}; "
        f"{head_unmatched} unmatched) | {f'{med(directs):.0f} ms' if directs else '-'} "
        f"| {sum(lost)} ({sum(1 for n in lost if n)} of {len(runs)} runs) "
        f"| {_range(lost_at, '.0f')} | {_range(vs_direct, '+.0f')} "
        f"| {sum(r.repeats for r in runs)} / {sum(r.reordered for r in runs)} "
        f"| {sum(r.closes for r in runs)} |"
    )


def conclusions(cases: Sequence[Case], runs: dict[tuple[str, str], list[Run]]) -> list[str]:
    """What the rows say, from the counts (so that a rewrite of the section stays true)."""

    def lost(pred: Any) -> int:
        return sum(
            len(r.missing) for c in cases for s in c.setups if pred(c, s) for r in runs[(c.name, s)]
        )

    ours = lost(lambda c, s: c.spec.batches == TX_QUEUE_BATCHES and not c.spec.router_batches)
    theirs = lost(lambda c, s: c.spec.batches != TX_QUEUE_BATCHES or c.spec.router_batches)
    heads = [
        (r.head, len(set(r.pub["unmatched"]) & set(range(r.head))))
        for c in cases
        for s in c.setups
        if s in ("gossip", "p2p", "clients", IN_PROCESS)
        for r in runs[(c.name, s)]
    ]
    head_lost = sum(h for h, _ in heads)
    head_unmatched = sum(u for _, u in heads)
    silent = [
        s
        for c in cases
        for s in c.setups
        if s in ("no-gossip", "router-no-gossip") and all(not r.seqs for r in runs[(c.name, s)])
    ]
    out = [
        f"- With every queue at 16 batches, {ours} messages were lost after the first one "
        f"received, in every set-up and case; with a queue of Zenoh's default 2 somewhere on "
        f"the path (the router's alone, too), {theirs}: the ends of bursts, in any second of "
        "the stream, not only the first.",
        f"- A fresh publisher's head: {head_lost} messages in all were put before the "
        f"subscriber could be reached, {head_unmatched} of them while the publisher's matching "
        "status said no subscriber. A router does not relay between its peers: until a "
        "peer's direct link to the subscriber is up, its puts go nowhere.",
    ]
    if silent:
        out.append(
            f"- {', '.join(sorted(set(silent)))}: nothing arrived at all. Peers of a router "
            "meet only through gossip; with it off, on the router or on the peers, they never "
            "connect and the router relays nothing between them."
        )
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rounds", type=int, default=5, help="runs of each case and set-up")
    ap.add_argument("--cases", help="numbers of the cases to run, e.g. 1,3 (default: all)")
    ap.add_argument("--hogs", type=int, default=0, help="busy processes holding the CPUs")
    ap.add_argument("--write", action="store_true")
    ap.add_argument("--role", choices=("sub", "pub", "churn"), help=argparse.SUPPRESS)
    ap.add_argument("--setup", help=argparse.SUPPRESS)
    ap.add_argument("--router", help=argparse.SUPPRESS)
    ap.add_argument("--sub-listen", help=argparse.SUPPRESS)
    ap.add_argument("--router-port", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--spec", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role:
        raw = json.loads(args.spec)
        spec = Stream(**{**raw, "bulk": tuple(raw["bulk"]), "stall": raw["stall"]})
        opts = options(args.setup, args.role, args.router, args.sub_listen, spec.batches)
        if args.role == "sub":
            run_sub(opts, args.router_port, spec.router_batches or spec.batches)
        elif args.role == "pub":
            run_pub(opts, spec)
        else:
            run_churn(opts, spec.churn)
        return 0
    chosen = [int(n) for n in args.cases.split(",")] if args.cases else range(1, len(CASES) + 1)
    cases = [CASES[n - 1] for n in chosen]
    runs: dict[tuple[str, str], list[Run]] = {}
    with Hogs(args.hogs):
        for _ in range(args.rounds):  # in turns, so that every set-up sees the same machine
            for case in cases:
                for setup in case.setups:
                    r = one(setup, case.spec)
                    runs.setdefault((case.name, setup), []).append(r)
                    print(
                        f"# {case.name} / {setup}: head {r.head}, missing {r.missing[:12]}, "
                        f"direct {r.direct_ms()}, unmatched {r.pub['unmatched'][:8]}",
                        file=sys.stderr,
                        flush=True,
                    )
    lines = [
        f"Measured on {machine()}, {args.hogs} busy processes; {args.rounds} runs of each row, in "
        "turns, each in fresh processes on loopback (`python bench/bench_links_first_second.py`"
        "). A subscriber's process starts first; then a publisher's process opens its session "
        "and at once puts numbered messages (express, the drop policy). Scans are "
        f"{SCAN:,} bytes, grids {GRID:,}, age layers {AGE:,}; 16 batches is every localmap "
        "session's data queue and `localmap router`'s, 2 is Zenoh's default (a stock router's).",
        "",
        "- head: the median count of the first seqs the subscriber never saw (the sum over "
        "the runs; of them, put while the publisher's matching status said no subscriber);",
        "- direct link: when the publisher's transport to the subscriber opened, after its "
        "open call (peers only);",
        "- lost: seqs after the first one received that never came, when they were put "
        "(ms after the open call) and relative to the direct link;",
        "- repeats / reordered, and the publisher's transports to the subscriber that closed "
        "during the run.",
        "",
        "| case | set-up | head | direct link | lost | lost when put | vs direct link "
        "| repeats / reordered | closes |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    lines += [row(c, s, runs[(c.name, s)]) for c in cases for s in c.setups]
    lines += ["", *conclusions(cases, runs)]
    report(TITLE, lines, write=args.write)
    return 0


if __name__ == "__main__":
    sys.exit(main())
