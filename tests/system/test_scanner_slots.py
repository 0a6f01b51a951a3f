"""Scanner-name slots (issue 23): a hostile peer on ``<prefix>/scan/<junk>`` must not lock the
real scanners out of any consumer. Ten invented names (one-byte undecodable payloads and scans
that look right but fail validation) go first; then ``front`` and ``rear`` must appear in the
Foxglove bridge, the recorder, the viewer and the client, each run in this process on a loopback
router. A name the mapper is not configured with loses its slot after ``IDLE_S`` without a
valid scan (a fake clock makes that an event). Waits are on events or on counters reaching a
value, never on fixed sleeps."""

from __future__ import annotations

import asyncio
import dataclasses
import io
import itertools
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
import zenoh
from websockets.sync.client import connect

from common.keys import MAX_SCANNERS, Keys
from common.messages import encode_scan, encode_status
from common.status import MapperState, MapperStatus, Mount, StatusError
from localmap.client import Client
from localmap.foxglove.bridge import FoxgloveBridge, FoxgloveServing
from localmap.record import Recorder
from localmap.record.bag import BagWriter
from localmap.scanner_slots import IDLE_S, MAX_CONFIGURED, ScannerSlots
from localmap.viewer.frames import SCAN_MAGIC
from localmap.viewer.server import Viewer, ViewerServing
from localmap.viewer.state import ViewerModel
from tests.conftest import Router, matched_publisher
from tests.support.frames import decode_scan_frame
from tests.support.rig import make_scan
from tests.support.viewer import _next
from tests.system.test_foxglove import FoxgloveClient

WAIT = 20.0
_prefixes = itertools.count()
GOOD = make_scan(1)
UNDECODABLE = b"\xc1"  # a byte msgpack never uses
LOOKS_VALID = [  # msgpack scans, schema and fields right, refused by validation
    encode_scan(dataclasses.replace(GOOD, angles=GOOD.angles[:-1])),  # array_size
    encode_scan(dataclasses.replace(GOOD, angles=np.full(GOOD.angles.size, np.nan, np.float32))),
]
JUNK = [(f"junk{i}", UNDECODABLE if i % 2 else LOOKS_VALID[i // 2 % 2]) for i in range(10)]


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def _keys() -> Keys:
    return Keys(f"slots{next(_prefixes)}x{time.monotonic_ns() % 100000}")


def _until(condition: Callable[[], bool], what: str) -> None:
    """Wait for a counter or a table to reach a state (nothing announces it)."""
    deadline = time.monotonic() + WAIT
    while not condition():
        assert time.monotonic() < deadline, f"no {what} within {WAIT:.0f} s"
        time.sleep(0.01)


def _squat(session: zenoh.Session, keys: Keys, rejected: Callable[[], int]) -> None:
    """The junk, each on its own name, once the consumer subscribes; returns when the consumer
    has refused all of it."""
    before = rejected()
    for name, payload in JUNK:
        pub = matched_publisher(session, keys.scan_of(name), wait=WAIT)
        pub.put(payload)
        pub.undeclare()
    _until(lambda: rejected() - before >= len(JUNK), "refusal of every junk payload")
    assert len(JUNK) > MAX_SCANNERS


def _mapper_says(session: zenoh.Session, keys: Keys, *names: str) -> None:
    """The mapper's status, fusing ``names``."""
    mounts = {n: Mount(x=0.1 * i) for i, n in enumerate(names)}
    status = MapperStatus(state=MapperState.MAPPING, mounts=mounts)
    pub = matched_publisher(session, keys.status("mapper"), wait=WAIT)
    pub.put(encode_status(status.to_status(time.time_ns())))
    pub.undeclare()


def _real(session: zenoh.Session, keys: Keys, *names: str) -> None:
    for name in names:
        pub = matched_publisher(session, keys.scan_of(name), wait=WAIT)
        pub.put(encode_scan(make_scan(1)))
        pub.undeclare()


# --- the rule, on its own ------------------------------------------------------------------------


def test_slots_go_to_valid_scans_the_mapper_s_scanners_and_age_out() -> None:
    clock = FakeClock()
    slots = ScannerSlots(clock=clock)
    # Junk that never decodes is only asked about: it takes nothing.
    for name, _ in JUNK:
        assert slots.may_take(name)
    assert slots.names == [] and slots.take("front") and slots.take("rear")
    # Valid scans of invented names fill the rest; past that, refused (the unnamed one never).
    others = [f"x{i}" for i in range(MAX_SCANNERS - 2)]
    assert all(slots.take(n) for n in others)
    assert not slots.may_take("late") and not slots.take("late")
    assert slots.take("") and slots.take("x0")
    # The mapper's scanners always get one, beyond the bound.
    slots.configure(["left", "right"])
    assert slots.take("left") and slots.take("right")
    assert len(slots.names) == MAX_SCANNERS + 2
    # Idle past IDLE_S: the unconfigured names go (reported once), the configured stay.
    clock.t += IDLE_S / 2
    assert slots.take("front") and slots.expired() == []
    clock.t += IDLE_S / 2 + 0.1
    gone = slots.expired()
    assert set(gone) == {"rear", *others}, gone
    assert slots.expired() == []
    assert slots.names == ["front", "left", "right"]
    assert slots.take("late") and slots.holds("late") and not slots.holds("rear")


def test_a_mapper_status_configures_the_slots() -> None:
    slots = ScannerSlots(limit=0)
    keys = Keys()
    status = MapperStatus(state=MapperState.MAPPING, mounts={"front": Mount(x=0.2)})
    slots.configure_from_status(keys.status("mapper"), encode_status(status.to_status(1)))
    assert slots.take("front") and not slots.take("rear")
    # a status that lists more scanners than a mapper fuses: only the first MAX_CONFIGURED
    slots.configure(f"m{i:03}" for i in range(1000))
    assert len(slots.configured) == MAX_CONFIGURED and not slots.take("m999")
    # a status on another key (a scanner's credentials speaking for the mapper) is refused
    with pytest.raises(StatusError):
        slots.configure_from_status(keys.status("scanner"), encode_status(status.to_status(1)))


def test_the_viewer_state_keeps_the_mapper_s_scanners_and_forgets_idle_ones() -> None:
    clock = FakeClock()
    state = ViewerModel(clock=clock)
    mounts = {"front": Mount(x=0.2)}
    state.on_status(MapperStatus(state=MapperState.MAPPING, mounts=mounts).to_status(1))
    assert state.on_scan(GOOD, "front") and state.on_scan(GOOD, "ghost")
    assert set(state.info()["figures"]["scan_rates_hz"]) == {"front", "ghost"}
    clock.t += IDLE_S + 1
    assert state.forget_idle_scanners() == ["ghost"]
    assert set(state.info()["figures"]["scan_rates_hz"]) == {"front"}


# --- the four consumers --------------------------------------------------------------------------


def test_foxglove_squatted_then_front_and_rear_advertised_and_an_idle_name_withdrawn(
    router: Router, zsession: zenoh.Session
) -> None:
    keys, clock = _keys(), FakeClock()
    bridge = FoxgloveBridge(router.client(), keys, FoxgloveServing(port=0))
    bridge.slots = ScannerSlots(clock=clock)
    try:
        url = bridge.open()
        with FoxgloveClient(url) as c:
            _squat(zsession, keys, lambda: sum(bridge.counts.rejected.values()))
            _real(zsession, keys, "front", "rear", "ghost")
            c.until(
                lambda: {"/scan/front", "/scan/rear", "/scan/ghost"} <= set(c.channels),
                "the real channels",
            )
            assert not any(t.startswith("/scan/junk") for t in c.channels), c.channels
            # front and rear are the mapper's; ghost is not, and goes after IDLE_S.
            _mapper_says(zsession, keys, "front", "rear")
            _until(lambda: bridge.slots.configured == {"front", "rear"}, "the mapper's mounts")
            clock.t += IDLE_S + 1
            _until(lambda: "ghost" not in bridge._scans, "the idle channel closed")
            assert {"front", "rear"} <= set(bridge._scans)
            assert bridge.slots.names == ["front", "rear"]
            # Back again: a slot and a channel again, advertised anew.
            old = c.channels["/scan/ghost"].id
            _real(zsession, keys, "ghost")
            c.until(lambda: c.channels["/scan/ghost"].id != old, "the channel advertised again")
    finally:
        bridge.close()


def test_record_squatted_then_front_and_rear_recorded_and_an_idle_name_released(
    router: Router, zsession: zenoh.Session
) -> None:
    keys, clock = _keys(), FakeClock()
    writer = BagWriter(io.BytesIO(), name="slots.mcap")
    rec = Recorder(router.client(), keys, writer)
    rec.slots = ScannerSlots(clock=clock)
    rec.open()
    stop = threading.Event()
    pump = threading.Thread(target=lambda: [rec.pump(0.05) for _ in iter(stop.is_set, True)])
    pump.start()
    try:
        _squat(zsession, keys, lambda: sum(rec.rejected.values()))
        _real(zsession, keys, "front", "rear")
        _until(lambda: writer.counts["/scan/front"] == writer.counts["/scan/rear"] == 1, "scans")
        assert not any(t.startswith("/scan/junk") for t in writer.counts), writer.counts
        assert rec.scanners == ["front", "rear"]
        _mapper_says(zsession, keys, "front")
        _until(lambda: rec.slots.configured == {"front"}, "the mapper's scanners")
        clock.t += IDLE_S + 1
        assert rec.scanners == ["front"]  # rear is not the mapper's: released
    finally:
        stop.set()
        pump.join(10)
        rec.close()
        writer.close()


def test_viewer_squatted_then_front_and_rear_drawn_and_an_idle_name_forgotten(
    router: Router, zsession: zenoh.Session
) -> None:
    keys, clock = _keys(), FakeClock()
    viewer = Viewer(router.client(), keys, ViewerServing(port=0))
    viewer.state.slots = ScannerSlots(clock=clock)
    ready = threading.Event()
    stop: dict[str, Any] = {}

    async def serve() -> None:
        stop["event"], stop["loop"] = asyncio.Event(), asyncio.get_running_loop()
        await viewer.serve(stop["event"], lambda url: ready.set())

    thread = threading.Thread(target=asyncio.run, args=(serve(),))
    thread.start()
    try:
        assert ready.wait(WAIT), "the viewer never came up"
        with connect(viewer.url.replace("http", "ws") + "ws") as ws:
            _squat(zsession, keys, lambda: sum(viewer.faults.totals()[0].values()))
            _real(zsession, keys, "front", "rear")
            names = {decode_scan_frame(_next(ws, SCAN_MAGIC)).name for _ in range(2)}
            assert names == {"front", "rear"}
            assert viewer.state.slots.names == ["front", "rear"]
            clock.t += IDLE_S + 1  # the info tick forgets them: their figures and frames
            _until(lambda: viewer._hub is not None and viewer._hub.latest("scan:front") is None,
                   "the idle scanner forgotten")  # fmt: skip
            assert "front" not in viewer.state.info()["figures"]["scan_rates_hz"]
    finally:
        if "loop" in stop:
            stop["loop"].call_soon_threadsafe(stop["event"].set)
        thread.join(WAIT)


@pytest.fixture
def client(router: Router) -> Iterator[Client]:
    with Client(mode="client", connect=[router.endpoint], multicast_scouting=False,
                prefix=_keys().prefix) as c:  # fmt: skip
        yield c


def test_client_all_scans_squatted_then_front_and_rear_delivered(
    client: Client, zsession: zenoh.Session
) -> None:
    sub = client.all_scans(timeout=WAIT)
    clock = FakeClock()
    sub.slots = ScannerSlots(clock=clock)
    _squat(zsession, client.keys, lambda: sum(sub.malformed.values()))
    _real(zsession, client.keys, "front", "rear")
    assert {sub.next()[0], sub.next()[0]} == {"front", "rear"}
    # Valid scans of invented names fill the other slots; past them, refused and counted ...
    _real(zsession, client.keys, *(f"x{i}" for i in range(MAX_SCANNERS - 2)), "late")
    got = {sub.next()[0] for _ in range(MAX_SCANNERS - 2)}
    assert got == {f"x{i}" for i in range(MAX_SCANNERS - 2)}
    _until(lambda: sub.malformed["too_many_scanners"] == 1, "the refusal of a ninth name")
    # The mapper's scanners get in all the same.
    _mapper_says(zsession, client.keys, "left")
    _until(lambda: sub.slots.configured == {"left"}, "the mapper's status")
    _real(zsession, client.keys, "left")
    assert sub.next()[0] == "left"
    # ... until they age out (or the mapper says front and rear are its own).
    clock.t += IDLE_S + 1
    _real(zsession, client.keys, "late")
    assert sub.next()[0] == "late"
