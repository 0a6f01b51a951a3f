"""The device's own knobs, running: the driver on the emulator's pty asks for the crop's steps
only (the emulator reports what it was asked), sets HS and CR and carries on whatever the
answer; the scanner service exits 2 on a crop the device cannot scan, and a cropped scanner's
map agrees with an uncropped one everywhere inside the crop. Every wait is on an event."""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
import zenoh

from common.keys import Keys
from common.messages import Grid, Scan, decode_grid, decode_scan
from scanner_service.driver import UrgDriver
from scanner_service.emulator import DeviceConfig, Emulator, ScipDevice
from scanner_service.errors import SettingMismatch
from scanner_service.knobs import Knobs
from scanner_service.scip.status_codes import Outcome
from tests.conftest import CaptureWorld, Router, Service
from tests.support.samples import Samples, decoded
from tests.support.services import start_mapper, start_scanner

PERIOD = 0.02
STEP = 2 * math.pi / 1024
OLD_FIRMWARE = "3.1.04(02/Aug./2007)"  # the real URG-04LX's (fixtures: urg04lx_aist_vv.bin)


def _angle(step: float) -> float:
    return (step - 384) * STEP


def _emulator(tmp_path: Path, name: str = "hokuyo", **kw: object) -> Emulator:
    config = DeviceConfig(period=PERIOD, noise=False, **kw)  # type: ignore[arg-type]
    return Emulator(config, link=tmp_path / name)


@pytest.fixture
def emu(tmp_path: Path) -> Iterator[Emulator]:
    with _emulator(tmp_path) as e:
        yield e


def _device(e: Emulator) -> ScipDevice:
    d = e.device
    assert isinstance(d, ScipDevice)
    return d


# --- the crop: the steps requested ----------------------------------------------------------


@pytest.mark.parametrize(
    ("lo", "hi", "steps"),
    [
        (None, None, (44, 725)),
        (_angle(44), _angle(725), (44, 725)),  # the device's own ends
        (_angle(43.7), None, (44, 725)),  # within half a step of the first
        (-math.pi / 2, math.pi / 2, (128, 640)),
        (_angle(100.4), _angle(200.6), (100, 201)),  # between steps: the steps around
        (0.0, 0.0, (384, 384)),  # one step
        (_angle(725), _angle(725), (725, 725)),  # one step, the last
    ],
)
def test_the_crop_requests_the_steps_that_cover_it(
    emu: Emulator, lo: float | None, hi: float | None, steps: tuple[int, int]
) -> None:
    with UrgDriver(emu.path, knobs=Knobs(lo, hi), calibration_samples=0) as d:
        ts = d.read_scan()
        assert d.steps == steps
        assert emu.stats.stream_steps == steps
        first, last = steps
        r = ts.reply
        assert (r.start_step, r.end_step) == steps
        assert r.values.size == last - first + 1


def test_a_crop_beyond_the_device_is_refused_before_any_scan(emu: Emulator) -> None:
    d = UrgDriver(emu.path, knobs=Knobs(2.5, 3.0), calibration_samples=0)
    with pytest.raises(SettingMismatch, match="outside this device's field of view"):
        d.open()
    assert not d.is_open and emu.stats.stream_steps is None


# --- HS and CR --------------------------------------------------------------------------------


@pytest.mark.parametrize("firmware", ["3.2.00", "3.4.03(17/Dec./2012)"])
def test_high_sensitivity_is_set_on_firmware_3_2_and_later(tmp_path: Path, firmware: str) -> None:
    with _emulator(tmp_path, firmware=firmware) as e:
        with UrgDriver(e.path, knobs=Knobs(high_sensitivity=True), calibration_samples=0) as d:
            d.read_scan()
            assert d.modes == {"high sensitivity on": Outcome.SET}
            assert _device(e).modes[1] is True
        knobs = Knobs(high_sensitivity=False)
        with UrgDriver(e.path, knobs=knobs, calibration_samples=0) as d:
            d.read_scan()
            assert _device(e).modes[1] is False  # RS put normal back: HS0 answers "already"
            assert d.modes == {"high sensitivity off": Outcome.ALREADY}


def test_high_sensitivity_refused_by_firmware_3_1_and_the_driver_carries_on(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="scanner_service")
    with _emulator(tmp_path, firmware=OLD_FIRMWARE) as e:
        with UrgDriver(e.path, knobs=Knobs(high_sensitivity=True), calibration_samples=0) as d:
            assert d.info.firmware == OLD_FIRMWARE
            scans = [d.read_scan() for _ in range(3)]
            assert d.modes == {"high sensitivity on": Outcome.UNSUPPORTED}
            assert _device(e).modes[1] is False
            d.restart()  # a new stream, the same session: nothing more to say
            scans.append(d.read_scan())
        assert all(s.reply.values.size == 682 for s in scans)
        lines = [r.getMessage() for r in caplog.records if "high sensitivity" in r.getMessage()]
        assert len(lines) == 1, lines
        assert "not supported by this device (status 03" in lines[0]
        assert "carrying on" in lines[0]


@pytest.mark.parametrize(("level", "outcome"), [(0, Outcome.ALREADY), (1, Outcome.SET)])
def test_motor_speed_levels(emu: Emulator, level: int, outcome: Outcome) -> None:
    with UrgDriver(emu.path, knobs=Knobs(motor_speed=level), calibration_samples=0) as d:
        d.read_scan()
        assert d.modes == {f"motor speed level {level}": outcome}
        got, _, period = _device(emu).modes
        assert got == level
        assert period == pytest.approx(PERIOD / (1 - 0.01 * level))


def test_motor_speed_level_10_slows_the_scans(emu: Emulator) -> None:
    with UrgDriver(emu.path, knobs=Knobs(motor_speed=10), calibration_samples=0) as d:
        # five gaps within one stream (a loaded machine may stall one and restart it)
        runs: list[list[int]] = [[]]
        while len(runs[-1]) < 6:
            restarts = d.stats.stream_restarts
            stamp = d.read_scan().device_ms
            if d.stats.stream_restarts != restarts:
                runs.append([])
            runs[-1].append(stamp)
            assert len(runs) < 5, runs
        assert d.modes == {"motor speed level 10": Outcome.SET}
    gaps = np.diff(runs[-1])
    # 20 ms scans, 10 % slower: 22.2 ms apart on the device's millisecond counter
    assert set(gaps.tolist()) <= {22, 23}, gaps


# --- the service ------------------------------------------------------------------------------


def _scanner_exit(spawn: type[Service], link: Path, *args: str) -> tuple[int, list[str]]:
    svc = spawn(["-m", "scanner_service", "--port", str(link), "--no-ros2", *args])
    code = svc.wait(30)
    return code, [line for line in svc.lines if "error" in line]


def test_the_service_exits_2_on_a_crop_outside_the_device(
    emu: Emulator, spawn: type[Service], router: Router
) -> None:
    code, errors = _scanner_exit(spawn, Path(emu.path), "--angle-max", "3", *router.client_args)
    assert code == 2
    assert len(errors) == 1
    assert "--angle-min/--angle-max: crop angle 3 rad is outside" in errors[0]
    assert "-2.0862..2.0923 rad" in errors[0]


def test_the_service_on_old_firmware_says_so_once_and_streams(
    tmp_path: Path, spawn: type[Service], router: Router, zsession: zenoh.Session
) -> None:
    keys = Keys(f"knobs{time.monotonic_ns() % 100000}")
    scans = Samples(zsession, keys.scan, decoded(decode_scan))
    with _emulator(tmp_path, firmware=OLD_FIRMWARE) as e:
        svc = start_scanner(
            spawn,
            e.path,
            "--prefix",
            keys.prefix,
            "--no-ros2",
            "--high-sensitivity",
            "--motor-speed",
            "4",
            "--log-level",
            "info",
            *router.client_args,
        )
        svc.wait_for(r"high sensitivity on: not supported by this device \(status 03")
        svc.wait_for(r"motor speed level 4: set")
        svc.wait_for(r"streaming from")
        scans.wait_count(3)
        assert _device(e).modes[0] == 4
        assert sum("high sensitivity" in line for line in svc.lines) == 1


def test_a_slowed_motor_is_no_lost_scan(
    tmp_path: Path,
    spawn: type[Service],
    router: Router,
    zsession: zenoh.Session,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The spec gives no speed per CR level: at level 10 here the motor turns at half speed,
    and the sequence numbers still count one per scan."""
    from scanner_service.emulator import device

    monkeypatch.setattr(device, "MOTOR_SLOWDOWN", 0.05)
    keys = Keys(f"slow{time.monotonic_ns() % 100000}")
    scans = Samples(zsession, keys.scan, decoded(decode_scan))
    # PP says 600 rpm whatever the emulated period: 0.1 s, the real device's, so PP is right
    with Emulator(DeviceConfig(period=0.1, noise=False), link=tmp_path / "slow") as e:
        args = ("--prefix", keys.prefix, "--no-ros2", "--motor-speed", "10")
        start_scanner(spawn, e.path, *args, *router.client_args)
        got = scans.wait_count(8)
        assert _device(e).modes[2] == pytest.approx(0.2)
    stamps = np.diff([s.device_stamp_ms for s in got])
    assert set(stamps.tolist()) <= {200, 201}, stamps  # twice PP's 100 ms: the motor is slowed
    steps = np.diff([s.seq for s in got])
    assert set(steps.tolist()) == {1}, steps


# --- the map inside the crop ------------------------------------------------------------------


def _inside(grid: Grid, lo: float, hi: float) -> npt.NDArray[np.bool_]:
    """Cells every corner of which lies in the sector lo..hi (rad) seen from the scanner (at
    the grid's centre): no beam outside the sector can touch them."""
    n, res = grid.width, grid.resolution
    x0, y0 = grid.position[0], grid.position[1]
    xs = x0 + res * np.arange(n + 1)
    ys = y0 + res * np.arange(n + 1)
    cx, cy = np.meshgrid(xs, ys)  # corner (row, col)
    a = np.arctan2(cy, cx)
    ok = (a >= lo) & (a <= hi) & (np.hypot(cx, cy) > 1e-9)
    inside: npt.NDArray[np.bool_] = ok[:-1, :-1] & ok[:-1, 1:] & ok[1:, :-1] & ok[1:, 1:]
    return inside


def test_a_cropped_scanner_maps_the_same_cells_inside_its_crop(
    tmp_path: Path, spawn: type[Service], router: Router, zsession: zenoh.Session
) -> None:
    lo, hi = -0.8, 1.2
    first, last = math.floor(lo / STEP + 384), math.ceil(hi / STEP + 384)  # 253, 580
    tag = time.monotonic_ns() % 100000
    full, crop = Keys(f"full{tag}"), Keys(f"crop{tag}")
    grids = {k.prefix: Samples(zsession, k.grid, decoded(decode_grid)) for k in (full, crop)}
    cropped_scans: Samples[Scan] = Samples(zsession, crop.scan, decoded(decode_scan))
    world = CaptureWorld()  # the real capture, every scan the same
    with (
        Emulator(DeviceConfig(world=world, period=0.05, noise=False), link=tmp_path / "a") as a,
        Emulator(DeviceConfig(world=world, period=0.05, noise=False), link=tmp_path / "b") as b,
    ):
        for keys in (full, crop):
            start_mapper(spawn, "--prefix", keys.prefix, *router.client_args)
        common = ("--no-ros2", *router.client_args)
        start_scanner(spawn, a.path, "--prefix", full.prefix, *common)
        cropped = ("--angle-min", str(lo), "--angle-max", str(hi))
        start_scanner(spawn, b.path, "--prefix", crop.prefix, *cropped, *common)
        scan = cropped_scans.wait()
        g_full = grids[full.prefix].wait(lambda g: g.scan_seq >= 2)
        g_crop = grids[crop.prefix].wait(lambda g: g.scan_seq >= 2)
        assert b.stats.stream_steps == (first, last)
        assert a.stats.stream_steps == (44, 725)
    # the scan carries the crop's steps only, its angles consistent
    assert scan.ranges.size == scan.angles.size == last - first + 1
    assert scan.angle_min == pytest.approx(_angle(first)) == pytest.approx(float(scan.angles[0]))
    assert scan.angle_max == pytest.approx(_angle(last)) == pytest.approx(float(scan.angles[-1]))
    assert scan.angle_min <= lo and scan.angle_max >= hi
    shape = (g_full.height, g_full.width)
    full_cells, crop_cells = g_full.data.reshape(shape), g_crop.data.reshape(shape)
    inside = _inside(g_full, scan.angle_min, scan.angle_max)
    unknown = g_full.values.unknown
    assert np.count_nonzero(inside & (full_cells != unknown)) > 1000  # the crop sees a lot
    assert np.array_equal(full_cells[inside], crop_cells[inside])
    # and outside it the cropped map knows less: the steps it did not ask for are not there
    assert np.count_nonzero(crop_cells != unknown) < np.count_nonzero(full_cells != unknown)
