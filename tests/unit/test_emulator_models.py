"""Each emulated Hokuyo model, sans-I/O with a hand clock: its PP and VV replies (the UTM-30LX's
PP byte for byte against the real transcript), its sweep and scan period, the commands it
lacks, its boot protocol, and the driver's reading of what it lacks."""

from __future__ import annotations

import numpy as np
import pytest

from scanner_service.emulator import DeviceConfig, ScipDevice, default_world
from scanner_service.emulator.config import firmware_version
from scanner_service.emulator.models import MODELS, model_named, world_for
from scanner_service.geometry import Geometry
from scanner_service.scip import InfoReply, ScanReply, StatusReply
from scanner_service.scip.status_codes import Outcome, outcome
from tests.conftest import FIXTURES
from tests.unit.test_emulator import Host


def host(model: str, **kw: object) -> Host:
    cfg = DeviceConfig(model=model, qt_inflight=0.0, noise=False, **kw)  # type: ignore[arg-type]
    return Host(ScipDevice(cfg))


def in_scip2(name: str) -> Host:
    """The model just powered on and, if it boots in SCIP 1.1, switched to 2.0."""
    h = host(name)
    if MODELS[name].scip1_at_boot:
        h.send("SCIP2.0")
    return h


@pytest.mark.parametrize("name", list(MODELS))
def test_pp_and_vv_describe_the_model(name: str) -> None:
    m = MODELS[name]
    h = in_scip2(name)
    pp, vv = h.one("PP"), h.one("VV")
    assert isinstance(pp, InfoReply) and isinstance(vv, InfoReply)
    assert pp.fields == m.parameters()
    g = Geometry.from_pp(pp.fields)
    assert (g.amin, g.amax, g.afrt, g.ares) == (
        m.sweep.amin,
        m.sweep.amax,
        m.sweep.afrt,
        m.sweep.ares,
    )
    assert g.scan_period == pytest.approx(m.period)
    assert (vv.fields["PROD"], vv.fields["FIRM"], vv.fields["PROT"]) == (
        m.product,
        m.firmware,
        "SCIP 2.0",
    )
    firmware_version(vv.fields["FIRM"])  # each model's own firmware passes the config's check


def test_utm_pp_is_the_real_devices_byte_for_byte() -> None:
    real = (FIXTURES / "utm30lx_aist_pp.bin").read_bytes()
    assert ScipDevice(DeviceConfig(model="UTM-30LX")).receive(b"PP\n", 0.0) == real


@pytest.mark.parametrize("name", list(MODELS))
def test_a_stream_covers_the_models_steps_at_its_period(name: str) -> None:
    m = MODELS[name]
    h = in_scip2(name)
    last = m.sweep.steps - 1
    assert isinstance(h.one(f"MD{0:04d}{last + 1:04d}01000"), StatusReply)  # beyond: 04
    h.send(f"MD{m.sweep.amin:04d}{m.sweep.amax:04d}01003", at=0.0)
    scans = h.until(4 * m.period + 1e-6)
    assert len(scans) == 3
    assert all(isinstance(s, ScanReply) for s in scans)
    stamps = [s.timestamp_ms for s in scans if isinstance(s, ScanReply)]
    assert np.diff(stamps).tolist() == [round(m.period * 1000)] * 2
    values = [s.values for s in scans if isinstance(s, ScanReply)]
    assert {v.size for v in values} == {m.sweep.amax - m.sweep.amin + 1}


def test_md_end_step_is_checked_against_the_model() -> None:
    ust, urg = host("UST-10LX"), host("URG-04LX-UG01")
    assert ust.one("MD0000108001001").status == "00"
    assert ust.one("MD0000108101001").status == "04"
    assert urg.one("MD0000076901001").status == "04"


@pytest.mark.parametrize("name", [n for n, m in MODELS.items() if "CR" in m.lacks])
def test_commands_a_model_lacks_get_its_status_and_the_driver_reads_not_supported(
    name: str,
) -> None:
    m = MODELS[name]
    h = host(name)
    for command, line in (("CR", "CR02"), ("HS", "HS1")):
        r = h.one(line)
        assert r.status == m.lacks[command]
        assert outcome(line, r.status) is Outcome.UNSUPPORTED


def test_the_urg_04lx_boots_in_scip_1_1_and_switches() -> None:
    h = host("URG-04LX")
    d = h.device
    assert d.receive(b"QT\n", 0.0) == b"QT\nE\n\n"  # urg_c's test for SCIP 1.1: QT gets E
    assert d.receive(b"SCIP2.0\n", 0.0) == b"SCIP2.0\n0\n\n"
    assert d.receive(b"SCIP2.0\n", 0.0) == b"SCIP2.0\n0Ee\n\n"  # now in 2.0, like a UG01
    assert host("URG-04LX", initial_state="time_adjust").one("TM2").status == "00"


def test_hs_depends_on_the_firmware_only_on_models_with_hs() -> None:
    old = host("URG-04LX-UG01", firmware="3.1.04(02/Aug./2007)")
    assert old.one("HS1").status == "03"
    assert host("URG-04LX-UG01").one("HS1").status == "00"
    assert host("UST-10LX", firmware="9.9.99").one("HS1").status == "0F"  # lacks it at any


def test_the_world_is_cast_over_the_models_sweep() -> None:
    for m in MODELS.values():
        world = world_for(m, None)
        v = world.measure(0.0, m.period)
        assert v.size == m.sweep.steps
        assert (v[: m.sweep.amin] == 19).all() and (v[m.sweep.amax + 1 :] == 19).all()
    ust = world_for(MODELS["UST-10LX"], default_world()).measure(0.0, 0.025)
    assert ust[MODELS["UST-10LX"].sweep.afrt] > 20  # the room's far wall, straight ahead


def test_model_names_and_firmware_versions() -> None:
    assert model_named("ust-10lx") is MODELS["UST-10LX"]
    with pytest.raises(ValueError, match="choose one of URG-04LX-UG01"):
        model_named("LMS111")
    assert firmware_version("P.1.05(17/Apr./2009)") == (0, 1, 5)  # the UTM-30LX's [real]
    assert firmware_version("3.4.03(17/Dec./2012)") == (3, 4, 3)
    with pytest.raises(ValueError):
        DeviceConfig(model="nope")
