"""``localmap status``: the table, and the command against stand-in services on a router."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest
import zenoh

from common.keys import Keys
from common.ledger import StreamLedger
from common.messages import Status, decode_status, encode_status
from common.status import (
    MapperState,
    MapperStatus,
    ScannerStatus,
    StatusError,
    parse_status,
    receive_status,
)
from localmap.overview import Service, key_figures, problem, render
from tests.conftest import Router
from tests.conftest import Service as Proc

KEYS = Keys("stat")

SCANNER = {
    "rate_hz": 9.98,
    "scans": 1234,
    "dropped": 2,
    "checksum_errors": 1,
    "framing_errors": 1,
    "timeouts": 0,
    "reconnects": 3,
    "last_error": "",
    "device": {"model": "URG"},
}
MAPPER = {
    "rate_hz": 10.0,
    "scans_in": 1200,
    "grids_out": 1200,
    "dropped": 0,
    "rejected": {"not_msgpack": 2},
    "rejected_total": 2,
    "build_ms_p50": 0.8,
    "build_ms_p99": 2.25,
    "stale": False,
}


def _st(role: str, state: str, fields: dict[str, object]) -> Status:
    return Status(role=role, stamp_ns=0, state=state, fields=dict(fields))


def _svc(role: str, alive: bool | None, status: Status | None, received: float | None) -> Service:
    return Service(role, alive, status, received, parse_status(status) if status else None)


def test_key_figures_come_from_the_role_definition() -> None:
    figs = dict(key_figures(_svc("scanner", True, _st("scanner", "streaming", SCANNER), 0)))
    assert figs["rate"] == "10.0 Hz" and figs["checksum"] == "1" and figs["reconnects"] == "3"
    figs = dict(key_figures(_svc("mapper", True, _st("mapper", "mapping", MAPPER), 0)))
    assert figs["rejected"] == "2"
    assert figs["build p50/p99"] == "0.80/2.25 ms"
    assert key_figures(None) == []
    unknown = _svc("recorder", True, _st("recorder", "ok", {"files": 2, "name": "x"}), 0)
    assert dict(key_figures(unknown)) == {"files": "2"}


@pytest.mark.parametrize(
    ("role", "state", "fields"),
    [
        ("mapper", "mapping", {"scans_in": "x"}),  # a count that is not a number
        ("mapper", "mapping", {"build_ms_p50": float("inf")}),
        ("mapper", "mapping", {"rejected_total": float("nan")}),
        ("mapper", "mapping", {"rejected": {1: 2}}),  # a non-string key
        ("scanner", "exploded", {}),  # a state the role does not have
        ("viewer", "idle", {"clients": True}),
    ],
)
def test_a_status_that_does_not_fit_its_role_is_refused(
    role: str, state: str, fields: dict[str, object]
) -> None:
    with pytest.raises(StatusError):
        parse_status(_st(role, state, fields))


def test_the_role_is_the_keys_not_the_payloads() -> None:
    spoof = encode_status(_st("mapper", "mapping", MAPPER))
    with pytest.raises(StatusError, match="claims role 'mapper'"):
        receive_status("localmap/status/scanner", spoof)
    _, typed = receive_status("localmap/status/mapper", spoof)
    assert isinstance(typed, MapperStatus) and typed.scans_in == 1200


def test_typed_status_round_trips_through_status_v1() -> None:
    st = MapperStatus(
        state=MapperState.STALE, stale=True, stale_reason="no scan", rejected={"a": 1}
    )
    back = MapperStatus.parse(decode_status(encode_status(st.to_status(5))))
    assert back == st


def test_render_marks_what_is_wrong() -> None:
    now = 50.0
    rows = [
        _svc("scanner", True, _st("scanner", "reconnecting", {"last_error": "unplugged"}), 49.5),
        _svc(
            "mapper", True, _st("mapper", "stale", {"stale": True, "stale_reason": "no scan"}), 49
        ),
        _svc("viewer", False, _st("viewer", "serving", {"clients": 1}), 40),
        _svc("recorder", True, None, None),
    ]
    text = render(rows, now, prefix="stat")
    lines = text.splitlines()
    assert lines[0] == "localmap services under 'stat':"
    assert lines[1].split() == ["role", "alive", "state", "age", "figures"]
    assert [ln.split()[0] for ln in lines[2:6]] == ["mapper", "recorder", "scanner", "viewer"]
    assert "GONE" in lines[5]
    assert "! scanner: reconnecting: unplugged" in lines
    assert "! mapper: map stale: no scan" in lines
    assert "! viewer: gone (liveliness lost)" in lines
    assert "! recorder: no status yet" in lines
    assert problem(_svc("m", True, _st("m", "ok", {}), 10.0), now) == "status 40 s old"
    assert render([], now, prefix="stat") == "no localmap service found under prefix 'stat'\n"


def test_render_lists_each_streams_ledger_by_stream_then_end() -> None:
    scanner = ScannerStatus(streams={"scan": StreamLedger(published=120, last_seq=121)})
    mapper = MapperStatus(
        streams={
            "scan": StreamLedger(received=118, gaps=2, lost={"replaced": 3, "throttled": 1}),
            "grid": StreamLedger(published=114),
        }
    )
    rows = [
        _svc("scanner", True, scanner.to_status(1), 49.5),
        _svc("mapper", True, mapper.to_status(1), 49.5),
        _svc("viewer", True, _st("viewer", "idle", {}), 49.5),  # nothing counted yet
    ]
    lines = render(rows, 50.0, prefix="stat").splitlines()
    at = lines.index("streams (published / received / gaps / lost by cause):")
    assert [ln.split() for ln in lines[at + 1 :]] == [
        ["grid", "mapper", "published", "114"],
        ["scan", "mapper", "received", "118", "gaps", "2", "replaced", "3", "throttled", "1"],
        ["scan", "scanner", "published", "120"],
    ]


def test_render_shows_control_characters_escaped() -> None:
    evil = "\x1b]0;pwned\x07\x1b]52;c;ZXZpbA==\x07\x1b[2K"
    rows = [_svc("scanner", True, _st("scanner", "waiting", {"last_error": evil}), 49.5)]
    text = render(rows, 50.0, prefix="stat")
    assert "\x1b" not in text and "\x07" not in text
    assert "\\x1b]0;pwned\\x07" in text


@pytest.fixture
def services(zsession: zenoh.Session) -> Iterator[None]:
    """A scanner and a mapper: liveliness tokens and a status every 0.2 s."""
    tokens = [zsession.liveliness().declare_token(KEYS.alive(r)) for r in ("scanner", "mapper")]
    stop = threading.Event()

    def publish() -> None:
        while True:
            zsession.put(
                KEYS.status("scanner"), encode_status(_st("scanner", "streaming", SCANNER))
            )
            zsession.put(KEYS.status("mapper"), encode_status(_st("mapper", "mapping", MAPPER)))
            if stop.wait(0.2):
                return

    t = threading.Thread(target=publish)
    t.start()
    yield
    stop.set()
    t.join()
    for tok in tokens:
        tok.undeclare()


def _status(spawn: type[Proc], router: Router, *args: str) -> Proc:
    return spawn(["-m", "localmap", "status", *router.client_args, "--prefix", KEYS.prefix, *args])


def test_status_lists_every_service(spawn: type[Proc], router: Router, services: None) -> None:
    p = _status(spawn, router)
    assert p.wait(20) == 0
    p.stop()
    out = "\n".join(p.lines)
    assert "localmap services under 'stat':" in out
    scanner = next(ln for ln in p.lines if ln.startswith("scanner"))
    assert "yes" in scanner and "streaming" in scanner and "rate 10.0 Hz" in scanner
    assert "checksum 1" in scanner and "reconnects 3" in scanner
    mapper = next(ln for ln in p.lines if ln.startswith("mapper"))
    assert "mapping" in mapper and "rejected 2" in mapper and "build p50/p99 0.80/2.25 ms" in mapper
    assert "!" not in out


def test_status_watch_refreshes_until_ctrl_c(
    spawn: type[Proc], router: Router, services: None
) -> None:
    p = _status(spawn, router, "--watch", "0.2")
    p.wait_for(r"^scanner .*streaming")
    deadline = time.monotonic() + 15
    while sum("localmap services" in ln for ln in p.lines) < 3:  # screen after screen
        assert time.monotonic() < deadline, p.lines
        time.sleep(0.05)
    assert p.stop() == 0


def test_status_with_nothing_on_the_network(spawn: type[Proc], router: Router) -> None:
    p = _status(spawn, router, "--wait", "0.3")
    assert p.wait(20) == 1
    p.stop()
    assert p.lines == [
        f"no localmap service found under prefix 'stat' (client connecting to {router.endpoint})"
    ]


def test_roles_are_capped_and_forgotten_when_quiet() -> None:
    from localmap.overview import MAX_ROLES, ROLE_EXPIRY_S, admit, expire

    services: dict[str, Service] = {}
    for i in range(MAX_ROLES + 50):
        svc = admit(services, f"evil{i}")
        if svc is not None:
            svc.alive, svc.seen = False, 0.0
    assert len(services) == MAX_ROLES  # 10,000 roles cannot make every info frame megabytes
    live = services["evil0"]
    live.alive = True
    assert expire(services, ROLE_EXPIRY_S - 1) == []
    gone = expire(services, ROLE_EXPIRY_S + 1)
    assert len(gone) == MAX_ROLES - 1 and list(services) == ["evil0"]
