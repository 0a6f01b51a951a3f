"""The URG driver: owns the serial port, speaks SCIP through the sans-I/O codec.

The port is opened by URL (``serial.serial_for_url``), so the same code runs on a device node,
a udev or by-id symlink, an emulator's pty, or ``socket://host:port``. The constructor is cheap;
``open()`` resets the device from whatever state a previous process left it in and reads its
parameters; ``start()`` begins the MD stream; ``read_scan()`` returns one checked scan.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import time
from dataclasses import dataclass, field
from typing import Any

import serial

from scanner_service.clock import DeviceClock
from scanner_service.errors import (
    ChecksumError,
    FramingError,
    ProtocolError,
    ScannerDisconnected,
    ScannerTimeout,
    StatusError,
)
from scanner_service.geometry import Geometry
from scanner_service.scip import (
    InfoReply,
    Reply,
    ReplyParser,
    ScanReply,
    StreamAck,
    TimeReply,
    commands,
)

log = logging.getLogger(__name__)


@dataclass
class DriverStats:
    """Counters the service reports; every dropped reply is counted somewhere here."""

    scans: int = 0
    checksum_errors: int = 0
    framing_errors: int = 0
    timeouts: int = 0
    stream_errors: int = 0
    stale_replies: int = 0
    stream_restarts: int = 0
    last_error: str = ""

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass(frozen=True, slots=True)
class TimedScan:
    """A checked scan with the host time its timestamp line arrived."""

    reply: ScanReply
    arrival_ns: int
    device_ms: int  # unwrapped
    stamp_ns: int  # estimated host UNIX ns of step 0


@dataclass
class DeviceInfo:
    vendor: str = ""
    product: str = ""
    firmware: str = ""
    protocol: str = ""
    serial: str = ""
    extra: dict[str, str] = field(default_factory=dict)


class _ArrivalClock:
    """Notes the host time at which each reply's third line (the timestamp) completed.

    It follows the same framing as the parser (replies end on LF LF, stray LFs between replies
    are skipped), so its queue holds one entry per block the parser will produce.
    """

    def __init__(self) -> None:
        self.stamps: collections.deque[int | None] = collections.deque()
        self._between = True
        self._prev_lf = False
        self._line = 0
        self._stamp: int | None = None

    def clear(self) -> None:
        self.__init__()  # type: ignore[misc]

    def feed(self, data: bytes, now_ns: int) -> None:
        i, n = 0, len(data)
        while i < n:
            if self._between:
                while i < n and data[i] == 0x0A:
                    i += 1
                if i == n:
                    return
                self._between, self._prev_lf, self._line, self._stamp = False, False, 0, None
            j = data.find(b"\n", i)
            if j < 0:
                self._prev_lf = False
                return
            if j == i and self._prev_lf:
                self.stamps.append(self._stamp)
                self._between = True
                i = j + 1
                continue
            self._line += 1
            if self._line == 3:
                self._stamp = now_ns
            self._prev_lf = True
            i = j + 1

    def pop(self) -> int | None:
        return self.stamps.popleft() if self.stamps else None


class UrgDriver:
    """One URG scanner on one port URL."""

    def __init__(
        self,
        url: str,
        *,
        cluster: int = 1,
        skip: int = 0,
        baudrate: int = 115200,
        reply_timeout: float | None = None,
        calibration_samples: int = 8,
    ) -> None:
        if not 0 <= cluster <= 99:
            msg = f"cluster {cluster} is not 0..99"
            raise ValueError(msg)
        if not 0 <= skip <= 9:
            msg = f"skip {skip} is not 0..9"
            raise ValueError(msg)
        self.url = url
        self.cluster = max(1, cluster)
        self.skip = skip
        self.baudrate = baudrate
        self._reply_timeout = reply_timeout
        self._calibration_samples = calibration_samples
        self._port: serial.Serial | None = None
        self._parser = ReplyParser()
        self._arrivals = _ArrivalClock()
        self.clock = DeviceClock()
        self.stats = DriverStats()
        self.geometry: Geometry | None = None
        self.info = DeviceInfo()
        self.status: dict[str, str] = {}
        self._streaming = False
        self._stream_id = 0
        self._md_echo = ""
        self._last_good = 0.0
        self._last_arrival: int | None = None

    # --- lifecycle -----------------------------------------------------------------------

    @property
    def is_open(self) -> bool:
        return self._port is not None

    def open(self) -> None:
        """Open the port and bring the device to a known state, whatever it was doing."""
        try:
            self._port = serial.serial_for_url(
                self.url, baudrate=self.baudrate, timeout=0.05, write_timeout=1.0
            )
        except (serial.SerialException, OSError, ValueError) as e:
            self._port = None
            raise ScannerDisconnected(f"cannot open {self.url}: {e}") from e
        try:
            self._reset_device()
        except BaseException:
            self._close_port()
            raise

    def close(self) -> None:
        """Stop the stream (QT) and close the port. Safe to call twice or after a fault."""
        if self._port is None:
            return
        if self._streaming:
            with contextlib.suppress(ScannerDisconnected):
                self._write(commands.QT)
        self._close_port()

    def _close_port(self) -> None:
        port, self._port = self._port, None
        self._streaming = False
        self._parser.clear()
        self._arrivals.clear()
        if port is not None:
            try:
                port.close()
            except (serial.SerialException, OSError):
                log.debug("close failed", exc_info=True)

    def __enter__(self) -> UrgDriver:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- start-up ------------------------------------------------------------------------

    def _reset_device(self) -> None:
        self._drain()
        # Stop a stream a previous process may have left running, leave time-adjust mode,
        # make sure of SCIP 2.0 (a UG01 answers 0Ee: already 2.0), then reset.
        self._command(commands.QT, "QT", accept_any=True)
        self._command(commands.TM2, "TM2", accept_any=True)
        self._command(commands.SCIP2, "SCIP2.0", accept_any=True)
        self._command(commands.RS, "RS", accept_any=True)
        self._drain()
        self.clock.reset()
        vv = self._info(commands.VV, "VV")
        self.info = DeviceInfo(
            vendor=vv.get("VEND", ""),
            product=vv.get("PROD", ""),
            firmware=vv.get("FIRM", ""),
            protocol=vv.get("PROT", ""),
            serial=vv.get("SERI", ""),
        )
        self.geometry = Geometry.from_pp(self._info(commands.PP, "PP"))
        self.status = self._info(commands.II, "II")
        # Until TM1 says otherwise, assume the timestamp line arrives once the sweep from
        # step 0 to the last valid step is over.
        g = self.geometry
        self.clock.default_latency_s = (g.amax + 1) * g.step_time
        self._calibrate_clock()

    def _calibrate_clock(self) -> None:
        """TM0, a few TM1 round trips, TM2: the device-to-host offset from the quickest one."""
        if self._calibration_samples <= 0:
            return
        try:
            self._command(commands.TM0, "TM0")
            for _ in range(self._calibration_samples):
                t0 = time.time_ns()
                reply = self._command(commands.TM1, "TM1")
                t1 = time.time_ns()
                if isinstance(reply, TimeReply):
                    device_ms = self.clock.unwrap(reply.timestamp_ms)
                    self.clock.calibrate(device_ms, (t0 + t1) // 2, t1 - t0)
        except (StatusError, ScannerTimeout, ProtocolError) as e:
            log.info("time calibration unavailable (%s); using arrival times only", e)
        finally:
            self._command(commands.TM2, "TM2", accept_any=True)

    def _drain(self) -> None:
        """Discard whatever the device is still sending (a leftover stream, half a reply)."""
        port = self._require_port()
        deadline = time.monotonic() + 0.5
        quiet_since = time.monotonic()
        while time.monotonic() < deadline:
            data = self._read_some(port)
            now = time.monotonic()
            if data:
                quiet_since = now
            elif now - quiet_since >= 0.06:
                break
        self._parser.clear()
        self._arrivals.clear()

    def _info(self, cmd: bytes, name: str) -> dict[str, str]:
        reply = self._command(cmd, name)
        if not isinstance(reply, InfoReply):
            msg = f"{name}: expected an info reply, got {type(reply).__name__}"
            raise FramingError(msg)
        return reply.fields

    def _command(self, cmd: bytes, name: str, *, accept_any: bool = False) -> Reply | None:
        """Send ``cmd`` and return its reply, skipping replies to other commands.

        With ``accept_any`` (the start-up resets), any status is fine and a device that does
        not answer at all is fine too: the command was only a precaution.
        """
        self._write(cmd)
        deadline = time.monotonic() + self._timeout(0.5)
        while True:
            try:
                reply = self._next_reply(deadline)
            except ProtocolError:
                if accept_any:
                    continue
                raise
            except ScannerTimeout:
                if accept_any:
                    log.debug("no answer to %s; carrying on", name)
                    return None
                raise
            if reply.echo.split(";", 1)[0] != name:
                self.stats.stale_replies += 1
                continue
            if not accept_any:
                reply.raise_for_status()
            return reply

    # --- streaming -----------------------------------------------------------------------

    def start(self) -> None:
        """Start the MD stream over all valid steps; returns once the device acknowledged."""
        g = self._require_geometry()
        self._stream_id = (self._stream_id + 1) % 1000
        tag = f"lm{self._stream_id}"
        cmd = commands.md(g.amin, g.amax, self.cluster, self.skip, 0, tag=tag)
        self._md_echo = cmd.decode("ascii").strip().split(";", 1)[0]
        self._write(cmd)
        deadline = time.monotonic() + self._timeout(1.0)
        while True:
            reply = self._next_reply(deadline)
            if isinstance(reply, StreamAck) and self._is_ours(reply):
                reply.raise_for_status()
                break
            if reply.command == "MD" and self._is_ours(reply) and not reply.ok:
                reply.raise_for_status()
            self.stats.stale_replies += 1
        self._streaming = True
        self._last_good = time.monotonic()

    def restart(self) -> None:
        """QT, drain and start again: the recovery from a stall or an in-stream error."""
        self.stats.stream_restarts += 1
        self._streaming = False
        self._write(commands.QT)
        self._drain()
        self.start()

    def _is_ours(self, reply: Reply) -> bool:
        body = reply.echo.split(";", 1)[0]
        if body[:13] != self._md_echo[:13]:
            return False
        tag = reply.tag
        return tag is None or tag == f"lm{self._stream_id}"

    def read_scan(self) -> TimedScan:
        """The next checked scan from the stream.

        Corrupt replies are counted and skipped; an in-stream error status or a stall restarts
        the stream; no valid reply for ``disconnect_after`` seconds raises ScannerDisconnected.
        """
        if not self._streaming:
            self.start()
        g = self._require_geometry()
        period = g.scan_period * (self.skip + 1)
        disconnect_after = max(1.0, 4 * period)
        while True:
            deadline = time.monotonic() + self._timeout(max(0.3, 2.5 * period))
            try:
                reply = self._next_reply(deadline)
            except ChecksumError as e:
                self.stats.checksum_errors += 1
                self.stats.last_error = str(e)
                continue
            except FramingError as e:
                self.stats.framing_errors += 1
                self.stats.last_error = str(e)
                continue
            except ScannerTimeout as e:
                self.stats.timeouts += 1
                self.stats.last_error = str(e)
                if time.monotonic() - self._last_good > disconnect_after:
                    msg = f"no reply from {self.url} for {disconnect_after:.1f} s"
                    raise ScannerDisconnected(msg) from e
                log.warning("scanner stalled (%s); restarting the stream", e)
                try:
                    self.restart()
                except (ScannerTimeout, ProtocolError, StatusError) as e2:
                    self.stats.last_error = str(e2)
                continue
            arrival = self._last_arrival
            if (
                not isinstance(reply, ScanReply)
                or reply.command != "MD"
                or not self._is_ours(reply)
            ):
                if reply.command == "MD" and self._is_ours(reply) and not reply.ok:
                    self.stats.stream_errors += 1
                    self.stats.last_error = f"stream status {reply.status}: {reply.meaning}"
                    log.warning("scanner reported %s; restarting the stream", self.stats.last_error)
                    self.restart()
                else:
                    self.stats.stale_replies += 1
                continue
            if not reply.ok:
                self.stats.stream_errors += 1
                self.stats.last_error = f"stream status {reply.status}: {reply.meaning}"
                self.restart()
                continue
            self._last_good = time.monotonic()
            device_ms = self.clock.unwrap(reply.timestamp_ms)
            if arrival is None:
                arrival = time.time_ns()
            step0 = self.clock.observe(device_ms, arrival)
            self.stats.scans += 1
            return TimedScan(reply, arrival, device_ms, step0)

    # --- I/O -----------------------------------------------------------------------------

    def _timeout(self, default: float) -> float:
        return self._reply_timeout if self._reply_timeout is not None else default

    def _next_reply(self, deadline: float) -> Reply:
        port = self._require_port()
        while True:
            if self._parser.buffered:
                try:
                    reply = self._parser.next_reply()
                except ProtocolError:
                    self._last_arrival = self._arrivals.pop()
                    raise
                if reply is not None:
                    self._last_arrival = self._arrivals.pop()
                    return reply
            if time.monotonic() >= deadline:
                tail = self._parser.buffered
                msg = f"no complete reply from {self.url} in time ({tail} bytes pending)"
                raise ScannerTimeout(msg)
            data = self._read_some(port)
            if data:
                self._arrivals.feed(data, time.time_ns())
                self._parser.feed(data)

    def _read_some(self, port: serial.Serial) -> bytes:
        try:
            waiting = port.in_waiting
            data = port.read(max(1, waiting))
        except (serial.SerialException, OSError) as e:
            raise ScannerDisconnected(f"{self.url}: {e}") from e
        return bytes(data)

    def _write(self, data: bytes) -> None:
        port = self._require_port()
        try:
            port.write(data)
            port.flush()
        except (serial.SerialException, OSError) as e:
            raise ScannerDisconnected(f"{self.url}: {e}") from e

    def _require_port(self) -> serial.Serial:
        if self._port is None:
            raise ScannerDisconnected(f"{self.url} is not open")
        return self._port

    def _require_geometry(self) -> Geometry:
        if self.geometry is None:
            msg = "open() the driver first"
            raise ProtocolError(msg)
        return self.geometry
