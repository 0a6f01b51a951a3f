"""The scanner service: the driver's scans, timestamped, on Zenoh. It never exits on a device
fault: it counts the fault, logs it (rate-limited) and reconnects with backoff."""

from __future__ import annotations

import collections
import logging
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import zenoh

from common.cli import PREFIX
from common.health import Heartbeat
from common.keys import Keys, scanner_name
from common.ledger import SeqLedger
from common.messages import DeviceInfo, Scan, encode_scan
from common.pubsub import RateMeter, undeclare_all
from common.ratelimit import RateLimitedLog
from common.ros2.keys import Ros2Keys
from common.ros2.options import RmwZenoh
from common.settings import STATUS_EVERY, choice, in_range, int_in, setting
from common.status import ScannerState, ScannerStatus
from scanner_service.driver import DEFAULT_BAUDRATE, TimedScan, UrgDriver
from scanner_service.errors import DeviceFault, ScannerAbsent, ScipError, SettingMismatch
from scanner_service.knobs import ECHO_CHOICES, Knobs
from scanner_service.scan import build_scan, parse_codes
from scanner_service.scip import commands

if TYPE_CHECKING:
    from common.ros2.output import Ros2Output

log = logging.getLogger("scanner_service")

BACKOFF_START = 0.2
BACKOFF_MAX = 2.0
NODE_POLL_S = 0.05  # how often an absent device node is looked for during the back-off
_RETRY = f" (retrying every {BACKOFF_START:.1f}-{BACKOFF_MAX:.1f} s)"


def _name(text: str) -> str:
    return scanner_name(text) if text else ""


# A crop angle: no URG sees beyond half a turn either way (the device's own range is checked
# once PP has said what it is).
_crop_angle = in_range(-math.pi, math.pi, "rad")


@dataclass(frozen=True, slots=True)
class ScannerSettings:
    """The scanner service's settings; each field with an option is its one declaration (the
    command line, ``LOCALMAP_*`` and the ``[scanner]`` table come from it)."""

    port: str = setting(
        "",
        "scanner port: device, by-id link, pty or socket://host:port",
        flags=("-p", "--port"),
        metavar="URL",
    )
    prefix: str = PREFIX.field()
    # One of several scanners: PREFIX/scan/NAME, member scanner.NAME.
    name: str = setting(
        "",
        "one of several scanners: publish on PREFIX/scan/NAME, report as scanner.NAME",
        parse=_name,
    )
    # Empty: "laser", or NAME_laser with a name (see :meth:`with_defaults`).
    frame_id: str = setting("", "frame id of the scans: laser, or NAME_laser with --name")
    no_echo_codes: frozenset[int] = setting(
        "all",
        "URG error codes published as +inf (no echo); others become NaN",
        parse=parse_codes,
        metavar="CODES",
    )
    cluster: int = setting(1, "merge this many adjacent steps into one value", parse=int_in(1, 99))
    skip: int = setting(0, "skip this many scans between transmitted scans", parse=int_in(0, 9))
    # The URG-04LX's RS-232 rates (SCIP 2.0 SS command); over USB the value is ignored.
    baudrate: int = setting(
        DEFAULT_BAUDRATE,
        "serial bit rate (ignored over USB)",
        parse=int_in(1200, 1_000_000, "bit/s"),
    )
    # The device's own knobs (driver.Knobs): the crop picks the steps requested; None leaves
    # a mode as the device has it.
    angle_min: float | None = setting(
        None,
        "scan from this angle only (rad, scanner frame; default: the device's first step)",
        parse=_crop_angle,
        metavar="RAD",
    )
    angle_max: float | None = setting(
        None,
        "scan up to this angle only (rad, scanner frame; default: the device's last step)",
        parse=_crop_angle,
        metavar="RAD",
    )
    high_sensitivity: bool | None = setting(
        None,
        "HS1: high sensitivity (URG-04LX firmware 3.2 and later)",
        flag=True,
        off_flags=("--no-high-sensitivity",),
        off_help="HS0: normal sensitivity",
        shown="as the device is",
    )
    motor_speed: int | None = setting(
        None,
        "CR motor speed level: 0 the default speed, 1..10 slower (two scanners side by side: "
        "give each its own)",
        parse=int_in(0, commands.MAX_MOTOR_LEVEL),
        metavar="LEVEL",
        shown="not sent",
    )
    intensity: bool = setting(
        False,
        "stream distances and intensities (ME) on a model that has them (not the URG-04LX: "
        "there one line says so and distances stream alone)",
        flag=True,
    )
    multi_echo: bool = setting(
        False,
        "stream every echo of each step (ND; NE with --intensity) on a model that has them "
        "(the UTM-30LX-EW, the UST family), each into Scan v1's echo_ranges",
        flag=True,
    )
    echo: str = setting(
        "first",
        "which echo of a multi-echo step goes into the ranges (and the map): first, last or "
        "strongest (last and strongest stream every echo, strongest their intensities too)",
        parse=choice(*ECHO_CHOICES),
        metavar="ECHO",
    )
    status_every: float = STATUS_EVERY.field()
    # From the ROS 2 options (common.ros2.options), which say more than one field each.
    ros2: bool = True  # also publish sensor_msgs/msg/LaserScan (CDR) on the bridge key
    ros2_namespace: str = ""
    rmw_zenoh: RmwZenoh | None = None  # also (or only) on rmw_zenoh's key, as a ROS 2 node

    @property
    def knobs(self) -> Knobs:
        return Knobs(
            self.angle_min,
            self.angle_max,
            self.high_sensitivity,
            self.motor_speed,
            intensity=self.intensity,
            multi_echo=self.multi_echo,
            echo=self.echo,
        )

    @property
    def scan_frame_id(self) -> str:
        """The scans' frame id: as given, else ``laser`` (``NAME_laser`` for a named one)."""
        return self.frame_id or (f"{self.name}_laser" if self.name else "laser")


class ScannerService:
    def __init__(
        self,
        settings: ScannerSettings,
        session: zenoh.Session,
        driver_factory: Callable[..., UrgDriver] = UrgDriver,
    ) -> None:
        self.settings = settings
        self.keys = Keys(settings.prefix)
        self._session = session
        self._driver = driver_factory(
            settings.port,
            cluster=settings.cluster,
            skip=settings.skip,
            baudrate=settings.baudrate,
            knobs=settings.knobs,
        )
        self._rl = RateLimitedLog(log)
        self._lock = threading.Lock()
        self.state = "starting"
        self.published = 0
        self._ledger = SeqLedger()  # what went out on the scan key, and what could not
        self.reconnects = 0  # times the stream came back after the device was lost
        self.disconnects = 0
        self.device_faults = 0  # sessions abandoned because the device's answers were impossible
        self._connected_once = False
        self.last_error = ""
        self._seq = -1
        self._last_device_ms: int | None = None
        self._deltas: collections.deque[int] = collections.deque(maxlen=32)
        self._rate = RateMeter()
        self._device = DeviceInfo()
        self._pub: Any = None
        self._ros2: Ros2Output | None = None
        self.scan_key = self.keys.scan_of(settings.name)
        ros2 = Ros2Keys(settings.ros2_namespace)
        topic = ros2.scan_of(settings.name)
        self.ros2_key = topic if settings.ros2 else None

    # --- status --------------------------------------------------------------------------

    def snapshot(self) -> ScannerStatus:
        with self._lock:
            d = self._driver.stats
            return ScannerStatus(
                state=ScannerState(self.state),
                name=self.settings.name,
                port=self.settings.port,
                rate_hz=round(self._rate.rate(), 2),
                scans=self.published,
                **d.counters(),
                dropped=d.checksum_errors + d.framing_errors + d.data_errors,
                device_faults=self.device_faults,
                reconnects=self.reconnects,
                disconnects=self.disconnects,
                ros2_sent=self._ros2.sent if self._ros2 else 0,
                ros2_skipped=self._ros2.skipped if self._ros2 else 0,
                last_error=self.last_error or d.last_error,
                device=self._device,
                latency_s=round(self._driver.clock.latency_s, 4),
                streams=self._ledger.snapshot(),
            )

    # --- main loop -----------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        self._pub = self._session.declare_publisher(
            self.scan_key, encoding=zenoh.Encoding(Scan.ENCODING), express=True
        )
        if self.ros2_key is not None or self.settings.rmw_zenoh is not None:
            # ROS 2's modules only when its output is on (see common.ros2.output)
            from common.ros2.output import laser_scan_output  # noqa: PLC0415

            self._ros2 = laser_scan_output(
                self._session, self.settings.name, self.ros2_key, self.settings.rmw_zenoh, self._rl
            )
        heartbeat = Heartbeat(
            self._session,
            self.keys,
            self.snapshot,
            logger=log,
            log_every=self.settings.status_every,
        )
        heartbeat.open()
        ros = self._ros2.describe() if self._ros2 else ""
        log.info("scanner ready: publishing %s%s from %s", self.scan_key, ros, self.settings.port)
        try:
            self._loop(stop)
        finally:
            self._driver.close()
            heartbeat.close()
            undeclare_all(self._pub, self._ros2)

    def _loop(self, stop: threading.Event) -> None:
        backoff = BACKOFF_START
        while not stop.is_set():
            try:
                self._set_state("starting")
                self._driver.open()
                self._on_connected()
                backoff = BACKOFF_START
                while not stop.is_set():
                    self._publish(self._driver.read_scan())
            except SettingMismatch:
                raise  # bad settings for this device: trying again cannot help
            except DeviceFault as e:
                # The device answers, but describes no scanner that could exist (e.g. PP with
                # AMAX beyond the 4-digit step field): one line, then retry like a lost device.
                self._lost(e, "reconnecting")
                with self._lock:
                    self.device_faults += 1
                self._rl.log("fault", logging.WARNING, "scanner device fault: %s%s", e, _RETRY)
            except (ScipError, OSError) as e:
                self._lost(e, "waiting" if isinstance(e, ScannerAbsent) else "reconnecting")
                self._rl.log("device", logging.WARNING, "waiting for the scanner: %s%s", e, _RETRY)
            self._wait(stop, backoff)
            backoff = min(BACKOFF_MAX, backoff * 2)

    def _lost(self, e: BaseException, state: str) -> None:
        """Close the port after ``e`` and note why; a stream that was up counts as lost."""
        self._driver.close()
        with self._lock:
            self.last_error = str(e)
            if self.state == "streaming":
                self.disconnects += 1
            self.state = state

    def _wait(self, stop: threading.Event, backoff: float) -> None:
        """Wait out the backoff, but try at once when an absent device node reappears."""
        port = self.settings.port
        if "://" in port:
            stop.wait(backoff)
            return
        was_there = os.path.exists(port)
        deadline = time.monotonic() + backoff
        while not stop.is_set() and (left := deadline - time.monotonic()) > 0:
            if stop.wait(min(NODE_POLL_S, left)):
                return
            if not was_there and os.path.exists(port):
                return

    def _on_connected(self) -> None:
        d = self._driver
        model = d.geometry.model if d.geometry else ""
        with self._lock:
            self._device = DeviceInfo(
                model=model or d.info.product,
                serial=d.info.serial,
                firmware=d.info.firmware,
                protocol=d.info.protocol,
            )
            self._last_device_ms = None
            self._deltas.clear()
        d.start()
        with self._lock:
            if self._connected_once:
                self.reconnects += 1
            self._connected_once = True
        self._set_state("streaming")
        self._rl.reset("device")
        self._rl.reset("fault")
        log.info(
            "streaming from %s: %s, serial %s, firmware %s",
            self.settings.port,
            self._device.model,
            self._device.serial,
            self._device.firmware,
        )

    def _set_state(self, state: str) -> None:
        with self._lock:
            self.state = state

    def _publish(self, ts: TimedScan) -> None:
        g = self._driver.geometry
        assert g is not None
        # seq counts scan periods, so a gap tells a subscriber how many scans were lost. The
        # period is the shortest recent spacing of device stamps (lost scans only lengthen
        # it), starting from what PP says.
        step = 1
        if self._last_device_ms is not None:
            delta = ts.device_ms - self._last_device_ms
            if delta > 0:
                self._deltas.append(delta)
            nominal = g.scan_period * 1000.0 * (self.settings.skip + 1)
            # A slowed motor (CR 1..10) turns slower than PP's SCAN says, by an amount the spec
            # does not give: then the shortest spacing seen is the period, uncapped.
            cap = math.inf if self.settings.motor_speed else nominal
            period_ms = min(min(self._deltas, default=nominal), cap)
            step = max(1, round(delta / period_ms)) if period_ms > 0 else 1
        self._last_device_ms = ts.device_ms
        self._seq += step
        scan = build_scan(
            ts.reply,
            geometry=g,
            seq=self._seq,
            stamp_ns=ts.stamp_ns,
            device_ms=ts.device_ms,
            frame_id=self.settings.scan_frame_id,
            skip=self.settings.skip,
            device=self._device,
            no_echo_codes=self.settings.no_echo_codes,
            echo=self.settings.echo,
        )
        stream = self.keys.stream_of(self.scan_key)
        try:
            self._pub.put(encode_scan(scan))
        except zenoh.ZError as e:  # a closing session, a refused put: counted, never fatal
            with self._lock:
                self._ledger.lost(stream, "put_failed")
            self._rl.log("put", logging.WARNING, "could not publish scan %d: %s", scan.seq, e)
            return
        if self._ros2 is not None:
            self._ros2.put(scan, scan.seq)
        with self._lock:
            self.published += 1
            self._ledger.published(stream, scan.seq)
            self._rate.tick()
