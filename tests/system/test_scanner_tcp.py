"""The scanner service on Ethernet: ``--port socket://HOST:PORT`` to an emulated UST-10LX on
TCP loopback, a Zenoh router, and a subscriber. A connection that closes (a pulled cable, a
reboot) and one that goes silent with no FIN or RST (half-open) are each counted, logged and
reconnected with backoff, the stream resuming with no restart of the service."""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest
import zenoh

from common.keys import Keys
from common.messages import Scan, Status, decode_scan, decode_status
from scanner_service.emulator import DeviceConfig, Emulator
from tests.conftest import Router, Service
from tests.support.samples import Samples, decoded

KEYS = Keys()


@pytest.fixture
def emu() -> Iterator[Emulator]:
    e = Emulator(DeviceConfig(model="UST-10LX", period=0.05), listen=("127.0.0.1", 0))
    e.start()
    try:
        yield e
    finally:
        e.stop()


def _start(spawn: type[Service], router: Router, emu: Emulator) -> tuple[Service, str]:
    url = emu.path
    assert url.startswith("socket://127.0.0.1:")
    svc = spawn(
        ["-m", "scanner_service", "--port", url, *router.client_args, "--status-every", "1"]
    )
    svc.wait_for(r"scanner ready")
    return svc, url


def _fresh(inbox: Samples[Scan], after_ns: int) -> Scan:
    """The first scan whose first beam came after ``after_ns`` (older ones may be queued)."""
    while True:
        s = inbox.next(timeout=15)
        if s.stamp_ns > after_ns:
            return s


def test_streams_a_ust_over_tcp(
    emu: Emulator, router: Router, zsession: zenoh.Session, spawn: type[Service]
) -> None:
    inbox = Samples(zsession, KEYS.scan, decoded(decode_scan))
    status = Samples(zsession, KEYS.status("scanner"), decoded(decode_status))
    _start(spawn, router, emu)
    s = inbox.next(timeout=15)
    assert s.ranges.size == 1081
    assert s.angle_min == pytest.approx(-135 * np.pi / 180, abs=1e-6)
    assert s.angle_increment == pytest.approx(0.25 * np.pi / 180, abs=1e-7)
    assert s.range_max == pytest.approx(30.0)
    st = status.next(lambda x: x.state == "streaming", timeout=15)
    assert st.fields["device"]["model"] == "UST-10LX"


@pytest.mark.parametrize("fault", ["closed", "half-open"])
def test_a_lost_connection_is_counted_and_the_stream_resumes(
    fault: str, emu: Emulator, router: Router, zsession: zenoh.Session, spawn: type[Service]
) -> None:
    inbox = Samples(zsession, KEYS.scan, decoded(decode_scan))
    status: Samples[Status] = Samples(zsession, KEYS.status("scanner"), decoded(decode_status))
    svc, _ = _start(spawn, router, emu)
    inbox.next(timeout=15)
    if fault == "closed":
        emu.unplug()  # the connection closes and new ones are refused until the replug
        svc.wait_for(r"waiting for the scanner", timeout=15)
        emu.replug()
    else:
        emu.silence()  # nothing more arrives, nothing fails: only the driver's deadlines tell
        svc.wait_for(r"no reply from socket://", timeout=15)
    _fresh(inbox, time.time_ns())
    st = status.next(lambda x: x.state == "streaming" and x.fields["reconnects"] >= 1, timeout=15)
    assert st.fields["disconnects"] >= 1
    assert svc.proc is not None and svc.proc.poll() is None
