"""The device's own knobs, pure: the CR/HS command bytes and what each reply means (fed the
real replies' bytes and replies of their form), the steps a crop covers, and the emulated
device's HS, CR (its scan period) and MD start/end steps, driven sans-I/O with a hand clock."""

from __future__ import annotations

import math

import pytest

from scanner_service.driver import UrgDriver
from scanner_service.emulator import DeviceConfig, ScipDevice
from scanner_service.geometry import Geometry
from scanner_service.knobs import Knobs
from scanner_service.scip import InfoReply, ScanReply, StatusReply, commands
from scanner_service.scip.status_codes import Outcome
from tests.conftest import FIXTURES
from tests.scip_support import replies_of
from tests.unit.test_emulator import Fixed, host, stamps_of

UG01 = Geometry("URG-04LX-UG01", 20, 5600, 1024, 44, 725, 384, 600)
STEP = 2 * math.pi / 1024


def _angle(step: float) -> float:
    return (step - 384) * STEP


# --- commands -------------------------------------------------------------------------------


def test_cr_and_hs_command_bytes() -> None:
    assert commands.cr(0) == b"CR00\n"
    assert commands.cr(10) == b"CR10\n"
    assert commands.cr(99) == b"CR99\n"
    assert commands.hs(True) == b"HS1\n"
    assert commands.hs(False) == b"HS0\n"
    for bad in (-1, 11, 98, 100):
        with pytest.raises(ValueError, match="motor speed level"):
            commands.cr(bad)


def test_knobs_send_only_what_was_asked() -> None:
    assert Knobs().mode_commands() == []
    sent = Knobs(high_sensitivity=True, motor_speed=3).mode_commands()
    assert sent == [(b"HS1\n", "high sensitivity on"), (b"CR03\n", "motor speed level 3")]
    assert Knobs(high_sensitivity=False).mode_commands() == [(b"HS0\n", "high sensitivity off")]


@pytest.mark.parametrize("level", [-1, 11, 98, 100])
def test_invalid_motor_levels_are_refused_by_the_driver(level: int) -> None:
    with pytest.raises(ValueError, match="motor speed level"):
        UrgDriver("x", knobs=Knobs(motor_speed=level))
    with pytest.raises(ValueError, match="after its end"):
        UrgDriver("x", knobs=Knobs(0.5, 0.4))


# --- replies --------------------------------------------------------------------------------


def _utm_cr_reply() -> StatusReply:
    """The real UTM-30LX's answer to CR00 (a model without CR)."""
    data = (FIXTURES / "utm30lx_aist_session_sensor_to_host.bin").read_bytes()
    (cr,) = [r for r in replies_of(data) if r.command == "CR"]
    assert isinstance(cr, StatusReply)
    return cr


def test_real_cr_replies_already_and_not_supported() -> None:
    (urg,) = replies_of((FIXTURES / "urg04lx_aist_cr00_status03.bin").read_bytes())
    assert (urg.echo, urg.status, urg.outcome) == ("CR00", "03", Outcome.ALREADY)
    assert urg.meaning == "already at that speed"
    utm = _utm_cr_reply()
    assert (utm.echo, utm.status, utm.outcome) == ("CR00", "04", Outcome.UNSUPPORTED)


@pytest.mark.parametrize(
    ("data", "outcome"),
    [
        (b"CR05\n00P\n\n", Outcome.SET),
        (b"CR05\n03S\n\n", Outcome.ALREADY),
        (b"CR05\n04T\n\n", Outcome.UNSUPPORTED),
        (b"CR05\n01Q\n\n", Outcome.REFUSED),  # invalid speed
        (b"CR11\n02R\n\n", Outcome.REFUSED),  # out of range
        (b"HS1\n00P\n\n", Outcome.SET),
        (b"HS1\n02R\n\n", Outcome.ALREADY),
        (b"HS0\n02R\n\n", Outcome.ALREADY),
        (b"HS1\n03S\n\n", Outcome.UNSUPPORTED),  # incompatible: firmware before 3.2.00
        (b"HS1\n0Ee\n\n", Outcome.UNSUPPORTED),  # undefined command: a firmware without HS
        (b"HS1\n0Dd\n\n", Outcome.UNSUPPORTED),
        (b"HS1\n01Q\n\n", Outcome.REFUSED),  # parameter error
        (b"HS1\n0Cc\n\n", Outcome.REFUSED),  # parameters missing
    ],
)
def test_mode_reply_outcomes(data: bytes, outcome: Outcome) -> None:
    (r,) = replies_of(data)
    assert isinstance(r, StatusReply)
    assert r.outcome is outcome
    assert r.ok is (outcome is Outcome.SET)
    assert r.meaning not in ("", "unknown status")


# --- the steps a crop covers -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("lo", "hi", "steps"),
    [
        (None, None, (44, 725)),  # no crop: every valid step
        (_angle(44), _angle(725), (44, 725)),  # the device's own ends
        (_angle(100), _angle(200), (100, 200)),  # on steps: those steps
        (_angle(100.3), _angle(200.3), (100, 201)),  # between steps: the steps around them
        (0.0, 0.0, (384, 384)),  # one step: straight ahead
        (_angle(600), _angle(600), (600, 600)),
        (_angle(43.6), _angle(725.4), (44, 725)),  # within half a step of the ends
        (-math.pi / 2, math.pi / 2, (128, 640)),
        (None, 0.0, (44, 384)),
        (0.0, None, (384, 725)),
    ],
)
def test_steps_covering(lo: float | None, hi: float | None, steps: tuple[int, int]) -> None:
    assert UG01.steps_covering(lo, hi) == steps
    first, last = steps
    # the requested steps cover the angles, and one step fewer at either end would not
    if lo is not None and first > 44:
        assert UG01.angle(first) <= lo + 1e-9 < UG01.angle(first + 1)
    if hi is not None and last < 725:
        assert UG01.angle(last - 1) < hi - 1e-9 <= UG01.angle(last)


def test_steps_covering_a_float32_angle_is_that_step() -> None:
    import numpy as np

    a = float(np.float32(_angle(300)))
    assert UG01.steps_covering(a, a) == (300, 300)


@pytest.mark.parametrize(
    ("lo", "hi", "message"),
    [
        (0.5, 0.4, "after its end"),
        (_angle(43.4), None, "outside this device's field of view"),
        (None, _angle(725.6), "outside this device's field of view"),
        (2.5, 3.0, r"-2\.0862\.\.2\.0923 rad \(steps 44\.\.725\)"),
    ],
)
def test_bad_crops_say_why(lo: float | None, hi: float | None, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        UG01.steps_covering(lo, hi)


# --- the emulated device --------------------------------------------------------------------


def test_md_start_end_sends_only_those_steps_and_reports_them() -> None:
    values = {100: 1100, 101: 1101, 200: 1200, 99: 999, 201: 2010}
    h = host(period=0.1, world=Fixed(values))
    h.send("MD0100020001001", at=0.0)
    (scan,) = h.until(0.25)
    assert isinstance(scan, ScanReply) and (scan.start_step, scan.end_step) == (100, 200)
    assert scan.values.size == 101
    assert (scan.values[0], scan.values[1], scan.values[-1]) == (1100, 1101, 1200)
    assert h.device.stats.snapshot().stream_steps == (100, 200)
    h.send("MD0384038401001", at=0.3)
    (one,) = h.until(0.5)
    assert isinstance(one, ScanReply) and one.values.size == 1
    assert h.device.stats.snapshot().stream_steps == (384, 384)


@pytest.mark.parametrize("firmware", ["3.1.04(02/Aug./2007)", "3.0.00", "2.9.99"])
def test_hs_is_refused_before_firmware_3_2(firmware: str) -> None:
    h = host(firmware=firmware)
    vv = h.one("VV")
    assert isinstance(vv, InfoReply) and vv.fields["FIRM"] == firmware
    for line in ("HS1", "HS0"):
        r = h.one(line)
        assert (r.status, r.outcome) == ("03", Outcome.UNSUPPORTED)
    assert h.device.modes[1] is False


@pytest.mark.parametrize("firmware", ["3.2.00", "3.4.03(17/Dec./2012)"])
def test_hs_on_firmware_3_2_and_later(firmware: str) -> None:
    h = host(firmware=firmware)
    assert [h.one(x).status for x in ("HS1", "HS1", "HS0", "HS0", "HS2")] == [
        "00",
        "02",
        "00",
        "02",
        "01",
    ]
    h.one("HS1")
    assert h.device.modes[1] is True
    h.one("RS")
    assert h.device.modes[1] is False


def test_cr_slows_the_scans_from_the_next_one_on() -> None:
    h = host(period=0.1)
    assert h.one("CR10", at=0.05).status == "00"
    level, _, period = h.device.modes
    assert level == 10 and period == pytest.approx(0.1 / 0.9)
    h.send("MD0044072501003", at=0.15)
    # scan 1 still starts at 0.1 s (it was under way); from then on one every 0.111 s
    assert stamps_of(h.until(1.0)) == [211, 322, 433]
    assert h.one("CR10").status == "03"  # already at that speed
    assert h.one("CR99").status == "00"  # back to the initial speed
    assert h.device.modes[0] == 0 and h.device.modes[2] == pytest.approx(0.1)
    assert h.one("CR00").status == "03"


def test_rs_puts_the_default_speed_back() -> None:
    h = host(period=0.1)
    h.one("CR05", at=0.0)
    assert h.device.modes[2] > 0.1
    h.one("RS", at=0.02)
    assert h.device.modes[:1] == (0,) and h.device.modes[2] == pytest.approx(0.1)


def test_ii_reports_the_motor_level() -> None:
    h = host()
    h.one("CR04")
    ii = h.one("II")
    assert isinstance(ii, InfoReply) and "4" in ii.fields["SCSP"]


@pytest.mark.parametrize("firmware", ["", "3.2", "v3.2.00", "3.2.00;x"])
def test_bad_firmware_versions_are_refused(firmware: str) -> None:
    with pytest.raises(ValueError, match=r"MAJOR\.MINOR\.PATCH"):
        DeviceConfig(firmware=firmware)
    assert ScipDevice(DeviceConfig(firmware="3.2.00")).modes[1] is False


# --- bad flags: exit 2, one line ---------------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "env", "needle"),
    [
        (["--angle-min", "1", "--angle-max", "0.5"], {}, "the crop's start 1 rad is after its end"),
        (["--angle-min", "4"], {}, "--angle-min: 4 is not a number in -3.14159..3.14159 rad"),
        (["--angle-max", "nan"], {}, "--angle-max: nan is not"),
        (["--angle-max", "-90"], {}, "--angle-max: -90 is not"),
        ([], {"LOCALMAP_ANGLE_MIN": "0.3", "LOCALMAP_ANGLE_MAX": "0.2"}, "after its end"),
        (["--motor-speed", "11"], {}, "--motor-speed: 11 is not a whole number in 0..10"),
        (["--motor-speed", "-1"], {}, "--motor-speed: -1 is not"),
        (["--motor-speed", "99"], {}, "--motor-speed: 99 is not"),
        (["--motor-speed", "fast"], {}, "--motor-speed: fast is not"),
        ([], {"LOCALMAP_HIGH_SENSITIVITY": "maybe"}, "LOCALMAP_HIGH_SENSITIVITY: 'maybe'"),
    ],
)
def test_bad_knobs_exit_2_with_one_line(
    args: list[str],
    env: dict[str, str],
    needle: str,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from scanner_service.__main__ import main

    for k, v in env.items():
        monkeypatch.setenv(k, v)
    try:
        code = main(["--port", "x", *args])
    except SystemExit as e:  # argparse's own
        code = int(e.code or 0)
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and needle in err, err
