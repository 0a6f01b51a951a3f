"""The two ends the emulated scanner is reached through: a pseudo-terminal (USB) and a TCP
listener (Ethernet). Each moves bytes only; :mod:`.server` runs the device behind it.

* :class:`PtyLink`: the emulator keeps its own slave fd open, so the master never sees EIO/HUP
  when a client closes the port (a real device does not vanish when the host closes it).
* :class:`TcpLink`: one client at a time, as a UST or UTM-EW serves one; a new connection
  replaces the one before (the device behind them carries on, as a sensor does when its
  client goes away). Closing the link refuses connections until the next link listens.
"""

from __future__ import annotations

import contextlib
import errno
import os
import socket
import tty
from typing import Protocol

READ_SIZE = 4096


class Link(Protocol):
    """What the server polls and moves bytes through."""

    path: str
    """What a client opens: a tty path or a ``socket://host:port`` URL."""

    def fds(self) -> tuple[int, ...]:
        """The descriptors to poll for input (and, for the data one, output)."""
        ...

    @property
    def data_fd(self) -> int | None:
        """The descriptor bytes travel on (None: no client yet)."""
        ...

    def ready(self, fd: int) -> bytes:
        """``fd`` polled readable: the host's bytes (``b""`` if none, or a new client)."""
        ...

    def write(self, data: bytes | bytearray) -> int:
        """Write what the client takes now; the count written (0 with no client)."""
        ...

    def close(self) -> None: ...


class PtyLink:
    """A fresh pty pair (a new /dev/pts/N)."""

    def __init__(self) -> None:
        master, slave = os.openpty()
        try:
            tty.setraw(slave)
            os.set_blocking(master, False)
            self.path = os.ttyname(slave)
        except BaseException:
            os.close(master)
            os.close(slave)
            raise
        self._master, self._slave = master, slave

    def fds(self) -> tuple[int, ...]:
        return (self._master,)

    @property
    def data_fd(self) -> int | None:
        return self._master

    def ready(self, fd: int) -> bytes:
        try:
            return os.read(self._master, READ_SIZE)
        except BlockingIOError:
            return b""
        except OSError as e:
            if e.errno != errno.EIO:
                raise
            return b""

    def write(self, data: bytes | bytearray) -> int:
        try:
            return os.write(self._master, data)
        except BlockingIOError:
            return 0

    def close(self) -> None:
        os.close(self._master)
        os.close(self._slave)


class TcpLink:
    """A listening socket on ``host:port`` (0: a free port) and the client connected to it.

    :meth:`silence` leaves the current connection open and dead: nothing read from it, nothing
    written to it, no FIN, no RST (a half-open connection, as after a switch or the sensor
    lost it); the next client is served as usual.
    """

    def __init__(self, host: str, port: int) -> None:
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            listener.bind((host, port))
            listener.listen(4)
            listener.setblocking(False)
        except BaseException:
            listener.close()
            raise
        self._listener = listener
        self.host, self.port = listener.getsockname()[:2]
        self.path = f"socket://{self.host}:{self.port}"
        self._conn: socket.socket | None = None
        self._silent: list[socket.socket] = []

    def fds(self) -> tuple[int, ...]:
        conn = self._conn
        return (self._listener.fileno(),) + ((conn.fileno(),) if conn is not None else ())

    @property
    def data_fd(self) -> int | None:
        return self._conn.fileno() if self._conn is not None else None

    @property
    def connected(self) -> bool:
        return self._conn is not None

    def ready(self, fd: int) -> bytes:
        if fd == self._listener.fileno():
            self._accept()
            return b""
        conn = self._conn
        if conn is None or fd != conn.fileno():
            return b""
        try:
            data = conn.recv(READ_SIZE)
        except BlockingIOError:
            return b""
        except OSError:
            data = b""
        if not data:  # the client closed (or reset) its end
            self._drop()
        return data

    def write(self, data: bytes | bytearray) -> int:
        conn = self._conn
        if conn is None:
            return len(data)  # no one to hear it: the bytes are gone, as on the wire
        try:
            return conn.send(data)
        except BlockingIOError:
            return 0
        except OSError:
            self._drop()
            return len(data)

    def silence(self) -> None:
        """The current connection goes half-open (see the class docstring)."""
        if self._conn is not None:
            self._silent.append(self._conn)
            self._conn = None

    def close(self) -> None:
        self._drop()
        for s in self._silent:
            s.close()
        self._silent.clear()
        self._listener.close()

    def _accept(self) -> None:
        try:
            conn, _ = self._listener.accept()
        except (BlockingIOError, ConnectionAbortedError):
            return
        self._drop()
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._conn = conn

    def _drop(self) -> None:
        conn, self._conn = self._conn, None
        if conn is not None:
            with contextlib.suppress(OSError):
                conn.close()
