"""The emulator behind a real pty, driven by a real pyserial client; replay; the CLI.

Every wait is on bytes arriving or a process line, bounded by a timeout; nothing sleeps.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
import serial

from scanner_service.emulator import DeviceConfig, Emulator, Faults, ReplayDevice, ScipDevice
from scanner_service.emulator.__main__ import main
from scanner_service.errors import DataError, ProtocolError
from scanner_service.scip import InfoReply, Reply, ReplyParser, ScanReply, StreamAck
from tests.conftest import FIXTURES, ROOT
from tests.scip_support import replies_of
from tests.support.leaks import Snapshot

if TYPE_CHECKING:
    from tests.conftest import Service

FAST = DeviceConfig(period=0.02, noise=False, qt_inflight=0.0)


def read_until(
    port: serial.Serial, done: int, timeout: float = 5.0, buf: bytearray | None = None
) -> bytes:
    """Read (into ``buf``, if given) until it holds ``done`` replies (LF LF)."""
    buf = bytearray() if buf is None else buf
    deadline = time.monotonic() + timeout
    while (got := buf.count(b"\n\n")) < done:
        if time.monotonic() > deadline:
            pytest.fail(f"only {got} of {done} replies in {timeout} s: {bytes(buf)!r}")
        buf += port.read(max(1, port.in_waiting))
    return bytes(buf)


def next_reply(port: serial.Serial, parser: ReplyParser, timeout: float = 5.0) -> Reply:
    """The next reply from a port that may still be streaming (partial data stays queued)."""
    deadline = time.monotonic() + timeout
    while (r := parser.next_reply()) is None:
        if time.monotonic() > deadline:
            pytest.fail(f"no reply in {timeout} s")
        parser.feed(port.read(max(1, port.in_waiting)))
    return r


def next_clean_reply(port: serial.Serial, parser: ReplyParser) -> Reply:
    """Like :func:`next_reply`, skipping one garbled block: pyserial's open() and
    reset_input_buffer() flush the tty, which can cut a streaming reply in half."""
    try:
        return next_reply(port, parser)
    except ProtocolError:
        return next_reply(port, parser)


def ask(port: serial.Serial, line: bytes, n: int = 1) -> list[Reply]:
    port.write(line)
    return replies_of(read_until(port, n))


OpenPort = Callable[[str | Path], serial.Serial]


@pytest.fixture
def open_port() -> Iterator[OpenPort]:
    """``open_port(path)`` opens a pyserial client; every one is closed after the test."""
    ports: list[serial.Serial] = []

    def _open(path: str | Path) -> serial.Serial:
        port = serial.serial_for_url(str(path), baudrate=115200, timeout=0.5)
        ports.append(port)
        return port

    yield _open
    for p in ports:
        p.close()


def test_pty_info_and_stream_through_a_symlink(tmp_path: Path, open_port: OpenPort) -> None:
    link = tmp_path / "hokuyo"
    with Emulator(FAST, link=link) as emu:
        assert os.readlink(link) == emu.path and emu.path.startswith("/dev/pts/")
        port = open_port(link)
        vv, pp = ask(port, b"VV\nPP\n", 2)
        assert isinstance(vv, InfoReply) and vv.fields["PROD"].endswith("UG01(Simple-URG)")
        assert isinstance(pp, InfoReply) and pp.fields["AMIN"] == "44"
        ack, *scans = ask(port, b"MD0044072501003\r\n", 4)
        assert isinstance(ack, StreamAck) and ack.scans_requested == 3
        assert [r.echo for r in scans] == [f"MD00440725010{n:02d}" for n in (2, 1, 0)]
        assert all(isinstance(r, ScanReply) and len(r.values) == 682 for r in scans)
        assert emu.wait_for(lambda s: s.scans_sent == 3 == s.clean_scans_sent, 1.0)
    assert not os.path.lexists(link)


def test_faults_through_the_pty(open_port: OpenPort) -> None:
    faults = Faults()
    with Emulator(FAST, faults=faults) as emu:
        port = open_port(emu.path)
        faults.corrupt_next(1)
        port.write(b"MD0044072501003\n")
        p = ReplyParser()
        p.feed(read_until(port, 4))
        assert isinstance(p.next_reply(), StreamAck)
        with pytest.raises(ValueError, match="checksum"):
            p.next_reply()
        assert isinstance(p.next_reply(), ScanReply) and isinstance(p.next_reply(), ScanReply)
        assert emu.stats.corrupted_scans == 1 and emu.stats.clean_scans_sent == 2


def test_unplug_then_replug_behind_the_same_link(tmp_path: Path, open_port: OpenPort) -> None:
    link = tmp_path / "hokuyo"
    with Emulator(FAST, link=link) as emu:
        old_path = emu.path
        old = open_port(link)
        assert ask(old, b"BM\n")[0].status == "00"
        emu.unplug()
        assert not emu.plugged and not os.path.lexists(link)
        with pytest.raises(serial.SerialException):
            old.read(1)
        emu.replug()  # the old client still holds the old pts, so the number cannot recur
        assert os.readlink(link) == emu.path != old_path
        new = open_port(link)
        (ii,) = ask(new, b"II\n")
        assert isinstance(ii, InfoReply) and ii.fields["LASR"] == "OFF"  # power-cycled
        assert int(ii.fields["TIME"], 16) < 5000


def test_closing_the_client_keeps_the_device(open_port: OpenPort) -> None:
    with Emulator(FAST) as emu:
        port = open_port(emu.path)
        ask(port, b"MD0044072501000\n")
        port.close()  # the stream goes on with nobody reading, as on a real device
        assert emu.wait_for(lambda s: s.scans_sent >= 3, 2.0)
        again = open_port(emu.path)
        again.reset_input_buffer()
        again.write(b"QT\n")
        parser = ReplyParser()
        while (r := next_clean_reply(again, parser)).command != "QT":  # stale scans first
            assert isinstance(r, ScanReply)
        assert r.status == "00"


def test_a_stale_stream_arrives_unasked(open_port: OpenPort) -> None:
    config = DeviceConfig(period=0.02, initial_state="streaming", stale_command="MD0044072501000")
    with Emulator(config) as emu:
        port = open_port(emu.path)
        first = next_clean_reply(port, ReplyParser())
        assert isinstance(first, ScanReply) and first.echo == "MD0044072501000"


def test_output_is_not_echoed_back_before_a_client_opens() -> None:
    """The slave is raw from the start: with the tty's default ECHO, the device's own output
    would come back to it as input while no client has configured the port."""
    config = DeviceConfig(period=0.01, initial_state="streaming", qt_inflight=0.0)
    with Emulator(config) as emu:
        assert emu.wait_for(lambda s: s.scans_sent >= 3, 2.0)
        assert emu.stats.commands == 0


def test_no_fd_or_thread_leak(tmp_path: Path) -> None:
    before = Snapshot.take()
    for _ in range(3):
        emu = Emulator(FAST, link=tmp_path / "hokuyo")
        emu.start()
        port = serial.serial_for_url(emu.path, timeout=0.5)
        assert ask(port, b"VV\n")[0].status == "00"
        emu.unplug()
        emu.replug()
        port.close()
        emu.stop()
        emu.stop()
    assert before.new_fds() == {} and before.new_threads() == []
    assert not os.path.lexists(tmp_path / "hokuyo")


def test_constructor_is_cheap_and_lifecycle_is_checked() -> None:
    before = Snapshot.take()
    emu = Emulator()
    assert before.new_fds() == {} and not emu.plugged
    with pytest.raises(RuntimeError):
        emu.unplug()
    with pytest.raises(RuntimeError):
        _ = emu.path
    with emu, pytest.raises(RuntimeError):
        emu.start()


def test_replay_serves_the_real_session_byte_exact(open_port: OpenPort) -> None:
    recorded = (FIXTURES / "urg04lx_aist_session_sensor_to_host.bin").read_bytes()
    host_lines = (FIXTURES / "urg04lx_aist_session_host_to_sensor.txt").read_bytes().split()
    emu = Emulator.replay(
        FIXTURES / "urg04lx_aist_session_sensor_to_host.bin",
        FIXTURES / "urg04lx_aist_session_host_to_sensor.txt",
    )
    with emu:
        port = open_port(emu.path)
        got = bytearray()
        for i, line in enumerate(host_lines, 1):  # one at a time, as a driver would
            port.write(line + b"\n")
            read_until(port, i, buf=got)
        assert bytes(got) == recorded and len(recorded) == 3222
        device = emu.device
        assert isinstance(device, ReplayDevice)
        assert device.unmatched == [] and device.served == 10 and device.remaining == 0


def test_replay_by_echo_and_unmatched_lines() -> None:
    recorded = (FIXTURES / "urg04lx_aist_session_sensor_to_host.bin").read_bytes()
    d = ReplayDevice(recorded)
    first_vv = d.receive(b"VV\n", 0.0)
    assert recorded.startswith(first_vv) and first_vv.endswith(b"SERI:H0706400;F\n\n")
    assert d.receive(b"GD0044072501\r", 0.0) == recorded[-2134:]
    assert d.receive(b"VV\n", 0.0) == b"VV\n0Ee\n\n"  # nothing left after the GD
    assert d.unmatched == [b"VV"]
    with pytest.raises(ValueError, match="10 replies"):
        ReplayDevice(recorded, b"VV\nPP\n")


def test_cli_runs_until_sigint_and_removes_its_link(
    tmp_path: Path, spawn: type[Service], open_port: OpenPort
) -> None:
    link = tmp_path / "hokuyo"
    svc = spawn(["-m", "scanner_service.emulator", "--link", str(link), "--period", "0.02"])
    m = svc.wait_for(r"^emulator ready: (/dev/pts/\d+) link: (.+)$")
    assert m.group(2) == str(link) and os.readlink(link) == m.group(1)
    port = open_port(link)
    assert ask(port, b"VV\n")[0].status == "00"
    assert ask(port, b"GD0044072501\n")[0].status == "10"
    port.close()
    assert svc.stop(signal.SIGINT) == 0
    assert not os.path.lexists(link)
    assert svc.lines == [m.group(0)]  # exactly one line of output


def test_cli_serves_a_model_on_tcp(spawn: type[Service], open_port: OpenPort) -> None:
    svc = spawn(["-m", "scanner_service.emulator", "--model", "ust-10lx", "--tcp", "127.0.0.1:0"])
    url = svc.wait_for(r"^emulator ready: (socket://127\.0\.0\.1:\d+)$").group(1)
    port = open_port(url)
    vv, pp = ask(port, b"VV\nPP\n", 2)
    assert isinstance(vv, InfoReply) and vv.fields["PROD"].endswith("UST-10LX")
    assert isinstance(pp, InfoReply) and (pp.fields["AMAX"], pp.fields["SCAN"]) == ("1080", "2400")
    assert ask(port, b"SCIP2.0\n")[0].status == "0E"
    assert svc.stop(signal.SIGINT) == 0
    assert len(svc.lines) == 1


def test_cli_serial_is_what_vv_reports(spawn: type[Service], open_port: OpenPort) -> None:
    svc = spawn(["-m", "scanner_service.emulator", "--serial", "H1000002", "--period", "0.02"])
    port = open_port(svc.wait_for(r"^emulator ready: (/dev/pts/\d+)$").group(1))
    (vv,) = ask(port, b"VV\n")
    assert isinstance(vv, InfoReply) and vv.fields["SERI"] == "H1000002"
    assert svc.stop(signal.SIGTERM) == 0


def test_cli_replay_and_sigterm(spawn: type[Service], open_port: OpenPort) -> None:
    bin_path = FIXTURES / "urg04lx_aist_session_sensor_to_host.bin"
    svc = spawn(["-m", "scanner_service.emulator", "--replay", str(bin_path)])
    m = svc.wait_for(r"^emulator ready: (/dev/pts/\d+)$")
    port = open_port(m.group(1))
    port.write(b"PP\n")
    assert read_until(port, 1) == (FIXTURES / "urg04lx_aist_pp.bin").read_bytes()
    assert svc.stop(signal.SIGTERM) == 0


def test_cli_bad_pp_and_bad_char_scans(spawn: type[Service], open_port: OpenPort) -> None:
    argv = ["--period", "0.02", "--bad-pp", "1", "--bad-char-scans", "2,3", "--no-noise"]
    svc = spawn(["-m", "scanner_service.emulator", *argv])
    port = open_port(svc.wait_for(r"^emulator ready: (/dev/pts/\d+)$").group(1))
    first, second = ask(port, b"PP\nPP\n", 2)
    assert isinstance(first, InfoReply) and first.fields["AMAX"] == "10000"
    assert isinstance(second, InfoReply) and second.fields["AMAX"] == "725"
    port.write(b"MD0044072501004\n")  # the ack, then scans 1..4, of which 2 and 3 are bad
    p = ReplyParser()
    p.feed(read_until(port, 5))
    assert isinstance(p.next_reply(), StreamAck) and isinstance(p.next_reply(), ScanReply)
    for _ in range(2):
        with pytest.raises(DataError):
            p.next_reply()
    last = p.next_reply()
    assert isinstance(last, ScanReply) and last.remaining == 0
    assert svc.stop(signal.SIGTERM) == 0


def test_cli_bad_flag_is_one_line_on_stderr() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "scanner_service.emulator", "--period", "fast"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and "--period" in proc.stderr


@pytest.mark.parametrize(
    ("argv", "reason"),
    [
        (["--bogus"], "unrecognized arguments"),
        (["--period", "0"], "must be positive"),
        (["--period", "1e-9"], "is not in 0.004..10 s"),  # it spun and answered nothing
        (["--period", "11"], "is not in 0.004..10 s"),
        (
            ["--drive", "spin", "--odom", "--odom-noise", "1" + "0" * 300],
            "--odom-noise: 1" + "0" * 49 + "…(301 characters) is not a number",
        ),
        (["--drive", "spin", "--odom", "--odom-noise", "1e308"], "not a number in 0..1"),
        (["--drive", "spin", "--odom", "--odom-drift", "-5"], "not a number in -1..1 rad/s"),
        (["--clock-start", str(1 << 24)], "24-bit"),
        (["--corrupt-rate", "2"], "probability"),
        (["--bad-char-scans", "0"], "scan numbers start at 1"),
        (["--bad-char-scans", "3,x"], "not a list of scan numbers"),
        (["--bad-pp", "-1"], "negative"),
        (["--initial-state", "nap"], "invalid choice"),
        (["--world", "/nonexistent/room.json"], "cannot read world file"),
        (["--replay-host", "x.txt"], "needs --replay"),
        (["--replay", "/nonexistent.bin"], "cannot read replay file"),
        (["--serial", "H1;2"], "serial 'H1;2'"),
        (["--replay", "x.bin", "--serial", "H2"], "cannot be combined with --replay"),
        (["--model", "LMS111"], "unknown model 'LMS111'"),
        (["--tcp", "10940"], "is not HOST:PORT"),
        (["--tcp", "127.0.0.1:70000"], "is not HOST:PORT"),
        (["--tcp", "127.0.0.1:0", "--link", "x"], "cannot be combined with --tcp"),
        (["--replay", "x.bin", "--model", "UST-10LX"], "cannot be combined with --replay"),
    ],
)
def test_cli_rejects_bad_flags(
    argv: list[str], reason: str, capsys: pytest.CaptureFixture[str]
) -> None:
    try:
        code = main(argv)
    except SystemExit as e:  # argparse's own errors
        code = int(e.code or 0)
    out, err = capsys.readouterr()
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and reason in err and err.startswith("localmap-emulator: error:")


def test_device_factory_gets_the_shared_faults_and_stats() -> None:
    emu = Emulator(FAST)
    with emu:
        device = emu.device
        assert isinstance(device, ScipDevice) and device.faults is emu.faults
