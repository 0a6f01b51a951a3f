"""Every emulated Hokuyo model, on a pty (USB) and on TCP (Ethernet): the driver's start-up and
one scan checked against the emulator's own replies, and the driver's faults (corruption, stall,
bad PP, unplug, reboot, a half-open connection) on both transports. Synchronised on replies and
emulator counters, never on sleeps."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
import serial

from scanner_service.driver import DISCONNECT_MIN_S, UrgDriver
from scanner_service.emulator import DeviceConfig, Emulator, Faults
from scanner_service.emulator.models import MODELS, Model
from scanner_service.errors import DeviceFault, ScannerAbsent, ScannerDisconnected
from scanner_service.geometry import Geometry
from scanner_service.scip import InfoReply, ReplyParser

PERIOD = 0.02  # fast scans: the models' own 25-100 ms do not matter here
TRANSPORTS = ("pty", "tcp")


class Fixed:
    """A range source whose every scan reads the same known values over the model's steps:
    distances within DMIN..DMAX and a few error codes."""

    def __init__(self, model: Model) -> None:
        s = model.sweep
        v = s.dmin_mm + (np.arange(s.steps) * 37) % (min(s.dmax_mm, 60000) - s.dmin_mm)
        v[s.amin + 10 : s.amin + 14] = 0
        v[s.amin + 20] = 6
        self.values: npt.NDArray[np.int64] = v.astype(np.int64)

    def measure(
        self, t0: float, period: float, rng: np.random.Generator | None = None
    ) -> npt.NDArray[np.int64]:
        return self.values.copy()


@contextlib.contextmanager
def served(
    model: Model,
    transport: str,
    faults: Faults | None = None,
    link: Path | None = None,
    world: Fixed | None = None,
) -> Iterator[Emulator]:
    """The model on ``transport``; on a pty, ``link`` keeps its name across replugs (a TCP
    emulator listens on the same port again)."""
    cfg = DeviceConfig(model=model.name, period=PERIOD, noise=False, world=world)
    listen = ("127.0.0.1", 0) if transport == "tcp" else None
    with Emulator(cfg, faults=faults, listen=listen, link=link) as emu:
        yield emu


def _url(emu: Emulator) -> str:
    return str(emu.link) if emu.link is not None else emu.path


def _ask(url: str, command: bytes) -> bytes:
    """One raw exchange on a fresh port: the reply to ``command``, up to its blank line (a
    reply still waiting from before, such as a QT's, is skipped)."""
    port = serial.serial_for_url(url, timeout=2.0)
    try:
        port.write(command)
        out = b""
        while not (out.endswith(b"\n\n") and out.startswith(command)):
            if out.endswith(b"\n\n"):
                out = b""
            chunk = port.read(1)
            if not chunk:
                raise AssertionError(f"no full reply to {command!r}; got {out!r}")
            out += chunk
        return out
    finally:
        port.close()


def _info(url: str, command: bytes) -> dict[str, str]:
    parser = ReplyParser()
    parser.feed(_ask(url, command))
    reply = parser.next_reply()
    assert isinstance(reply, InfoReply), reply
    return reply.fields


MODEL_IDS = list(MODELS)


@pytest.mark.parametrize("name", MODEL_IDS)
def test_start_up_and_one_scan_match_the_emulators_replies(name: str) -> None:
    model = MODELS[name]
    fixed = Fixed(model)
    transport = "tcp" if model.port.startswith("socket://") else "pty"
    with served(model, transport, world=fixed) as emu:
        if model.scip1_at_boot:
            # powered on in SCIP 1.1: a SCIP 2.0 command gets a one-character status, no sum
            assert _ask(emu.path, b"VV\n") == b"VV\nE\n\n"
        with UrgDriver(emu.path) as d:
            scan = d.read_scan()
        pp, vv = _info(emu.path, b"PP\n"), _info(emu.path, b"VV\n")
    assert d.geometry == Geometry.from_pp(pp)
    assert (d.geometry.amin, d.geometry.amax) == (model.sweep.amin, model.sweep.amax)
    assert d.geometry.scan_period == pytest.approx(model.period)
    assert (d.info.product, d.info.firmware, d.info.serial) == (vv["PROD"], vv["FIRM"], vv["SERI"])
    assert d.info.protocol == vv["PROT"] == "SCIP 2.0"
    want = fixed.values[model.sweep.amin : model.sweep.amax + 1]
    np.testing.assert_array_equal(scan.reply.values, want)


@pytest.mark.parametrize("name", [m.name for m in MODELS.values() if "CR" in m.lacks])
def test_mode_commands_a_model_lacks_are_not_supported_and_it_streams(name: str) -> None:
    from scanner_service.knobs import Knobs
    from scanner_service.scip.status_codes import Outcome

    knobs = Knobs(high_sensitivity=True, motor_speed=2)
    with served(MODELS[name], "pty") as emu, UrgDriver(emu.path, knobs=knobs) as d:
        assert d.read_scan().reply.values.size == _values(MODELS[name])
    assert set(d.modes.values()) == {Outcome.UNSUPPORTED}


def _values(model: Model) -> int:
    return model.sweep.amax - model.sweep.amin + 1


@pytest.mark.parametrize("transport", TRANSPORTS)
@pytest.mark.parametrize("name", MODEL_IDS)
def test_faults_on_every_model_and_transport(name: str, transport: str, tmp_path: Path) -> None:
    model, faults = MODELS[name], Faults()
    n = _values(model)
    link = tmp_path / "hokuyo" if transport == "pty" else None
    with served(model, transport, faults, link) as emu:
        # bad PP: a device fault at open, the port given back, the next open sane
        faults.bad_pp_next(1)
        d = UrgDriver(_url(emu), calibration_samples=0)
        with pytest.raises(DeviceFault):
            d.open()
        assert not d.is_open
        d.open()
        try:
            assert d.read_scan().reply.values.size == n
            faults.corrupt_next(2)  # corruption: dropped and counted
            for _ in range(4):
                assert d.read_scan().reply.values.size == n
            assert d.stats.checksum_errors == 2
            # A stall: timed out, the stream restarted. A second of silence, past the 0.3 s
            # timeout however many scans wait unread before it on a loaded machine; read
            # until the driver has seen it (the scans queued before it come first).
            faults.stall_next(1.0)
            for _ in range(200):
                d.read_scan()
                if d.stats.timeouts:
                    break
            assert d.stats.timeouts >= 1 and d.stats.stream_restarts >= 1
            emu.replug()  # a reboot: the link drops, a fresh device answers the next open
            with pytest.raises(ScannerDisconnected):
                for _ in range(200):
                    d.read_scan()
        finally:
            d.close()
        with d:
            assert d.read_scan().reply.values.size == n
            emu.unplug()  # unplugged: gone, and absent until plugged in again
            with pytest.raises(ScannerDisconnected):
                for _ in range(200):
                    d.read_scan()
        with pytest.raises(ScannerAbsent):  # nothing listens / the link is gone
            d.open()
        emu.replug()
        with d:
            assert d.read_scan().reply.values.size == n
    assert emu.stats.bad_pp_replies == 1 and emu.stats.stalls == 1


@pytest.mark.parametrize("name", ["UST-10LX", "URG-04LX-UG01"])
def test_half_open_tcp_is_detected_within_the_stale_timeout_and_a_new_connection_streams(
    name: str,
) -> None:
    model = MODELS[name]
    with served(model, "tcp") as emu:
        d = UrgDriver(emu.path, calibration_samples=0)
        with d:
            d.read_scan()
            emu.silence()  # no FIN, no RST: only the driver's own deadlines can tell
            t0 = time.monotonic()
            with pytest.raises(ScannerDisconnected, match="no reply"):
                for _ in range(200):
                    d.read_scan()
            waited = time.monotonic() - t0
        # the stale timeout is DISCONNECT_MIN_S at these periods; a stall restart (QT, drain,
        # MD) may run past it once before the check, never by seconds on an idle link
        assert waited < DISCONNECT_MIN_S + 5
        assert d.stats.timeouts >= 1
        with d:
            assert d.read_scan().reply.values.size == _values(model)
