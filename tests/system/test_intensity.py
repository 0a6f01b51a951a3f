"""``--intensity`` and multi-echo against the emulator: every model with ME streams each
beam's intensity, value for value, on its own link (a pty for USB, TCP for Ethernet); the
URG-04LX family is never sent ME (an emulator that would wedge on it keeps streaming) and
says so in one line; every multi-echo model streams NE, a model without it refuses and the
stream goes on without it, said once; the scanner service puts the intensities into Scan v1
and its ROS 2 LaserScan (rosbags), and ``--echo`` picks the echo in ``ranges``."""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import pytest
import zenoh
from rosbags.typesys import Stores, get_typestore

from common.keys import Keys
from common.messages import decode_scan
from common.ros2.messages import LASER_SCAN
from scanner_service.driver import UrgDriver
from scanner_service.emulator import DeviceConfig, Emulator, Faults, ScipDevice
from scanner_service.emulator.echoes import intensity_of_values
from scanner_service.emulator.models import MODELS
from scanner_service.knobs import Knobs
from scanner_service.scip.status_codes import Outcome
from tests.conftest import Router, Service
from tests.ros2_support import check_laser_scan
from tests.support.samples import Samples, raw
from tests.system.test_models import Fixed, served

WITH_ME = [n for n, m in MODELS.items() if "ME" not in m.lacks]
WITHOUT_ME = [n for n, m in MODELS.items() if "ME" in m.lacks]
WITH_ND = [n for n, m in MODELS.items() if "ND" not in m.lacks]
TS = get_typestore(Stores.ROS2_JAZZY)


def _transport(name: str) -> str:
    return "tcp" if MODELS[name].port.startswith("socket://") else "pty"


@pytest.mark.parametrize("name", WITH_ME)
def test_every_model_with_me_streams_its_intensities(name: str) -> None:
    model = MODELS[name]
    fixed = Fixed(model)  # casts no rays: the emulator's intensities are the model's of values
    s = model.sweep
    with (
        served(model, _transport(name), world=fixed) as emu,
        UrgDriver(emu.path, knobs=Knobs(intensity=True)) as d,
    ):
        scans = [d.read_scan().reply for _ in range(3)]
    assert d.granted["intensity"] and d.modes == {"intensity": Outcome.SET}
    want = intensity_of_values(fixed.values)[s.amin : s.amax + 1]
    for reply in scans:
        assert reply.command == "ME" and reply.intensities is not None
        np.testing.assert_array_equal(reply.values, fixed.values[s.amin : s.amax + 1])
        np.testing.assert_array_equal(reply.intensities, want)


@pytest.mark.parametrize("name", WITHOUT_ME)
def test_the_urg_04lx_family_is_never_sent_me_and_says_so_once(
    name: str, caplog: pytest.LogCaptureFixture
) -> None:
    model = MODELS[name]
    faults = Faults(wedge_on_unsupported=True)  # one ME and it would never answer again
    caplog.set_level(logging.WARNING, logger="scanner_service.knobs")
    with served(model, "pty", faults) as emu:
        d = UrgDriver(emu.path, knobs=Knobs(intensity=True))
        for _ in range(2):  # a reconnect: the same answer, not said again
            with d:
                reply = d.read_scan().reply
            assert reply.command == "MD" and reply.intensities is None
        device = emu.device
        assert isinstance(device, ScipDevice) and not device.wedged
    assert not d.granted["intensity"] and d.modes == {"intensity": Outcome.UNSUPPORTED}
    lines = [r.getMessage() for r in caplog.records if "--intensity" in r.getMessage()]
    assert len(lines) == 1, lines
    assert "has no intensities (no ME); streaming distances only" in lines[0]


def test_the_service_puts_intensities_in_scan_v1_and_the_laser_scan(
    router: Router, zsession: zenoh.Session, spawn: type[Service]
) -> None:
    cfg = DeviceConfig(model="UST-10LX", period=0.05)
    keys = Keys()
    scans = Samples(zsession, keys.scan, raw)
    ros = Samples(zsession, "scan", raw)
    with Emulator(cfg, listen=("127.0.0.1", 0)) as emu:
        args = ["-m", "scanner_service", "--port", emu.path, "--intensity", *router.client_args]
        svc = spawn(args)
        svc.wait_for("scanner ready")
        ros.wait_count(5, timeout=20)
        scans.wait_count(5, timeout=20)
        svc.stop()
    by_stamp = {s.stamp_ns: s for s in (decode_scan(p) for p in scans.values())}
    some = next(iter(by_stamp.values()))
    assert some.ranges.size == some.intensities.size == 1081
    hits = np.isfinite(some.ranges)
    assert (some.intensities[hits] > 0).mean() > 0.9  # the room's walls send light back
    matched = 0
    for payload in ros.values():
        msg: Any = TS.deserialize_cdr(payload, LASER_SCAN)
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if stamp in by_stamp:
            check_laser_scan(msg, by_stamp[stamp])  # intensities value for value
            matched += 1
    assert matched >= 3


@pytest.mark.parametrize("name", WITH_ND)
def test_every_multi_echo_model_streams_every_echo_and_the_chosen_one(name: str) -> None:
    model = MODELS[name]
    knobs = Knobs(intensity=True, echo="last")
    with (
        served(model, _transport(name), world=Fixed(model)) as emu,
        UrgDriver(emu.path, knobs=knobs) as d,
    ):
        reply = d.read_scan().reply
    assert d.command == "NE" and set(d.modes.values()) == {Outcome.SET}
    assert reply.echoes is not None and reply.echo_intensities is not None
    s = model.sweep
    np.testing.assert_array_equal(reply.values, Fixed(model).values[s.amin : s.amax + 1])
    assert (reply.echoes[:, 1] > 0).any()  # Fixed's steps jump: the spot reaches past edges


def test_a_model_without_multi_echo_refuses_nd_and_streams_me_saying_so_once(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """The plain UTM-30LX is asked (it is no URG-04LX), answers ND... 0E, and the stream goes
    on as ME, said in one line, and not asked again on a reconnect."""
    caplog.set_level(logging.WARNING, logger="scanner_service.knobs")
    with served(MODELS["UTM-30LX"], "pty") as emu:
        d = UrgDriver(emu.path, knobs=Knobs(intensity=True, multi_echo=True))
        for _ in range(2):
            with d:
                reply = d.read_scan().reply
            assert reply.command == "ME" and reply.echoes is None
            assert reply.intensities is not None
    assert d.modes == {"intensity": Outcome.SET, "multi-echo": Outcome.UNSUPPORTED}
    lines = [r.getMessage() for r in caplog.records if "--multi-echo" in r.getMessage()]
    assert lines == [
        "--multi-echo: NE refused (undefined command (type 2)); streaming one echo a step"
    ]


def test_the_service_with_echo_last_publishes_every_echo_and_the_last_in_ranges(
    router: Router, zsession: zenoh.Session, spawn: type[Service]
) -> None:
    scans = Samples(zsession, Keys().scan, raw)
    with Emulator(DeviceConfig(model="UTM-30LX-EW", period=0.05), listen=("127.0.0.1", 0)) as emu:
        args = ["--port", emu.path, "--echo", "last", *router.client_args]
        spawn(["-m", "scanner_service", *args]).wait_for("scanner ready")
        got = [decode_scan(p) for p in scans.wait_count(3, timeout=20)]
    for scan in got:
        assert scan.echo == "last" and scan.intensities.size == 0  # ND: no intensities asked
        table = scan.echo_ranges.reshape(-1, 3)
        assert table.shape == (1081, 3)
        last = np.array([row[~np.isnan(row)][-1] for row in table], np.float32)
        np.testing.assert_array_equal(scan.ranges, last)
    assert any((~np.isnan(s.echo_ranges.reshape(-1, 3)[:, 1])).sum() > 5 for s in got)


@pytest.mark.parametrize(
    "knobs", [Knobs(intensity=True), Knobs(echo="strongest")], ids=["ME", "NE"]
)
def test_spoilt_me_and_ne_scans_are_counted_and_the_stream_goes_on(knobs: Knobs) -> None:
    """The fault set on the wider streams: a corrupt check character, a bad character under a
    good sum, a scan a value short, a stall; each counted, the next scans whole."""
    model, faults = MODELS["UST-10LX"], Faults()
    n = model.sweep.amax - model.sweep.amin + 1
    with served(model, "tcp", faults) as emu, UrgDriver(emu.path, knobs=knobs) as d:
        assert d.read_scan().reply.intensities is not None
        for arm in (faults.corrupt_next, faults.bad_char_next, faults.short_scan_next):
            arm(1)  # the next scan spoilt, one way each time
            for _ in range(3):
                reply = d.read_scan().reply
                assert reply.values.size == n and reply.intensities is not None
        stats = d.stats  # (an '&' hit by the damage can make a data error a framing one)
        assert stats.checksum_errors + stats.data_errors + stats.framing_errors == 3
        assert stats.checksum_errors >= 1 and stats.framing_errors >= 1
        faults.stall_next(0.5)
        for _ in range(3):
            assert d.read_scan().reply.values.size == n
        assert d.stats.timeouts >= 1 and d.stats.stream_restarts >= 1
