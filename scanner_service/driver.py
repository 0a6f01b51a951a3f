"""The URG driver: owns the serial port, speaks SCIP through the sans-I/O codec.

The port is opened by URL (``serial.serial_for_url``), so the same code runs on a device node,
a udev or by-id symlink, an emulator's pty, or ``socket://host:port``. The constructor is cheap;
``open()`` resets the device from whatever state a previous process left it in, reads its
parameters and sets the modes asked for (:class:`Knobs`: HS, CR); ``start()`` begins the MD
stream over the steps the crop covers; ``read_scan()`` returns one checked scan.
"""

from __future__ import annotations

import contextlib
import logging
import time
from dataclasses import dataclass

import serial

from common.status import StreamCounters
from scanner_service.clock import DeviceClock
from scanner_service.errors import (
    ChecksumError,
    CommandRefused,
    DataError,
    FramingError,
    ProtocolError,
    ScannerAbsent,
    ScannerDisconnected,
    ScannerTimeout,
    SettingMismatch,
)
from scanner_service.geometry import Geometry, check_crop
from scanner_service.knobs import Knobs, grant, stream_command
from scanner_service.port import Port
from scanner_service.scip import (
    InfoReply,
    Reply,
    ReplyParser,
    ScanReply,
    StreamAck,
    TimeReply,
    commands,
)
from scanner_service.scip.replies import ScanParams
from scanner_service.scip.status_codes import Outcome

log = logging.getLogger(__name__)

# Timings. The URG spec gives no reply deadlines, so these are generous bounds of our own,
# well above what the emulator and the recorded sessions show (docs/scanner.md states them).
READ_POLL_S = 0.05  # how long one read waits for a first byte (scanner_service/port.py)
LATE_READS = 8  # reads past a reply's deadline while bytes still come, before a stall
WRITE_TIMEOUT_S = 1.0  # a port that takes longer to accept 20 bytes is gone
COMMAND_TIMEOUT_S = 0.5  # VV/PP/II/TM replies: ~100 bytes, several ms each
START_TIMEOUT_S = 1.0  # MD's ack can wait behind a scan already in flight (docs/scip.md §5)
DRAIN_MAX_S = 0.5  # longest a start-up drain listens to a leftover stream
# A quiet gap this long ends a drain: far longer than the gaps inside the ~2 ms burst that
# carries a reply, shorter than the 100 ms scan period (docs/scip.md §5.1, §6).
DRAIN_QUIET_S = 0.06
# Stalls: one reply may be this many scan periods late (a period of jitter, a lost scan)
# before the stream is restarted; never less than STALL_MIN_S, for fast emulated periods.
STALL_PERIODS = 2.5
STALL_MIN_S = 0.3
# The device counts as gone after this many periods (at least DISCONNECT_MIN_S) without a good
# scan: long enough for a stall restart (QT, drain, MD) to have had its chance.
DISCONNECT_PERIODS = 4
DISCONNECT_MIN_S = 1.0
CALIBRATION_SAMPLES = 8  # TM1 round trips at start-up: the quickest one sets the offset
STREAM_TAG = "lm"  # MD requests carry ";lm<N>", so replies to an older stream are told apart
STREAM_IDS = 1000  # N runs 0..999 and wraps; SCIP 2.0 tags take at most 16 characters


def _scans_in(parser: ReplyParser) -> int:
    """How many whole, good scan replies ``parser`` holds (taken out of it)."""
    n = 0
    while True:
        try:
            reply = parser.next_reply()
        except ProtocolError:
            continue  # spoilt on the way: no scan to lose
        if reply is None:
            return n
        n += isinstance(reply, ScanReply)


@dataclass(kw_only=True)
class DriverStats(StreamCounters):
    """Counters the service reports; every dropped reply is counted somewhere here."""

    scans: int = 0
    """Checked scans handed out by :meth:`UrgDriver.read_scan`."""
    last_error: str = ""

    def dropped(self, counter: str, error: Exception) -> None:
        """Count a reply dropped for ``error`` under ``counter``."""
        setattr(self, counter, getattr(self, counter) + 1)
        self.last_error = str(error)


# Which counter each kind of spoilt reply goes to (the first match, most specific first).
_DROPS: tuple[tuple[type[ProtocolError], str], ...] = (
    (ChecksumError, "checksum_errors"),
    (DataError, "data_errors"),
    (ProtocolError, "framing_errors"),
)


@dataclass(frozen=True, slots=True)
class TimedScan:
    """A checked scan with the host time its timestamp line arrived."""

    reply: ScanReply
    arrival_ns: int
    device_ms: int  # unwrapped
    stamp_ns: int  # estimated host UNIX ns of step 0


@dataclass
class VersionInfo:
    """What the device's VV reply says about it (the scanner's status reports it)."""

    product: str = ""
    firmware: str = ""
    protocol: str = ""
    serial: str = ""


# The URG-04LX's RS-232 rate out of the box (SCIP 2.0 SS changes it); over USB it is ignored.
DEFAULT_BAUDRATE = 115200


class UrgDriver:
    """One URG scanner on one port URL."""

    def __init__(
        self,
        url: str,
        *,
        cluster: int = 1,
        skip: int = 0,
        baudrate: int = DEFAULT_BAUDRATE,
        reply_timeout: float | None = None,
        calibration_samples: int = CALIBRATION_SAMPLES,
        knobs: Knobs | None = None,
    ) -> None:
        self.url = url
        self.knobs = knobs or Knobs()
        self._modes = self.knobs.mode_commands()  # builds them: a bad level fails here, at once
        check_crop(self.knobs.angle_min, self.knobs.angle_max)
        self.cluster = max(1, commands.check_range("cluster", cluster, commands.MAX_CLUSTER))
        self.skip = commands.check_range("skip", skip, commands.MAX_INTERVAL)
        self.baudrate = baudrate
        self._reply_timeout = reply_timeout
        self._calibration_samples = calibration_samples
        self._port: Port | None = None
        self._parser = ReplyParser()
        self.clock = DeviceClock()
        self.stats = DriverStats()
        self.geometry: Geometry | None = None
        self.info = VersionInfo()
        self.status: dict[str, str] = {}
        self._streaming = False
        self._stream_id = 0
        self._stream: ScanParams | None = None  # what the running MD asked for
        self.steps: tuple[int, int] | None = None  # the first and last step MD requests
        self.granted = {"intensity": False, "multi-echo": False}  # what each scan carries
        self.modes: dict[str, Outcome | None] = {}  # each mode asked for: the device's answer
        self._last_good = 0.0

    # --- lifecycle -----------------------------------------------------------------------

    @property
    def is_open(self) -> bool:
        return self._port is not None

    def open(self) -> None:
        """Open the port and bring the device to a known state, whatever it was doing."""
        try:
            self._port = Port(
                self.url, baudrate=self.baudrate, poll_s=READ_POLL_S, write_timeout=WRITE_TIMEOUT_S
            )
        except (serial.SerialException, OSError, ValueError) as e:
            self._port = None
            raise ScannerAbsent(f"cannot open {self.url}: {e}") from e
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
        if port is not None:
            port.close()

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
        self.info = VersionInfo(
            product=vv.get("PROD", ""),
            firmware=vv.get("FIRM", ""),
            protocol=vv.get("PROT", ""),
            serial=vv.get("SERI", ""),
        )
        self.geometry = Geometry.from_pp(self._info(commands.PP, "PP"))
        self.status = self._info(commands.II, "II")
        try:
            self.steps = self.geometry.steps_covering(self.knobs.angle_min, self.knobs.angle_max)
        except ValueError as e:
            raise SettingMismatch(str(e)) from None
        self._set_modes()
        for what, wanted in self.knobs.extras.items():  # not to a URG-04LX, nor if refused
            has = self.geometry.has_intensity and self.modes.get(what) is not Outcome.UNSUPPORTED
            model = self.geometry.model
            self.granted[what] = wanted and grant(self.modes, what, has, model=model)
        # Until TM1 says otherwise, assume the timestamp line arrives once the sweep from
        # step 0 to the last valid step is over.
        g = self.geometry
        self.clock.default_latency_s = (g.amax + 1) * g.step_time
        self._calibrate_clock()

    def _set_modes(self) -> None:
        """HS and CR as asked. Whatever the answer (set, already so, not supported, refused,
        none), the scanner carries on; each answer is logged once, when it changes."""
        for cmd, what in self._modes:
            reply = self._command(cmd, cmd.decode("ascii").strip(), accept_any=True)
            got = reply.outcome if reply is not None else None
            if what in self.modes and self.modes[what] == got:
                continue
            self.modes[what] = got
            if reply is None:
                log.warning("%s: no answer to %s; carrying on", what, cmd.decode().strip())
            elif got in (Outcome.SET, Outcome.ALREADY):
                log.info("%s: %s", what, "set" if got is Outcome.SET else reply.meaning)
            else:
                log.warning(
                    "%s: %s (status %s: %s); carrying on",
                    what,
                    "not supported by this device" if got is Outcome.UNSUPPORTED else "refused",
                    reply.status,
                    reply.meaning,
                )

    @property
    def command(self) -> str:
        """The stream command the granted extras make: MD, ME, ND or NE."""
        g = self.granted
        return stream_command(intensity=g["intensity"], multi_echo=g["multi-echo"])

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
        except (CommandRefused, ScannerTimeout, ProtocolError) as e:
            log.info("time calibration unavailable (%s); using arrival times only", e)
        finally:
            self._command(commands.TM2, "TM2", accept_any=True)

    def _drain(self) -> None:
        """Discard whatever the device is still sending (a leftover stream, half a reply);
        the whole scans among it are counted (``discarded``), as nothing goes uncounted."""
        port = self._require_port()
        deadline = time.monotonic() + DRAIN_MAX_S
        quiet_since = time.monotonic()
        drained = self._parser  # what it had buffered, then what comes
        while time.monotonic() < deadline:
            data = self._read_some(port)
            now = time.monotonic()
            if data:
                quiet_since = now
                drained.feed(data)
            elif now - quiet_since >= DRAIN_QUIET_S:
                break
            self.stats.discarded += _scans_in(drained)
        self.stats.discarded += _scans_in(drained)
        self._parser.clear()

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
        deadline = time.monotonic() + self._timeout(COMMAND_TIMEOUT_S)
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
            if reply.parsed.body != name:
                self.stats.stale_replies += 1
                continue
            if not accept_any:
                reply.raise_for_status()
            return reply

    # --- streaming -----------------------------------------------------------------------

    def start(self) -> None:
        """Start the MD (or ME) stream over the crop's steps; returns once acknowledged."""
        g = self._require_geometry()
        first, last = self.steps or (g.amin, g.amax)
        self._stream_id = (self._stream_id + 1) % STREAM_IDS
        self._stream = ScanParams(first, last, self.cluster, self.skip, 0)
        asked = self.granted
        extras = {"intensity": asked["intensity"], "multi_echo": asked["multi-echo"]}
        self._write(commands.md(first, last, self.cluster, self.skip, **extras, tag=self._tag))
        deadline = time.monotonic() + self._timeout(START_TIMEOUT_S)
        while True:
            reply = self._next_reply(deadline)
            if isinstance(reply, StreamAck) and self._is_ours(reply):
                reply.raise_for_status()
                break
            if self._is_ours(reply) and not reply.ok:
                if asked["multi-echo"] or asked["intensity"]:  # not on this device after all:
                    what = "multi-echo" if asked["multi-echo"] else "intensity"  # said once
                    why = f"{reply.command} refused ({reply.meaning})"
                    asked[what] = grant(self.modes, what, False, why=why)
                    self.start()
                    return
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

    @property
    def _tag(self) -> str:
        return f"{STREAM_TAG}{self._stream_id}"

    def _is_ours(self, reply: Reply) -> bool:
        """Whether ``reply`` belongs to the running MD: same request, and our tag if any.

        The count is not compared: the ack echoes the requested one, each scan the remaining.
        """
        scan, want = reply.parsed.scan, self._stream
        if reply.command != self.command or scan is None or want is None:
            return False
        asked = (want.start, want.end, want.cluster, want.interval)
        if (scan.start, scan.end, max(1, scan.cluster), scan.interval) != asked:
            return False
        return reply.tag is None or reply.tag == self._tag

    def read_scan(self) -> TimedScan:
        """The next checked scan from the stream.

        A spoilt reply (bad checksum, shape or character) is counted and skipped; an in-stream
        error status or a stall restarts the stream; no valid reply for a while raises
        ScannerDisconnected.
        """
        if not self._streaming:
            self.start()
        g = self._require_geometry()
        period = g.scan_period * (self.skip + 1)
        disconnect_after = max(DISCONNECT_MIN_S, DISCONNECT_PERIODS * period)
        while True:
            deadline = time.monotonic() + self._timeout(max(STALL_MIN_S, STALL_PERIODS * period))
            try:
                reply = self._next_reply(deadline)
            except ProtocolError as e:
                self.stats.dropped(next(c for t, c in _DROPS if isinstance(e, t)), e)
                continue
            except ScannerTimeout as e:
                self.stats.dropped("timeouts", e)
                if time.monotonic() - self._last_good > disconnect_after:
                    msg = f"no reply from {self.url} for {disconnect_after:.1f} s"
                    raise ScannerDisconnected(msg) from e
                log.warning("scanner stalled (%s); restarting the stream", e)
                try:
                    self.restart()
                except (ScannerTimeout, ProtocolError, CommandRefused) as e2:
                    self.stats.last_error = str(e2)
                continue
            if not self._is_ours(reply):
                self.stats.stale_replies += 1
                continue
            if not reply.ok or not isinstance(reply, ScanReply):
                if not reply.ok:
                    self.stats.stream_errors += 1
                    self.stats.last_error = f"stream status {reply.status}: {reply.meaning}"
                    log.warning("scanner reported %s; restarting the stream", self.stats.last_error)
                    self.restart()
                else:
                    self.stats.stale_replies += 1  # e.g. a repeated ack
                continue
            self._last_good = time.monotonic()
            device_ms = self.clock.unwrap(reply.timestamp_ms)
            arrival = reply.arrival_ns if reply.arrival_ns is not None else time.time_ns()
            step0 = self.clock.observe(device_ms, arrival)
            self.stats.scans += 1
            return TimedScan(reply, arrival, device_ms, step0)

    # --- I/O -----------------------------------------------------------------------------

    def _timeout(self, default: float) -> float:
        return self._reply_timeout if self._reply_timeout is not None else default

    def _next_reply(self, deadline: float) -> Reply:
        port = self._require_port()
        late_reads = 0
        while (reply := self._parser.next_reply()) is None:
            # Past the deadline, a stall is silence: a reader woken late (a loaded machine)
            # reads what waits for it, and the rest of a reply still coming, before it calls
            # one (at most LATE_READS reads, so a stream of garbage still times out).
            if time.monotonic() >= deadline:
                if late_reads >= LATE_READS:
                    tail = self._parser.buffered
                    msg = f"no complete reply from {self.url} in time ({tail} bytes pending)"
                    raise ScannerTimeout(msg)
                late_reads += 1
            data = self._read_some(port)
            if data:
                self._parser.feed(data, time.time_ns())
            elif late_reads:
                late_reads = LATE_READS  # silent past the deadline: a stall
        return reply

    def _read_some(self, port: Port) -> bytes:
        try:
            return port.read()
        except (serial.SerialException, OSError) as e:
            raise ScannerDisconnected(f"{self.url}: {e}") from e

    def _write(self, data: bytes) -> None:
        port = self._require_port()
        try:
            port.write(data)
        except (serial.SerialException, OSError) as e:
            raise ScannerDisconnected(f"{self.url}: {e}") from e

    def _require_port(self) -> Port:
        if self._port is None:
            raise ScannerDisconnected(f"{self.url} is not open")
        return self._port

    def _require_geometry(self) -> Geometry:
        if self.geometry is None:
            msg = "open() the driver first"
            raise ProtocolError(msg)
        return self.geometry
