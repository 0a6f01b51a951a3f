"""The scanner's port reads whatever bytes are there in one call, on TCP and on a pty alike (the
behaviour bench_tcp.py measures the cost of): a burst the size of a 1081-step scan arrives in
a handful of reads, never one read per byte as pyserial's ``read(in_waiting)`` gives on a
socket. A port with no descriptor (``loop://``) keeps the blocking read."""

from __future__ import annotations

import os
import socket
import tty
from collections.abc import Callable

import pytest
import serial

from scanner_service.port import Port

BURST = bytes(range(48, 112)) * 52 + b"\n\n"  # 3330 bytes: about one UST-10LX scan reply


def _read_all(port: Port, n: int) -> tuple[bytes, int]:
    """Read until ``n`` bytes came; the bytes and how many reads returned any."""
    got, reads = b"", 0
    while len(got) < n:
        chunk = port.read()
        if chunk:
            reads += 1
            got += chunk
    return got, reads


def _check(port: Port, send: Callable[[bytes], object]) -> None:
    try:
        for _ in range(3):
            send(BURST)
            got, reads = _read_all(port, len(BURST))
            assert got == BURST
            assert reads <= 8, f"{reads} reads for {len(BURST)} bytes"
        assert port.read() == b""  # nothing more within the poll interval
    finally:
        port.close()


def test_a_socket_burst_takes_a_few_reads() -> None:
    with socket.create_server(("127.0.0.1", 0)) as server:
        host, port_number = server.getsockname()[:2]
        port = Port(f"socket://{host}:{port_number}", baudrate=115200, poll_s=0.5, write_timeout=1)
        conn, _ = server.accept()
        with conn:
            _check(port, conn.sendall)


def test_a_pty_burst_takes_a_few_reads() -> None:
    master, slave = os.openpty()
    try:
        tty.setraw(slave)
        port = Port(os.ttyname(slave), baudrate=115200, poll_s=0.5, write_timeout=1)
        _check(port, lambda data: os.write(master, data))
    finally:
        os.close(master)
        os.close(slave)


def test_a_closed_socket_is_an_error_not_silence() -> None:
    with socket.create_server(("127.0.0.1", 0)) as server:
        host, port_number = server.getsockname()[:2]
        port = Port(f"socket://{host}:{port_number}", baudrate=115200, poll_s=0.5, write_timeout=1)
        conn, _ = server.accept()
        conn.close()
        with pytest.raises(serial.SerialException):
            for _ in range(20):
                port.read()
        port.close()


def test_a_port_without_a_descriptor_keeps_the_blocking_read() -> None:
    port = Port("loop://", baudrate=115200, poll_s=0.05, write_timeout=1)
    port.write(b"VV\n")
    got, _ = _read_all(port, 3)
    assert got == b"VV\n"
    assert port.read() == b""
    port.close()
