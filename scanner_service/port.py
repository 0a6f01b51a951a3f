"""The scanner's byte stream: a pyserial port by URL, read in whole chunks.

One read takes whatever the transport holds, up to :data:`READ_CHUNK` bytes, in one system
call, on a device node, a pty and ``socket://host:port`` alike. pyserial's own idiom,
``read(max(1, in_waiting))``, is not enough on a socket: its socket handler's ``in_waiting``
says 1 whenever anything is readable (it only polls), so a 40 Hz, 1081-step stream became
~65,000 one-byte reads a second and a whole core (docs/benchmarks.md, "The scanner on TCP").
Here the port is non-blocking (timeout 0), a ``select`` waits up to the poll interval for the
first byte, and one ``read`` of :data:`READ_CHUNK` returns what is there: pyserial's read
loop stops after one ``recv``/``os.read`` when its timeout is 0.

A port with no file descriptor (a pyserial handler such as ``loop://`` or ``rfc2217://``)
keeps the blocking read with the poll interval as its timeout.
"""

from __future__ import annotations

import contextlib
import io
import select

import serial

READ_CHUNK = 65536  # more than a second of a 1081-step, 40 Hz stream (~3.3 kB a scan)


class Port:
    """An open pyserial port; :meth:`read` returns the bytes waiting (``b""`` after ``poll_s``
    with none). Errors are pyserial's and the OS's (``SerialException``, ``OSError``)."""

    def __init__(self, url: str, *, baudrate: int, poll_s: float, write_timeout: float) -> None:
        self._poll_s = poll_s
        self._serial = serial.serial_for_url(
            url, baudrate=baudrate, timeout=poll_s, write_timeout=write_timeout
        )
        self._fd: int | None = None
        try:
            fd = self._serial.fileno()
        except (AttributeError, io.UnsupportedOperation, serial.SerialException):
            return  # no descriptor to wait on: the blocking read with its timeout
        try:
            self._serial.timeout = 0
        except BaseException:
            self._serial.close()
            raise
        self._fd = fd

    def read(self) -> bytes:
        """What the port holds now, or what arrives first within the poll interval."""
        if self._fd is None:
            return bytes(self._serial.read(max(1, self._serial.in_waiting)))
        ready, _, _ = select.select([self._fd], [], [], self._poll_s)
        if not ready:
            return b""
        # EOF (a closed socket, a vanished tty) raises SerialException inside pyserial.
        return bytes(self._serial.read(READ_CHUNK))

    def write(self, data: bytes) -> None:
        self._serial.write(data)
        self._serial.flush()

    def close(self) -> None:
        with contextlib.suppress(serial.SerialException, OSError):
            self._serial.close()
