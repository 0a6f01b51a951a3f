"""The emulated Hokuyo (a URG-04LX-UG01 unless the config names another model), sans-I/O:
host bytes in, device bytes out, time passed in.

Nothing here reads a clock or a file descriptor, so the same object runs under the pty
server, in unit tests with a hand-driven clock, and in the fuzzer. All reply bytes come from
the codec's writer (:mod:`scanner_service.scip.writer`); the device only decides *what* to say
and *when* (docs/scip.md §9 is the behaviour checklist).

Timing model: the motor spins from power-on, so scan ``k`` covers
``[t0 + k·period, t0 + (k+1)·period)`` and its timestamp is the 24-bit ms counter at its
start (step 0). A scan is sent when it completes. GD/GS wait for the scan in progress; MD/MS
stream from the first scan that starts after the command (the laser has to come on first).
"""

from __future__ import annotations

import math
import re
from collections import deque
from collections.abc import Callable

import numpy as np

from scanner_service.emulator.config import (
    BIT_RATES,
    COUNTER_MASK,
    DEFAULT_BIT_RATE,
    MOTOR_SLOWDOWN,
    DeviceConfig,
    firmware_version,
)
from scanner_service.emulator.echoes import Sampler, for_request
from scanner_service.emulator.faults import Faults, Stats
from scanner_service.emulator.models import model_named, world_for
from scanner_service.emulator.requests import (
    HANDLERS,
    LineSplitter,
    PendingScan,
    Request,
    Stream,
    all_digits,
    parse_request,
)
from scanner_service.scip.writer import (
    encode_info_reply,
    encode_scan_reply,
    encode_status_reply,
    encode_time_reply,
)

# Intensity and multi-echo requests: sent to a model that lacks them, they can wedge it
# (``wedge_on_unsupported``; docs/scip.md §5.2).
UNSUPPORTED = frozenset({"GE", "ME", "HD", "HE", "ND", "NE"})
_TAG = re.compile(r"[A-Za-z0-9 ._+@]*")
_EPS = 1e-9


class ScipDevice:
    """A Hokuyo speaking SCIP 2.0 (``config.model``). See the module docstring for the timing
    model.

    ``now`` is the power-on time on whatever clock the caller passes to :meth:`receive` and
    :meth:`poll` (the pty server uses ``time.monotonic()``; tests start at 0).
    """

    def __init__(
        self,
        config: DeviceConfig | None = None,
        *,
        now: float = 0.0,
        faults: Faults | None = None,
        stats: Stats | None = None,
    ) -> None:
        self.config = cfg = config or DeviceConfig()
        self.faults = faults if faults is not None else Faults()
        self.stats = stats if stats is not None else Stats()
        self.model = model = model_named(cfg.model)
        self._firmware = cfg.firmware if cfg.firmware is not None else model.firmware
        self._base_period = cfg.period if cfg.period is not None else model.period
        self._last_step = model.sweep.steps - 1
        noise_seed, behaviour_seed = np.random.SeedSequence(cfg.seed).spawn(2)
        noise = np.random.default_rng(noise_seed) if cfg.noise else None
        self._sampler = Sampler(world_for(model, cfg.world), noise)
        self._rng = np.random.default_rng(behaviour_seed)
        self._t0 = now
        self._period = self._base_period
        self._clock_epoch = now
        self._clock_base = cfg.clock_start
        self._splitter = LineSplitter()
        self._lines: deque[bytes] = deque()
        self._out = bytearray()
        self._held = bytearray()
        self._frozen_until: float | None = None
        self._merge_next = False  # the previous reply lost its final LF
        self._laser = False
        self._tm = cfg.initial_state == "time_adjust"
        self._scip1 = cfg.initial_state == "scip1" or (
            cfg.initial_state == "idle" and model.scip1_at_boot
        )
        self._wedged = False
        self._stream: Stream | None = None
        self._pending: PendingScan | None = None
        self._bit_rate = DEFAULT_BIT_RATE
        self._motor = 0
        self._hs = 0
        if cfg.initial_state == "streaming":
            body, sep, tag = cfg.stale_command.partition(";")
            req = parse_request(body[:2], body[2:], 13, self._last_step)
            assert isinstance(req, Request)  # checked by DeviceConfig
            self._stream = Stream(req, body[2:13], sep + tag, req.scans, 0)
            self._laser = True
        self._handlers: dict[str, Callable[[str, str, float], None]] = {
            command: getattr(self, method) for command, method in HANDLERS.items()
        }

    # --- the sans-I/O surface ---

    def receive(self, data: bytes, now: float) -> bytes:
        self._advance(now)
        self._lines.extend(self._splitter.feed(data))
        self._drain(now)
        return self._take()

    def poll(self, now: float) -> bytes:
        self._advance(now)
        return self._take()

    def next_deadline(self) -> float | None:
        if self._frozen_until is not None:
            return self._frozen_until
        k = self._next_due()
        return None if k is None else self._scan_start(k + 1)

    # --- state, for tests and logs ---

    @property
    def laser_on(self) -> bool:
        return self._laser

    @property
    def streaming(self) -> bool:
        return self._stream is not None

    @property
    def time_adjust(self) -> bool:
        return self._tm

    @property
    def wedged(self) -> bool:
        return self._wedged

    @property
    def modes(self) -> tuple[int, bool, float]:
        """The CR level, whether HS is on, and the scan period (s) it makes."""
        return self._motor, bool(self._hs), self._period

    def counter(self, now: float) -> int:
        """The 24-bit ms counter at ``now``."""
        ms = self._clock_base + math.floor((now - self._clock_epoch) * 1000 + 1e-6)
        return ms & COUNTER_MASK

    def counter_time(self, ms: int) -> float:
        """When the counter (unwrapped since power-on or RS) began to read ``ms``, on the clock
        ``now`` is on: the truth a host's stamp of that count is judged by."""
        return self._clock_epoch + (ms - self._clock_base) / 1000

    # --- time ---

    def _scan_start(self, k: int) -> float:
        return self._t0 + k * self._period

    def _scan_at(self, t: float) -> int:
        """Index of the scan in progress at ``t``."""
        return math.floor((t - self._t0) / self._period + _EPS)

    def _next_due(self) -> int | None:
        ks = [x.next_scan for x in (self._stream,) if x is not None]
        ks += [x.scan for x in (self._pending,) if x is not None]
        return min(ks) if ks else None

    def _advance(self, now: float) -> None:
        """Run every event due by ``now`` in time order: scans completing, a stall ending."""
        while True:
            if self._frozen_until is not None:
                if now + _EPS < self._frozen_until:
                    return
                t = self._frozen_until
                self._frozen_until = None
                self._out += self._held
                self._held.clear()
                k = self._scan_at(t)  # scans due while frozen were never sent
                if self._stream is not None:
                    self._stream.next_scan = max(self._stream.next_scan, k)
                if self._pending is not None and self._pending.scan < k:
                    p = self._pending
                    self._pending = PendingScan(p.req, p.echo, k)
                self._drain(t)
                continue
            k_due = self._next_due()
            if k_due is None:
                return
            t = self._scan_start(k_due + 1)
            if t > now + _EPS:
                return
            if self._stream is not None and self._stream.next_scan == k_due:
                self._stream_scan(k_due, t)
            if self._pending is not None and self._pending.scan == k_due:
                p, self._pending = self._pending, None
                self._scan_reply(p.echo, "00", p.req, k_due, t)
            self._drain(t)

    # --- input ---

    def _drain(self, t: float) -> None:
        """Handle queued command lines, in order, until one has to wait (GD) or a stall."""
        while self._lines and self._frozen_until is None and self._pending is None:
            line = self._lines.popleft()
            if self._wedged:
                continue
            with self.stats.update() as c:
                c.commands += 1
            self._command(line, t)

    def _command(self, line: bytes, t: float) -> None:
        text = line.decode("latin-1")
        echo = "".join(ch if " " <= ch <= "~" else "?" for ch in text)
        if self._scip1:
            self._scip1_command(echo, t)
            return
        body, sep, tag = echo.partition(";")
        if sep and len(tag) > 16:
            self._status(echo, "0G", t)
            return
        if sep and (not _TAG.fullmatch(tag) or text.partition(";")[2] != tag):
            self._status(echo, "0H", t)
            return
        name, params = body[:2], body[2:]
        if body == "SCIP2.0" or (self._tm and name != "TM"):
            self._status(echo, "0E", t)  # already in SCIP 2.0 / refused in time-adjust mode
            return
        handler = None if name in self.model.lacks else self._handlers.get(name)
        if handler is None:
            self._status(echo, self.model.lacks.get(name, "0E"), t)
            if name in UNSUPPORTED and self.faults.wedge_on_unsupported:
                self._wedged = True  # silent from now on, until power-cycled
                self._stream = None
            return
        handler(params, echo, t)

    def _scip1_command(self, echo: str, t: float) -> None:
        # SCIP 1.1 replies carry a 1-character status and no checksum, so the 2.0 writer cannot
        # build them. The exact bytes are unverified (docs/scip.md §1).
        if echo == "SCIP2.0":
            self._emit(b"SCIP2.0\n0\n\n", t)
            self._scip1 = False
        else:
            self._emit(echo.encode("ascii") + b"\nE\n\n", t)

    # --- output ---

    def _take(self) -> bytes:
        out = bytes(self._out)
        self._out.clear()
        return out

    def _emit(self, data: bytes, t: float) -> None:
        self._merge_next = False
        with self.stats.update() as c:
            c.replies += 1
        if self._frozen_until is not None:
            self._held += data
            return
        stall: float | None = self.faults.take("stall")
        if stall is None:
            self._out += data
            return
        cut = max(1, len(data) // 2)
        while cut < len(data) - 1 and data[cut - 1] == 0x0A:
            cut += 1  # stop inside a line, not between two
        self._out += data[:cut]
        self._held += data[cut:]
        self._frozen_until = t + stall
        with self.stats.update() as c:
            c.stalls += 1

    def _status(self, echo: str, status: str, t: float) -> None:
        self._emit(encode_status_reply(echo, status), t)

    def _scan_reply(self, echo: str, status: str, req: Request, k: int, t: float) -> None:
        """Send scan ``k``, or an injected hardware error in its place (which ends a stream)."""
        error = self.faults.take("hardware_error") or ("50" if self.faults.laser_fault else None)
        if error is not None:
            with self.stats.update() as c:
                c.errors_injected += 1
            self._status(echo, error, t)
            if req.head[0] in "MN":  # a stream: it ends
                self._stream = None
            self._laser = False
            return
        raw, strength = self._sampler.scan(
            k, self._scan_start(k), self._period, with_intensity=req.intensity or req.multi_echo
        )
        cut = slice(req.start, req.end + 1)
        values, strength = for_request(raw, strength, cut, req.cluster, echoes=req.multi_echo)
        strength = strength if req.intensity else None
        if req.width == 2:
            values = np.where(values > 0xFFF, 0, values)  # unverified: too far for 2 chars
        stamp = self.counter(self._scan_start(k))
        data = encode_scan_reply(echo, status, stamp, values, req.width, intensities=strength)
        data, drop = self.faults.damage_scan(data, req.width, stamp, self.stats, self._merge_next)
        self._emit(data, t)
        self._merge_next = drop

    def _stream_scan(self, k: int, t: float) -> None:
        st = self._stream
        assert st is not None
        limited = st.req.scans != 0
        if limited:
            st.remaining -= 1
        st.next_scan = k + st.req.interval + 1
        self._scan_reply(st.echo(), "99", st.req, k, t)
        if limited and st.remaining == 0 and self._stream is st:
            self._stream = None  # done: the laser goes off with it
            self._laser = False

    # --- commands ---

    def _vv(self, params: str, echo: str, t: float) -> None:
        if not self._arity(params, 0, echo, t):
            fields = self.model.version(self._firmware, self.config.serial)
            self._emit(encode_info_reply(echo, "00", fields), t)

    def _pp(self, params: str, echo: str, t: float) -> None:
        if self._arity(params, 0, echo, t):
            return
        parameters = self.model.parameters()
        bad = self.faults.bad_pp_fields(parameters)
        if bad is not None:
            with self.stats.update() as c:
                c.bad_pp_replies += 1
        self._emit(encode_info_reply(echo, "00", parameters if bad is None else bad), t)

    def _ii(self, params: str, echo: str, t: float) -> None:
        if self._arity(params, 0, echo, t):
            return
        default, rpm = "<-Default setting by user", self.model.rpm
        fields = {
            "MODL": self.model.modl,
            "LASR": "ON" if self._laser else "OFF",
            "SCSP": f"Level {self._motor}" if self._motor else f"Initial({rpm}[rpm]){default}",
            "MESM": "CLASSIC" if self._laser else "IDLE",
            "SBPS": f"{self._bit_rate}[bps]" + (default if self._bit_rate == 19200 else ""),
            "TIME": f"{self.counter(t):06X}",
            "STAT": "Laser malfunction." if self.faults.laser_fault else "Sensor works well.",
        }
        self._emit(encode_info_reply(echo, "00", fields), t)

    def _bm(self, params: str, echo: str, t: float) -> None:
        if self._arity(params, 0, echo, t):
            return
        if self.faults.laser_fault:
            status = "01"
        elif self._laser:
            status = "02"
        else:
            self._laser, status = True, "00"
        self._status(echo, status, t)

    def _qt(self, params: str, echo: str, t: float) -> None:
        if self._arity(params, 0, echo, t):
            return
        st = self._stream
        if st is not None and (
            self.faults.take("inflight") or self._rng.random() < self.config.qt_inflight
        ):
            with self.stats.update() as c:
                c.inflight_scans += 1
            self._stream_scan(min(st.next_scan, self._scan_at(t)), t)
        self._stream = None
        self._laser = False
        self._status(echo, "00", t)

    def _rs(self, params: str, echo: str, t: float) -> None:
        if self._arity(params, 0, echo, t):
            return
        self._stream = None
        self._laser = False
        self._clock_epoch, self._clock_base = t, 0
        self._bit_rate, self._hs = DEFAULT_BIT_RATE, 0
        self._set_motor(0, t)
        self._status(echo, "00", t)

    def _tm_cmd(self, params: str, echo: str, t: float) -> None:
        if self._arity(params, 1, echo, t):
            return
        if params == "0":
            if self._tm:
                status = "02"
            else:
                self._tm, self._laser, self._stream, status = True, False, None, "00"
        elif params == "1":
            if self._tm:
                self._emit(encode_time_reply(echo, "00", self.counter(t)), t)
                return
            status = "04"
        elif params == "2":
            if self._tm:
                self._tm, status = False, "00"
            else:
                status = "03"
        else:
            status = "01"
        self._status(echo, status, t)

    def _ss(self, params: str, echo: str, t: float) -> None:
        if self._arity(params, 6, echo, t):
            return
        if not all_digits(params):
            status = "01"
        elif int(params) not in BIT_RATES:
            status = "02"
        elif int(params) == self._bit_rate:
            status = "03"
        else:
            self._bit_rate, status = int(params), "00"  # accepted; no effect on USB
        self._status(echo, status, t)

    def _cr(self, params: str, echo: str, t: float) -> None:
        if self._arity(params, 2, echo, t):
            return
        level = int(params) if all_digits(params) else -1
        if level < 0:
            status = "01"
        elif level == 99:
            level = 0
            status = "03" if self._motor == 0 else "00"
        elif level > 10:
            status = "02"
        else:
            status = "03" if level == self._motor else "00"
        if status == "00":
            self._set_motor(level, t)
        self._status(echo, status, t)

    def _set_motor(self, level: int, t: float) -> None:
        """Motor speed ``level`` from the next scan on: that scan starts when it was due."""
        k = self._scan_at(t) + 1
        boundary = self._scan_start(k)
        self._motor = level
        self._period = self._base_period / (1 - MOTOR_SLOWDOWN * level)
        self._t0 = boundary - k * self._period

    def _hs_cmd(self, params: str, echo: str, t: float) -> None:
        if self._arity(params, 1, echo, t):
            return
        since = self.model.hs_since
        if since is not None and firmware_version(self._firmware) < since:
            status = "03"  # incompatible: as the UTM-30LX, which lacks CR, answers CR
        elif params not in ("0", "1"):
            status = "01"
        elif int(params) == self._hs:
            status = "02"
        else:
            self._hs, status = int(params), "00"
        self._status(echo, status, t)

    def _gd(self, params: str, echo: str, t: float) -> None:
        req = parse_request(echo[:2], params, 10, self._last_step)
        if isinstance(req, str):
            self._status(echo, req, t)
        elif not self._laser:
            self._status(echo, "10", t)
        else:
            self._pending = PendingScan(req, echo, self._scan_at(t))

    def _md(self, params: str, echo: str, t: float) -> None:
        req = parse_request(echo[:2], params, 13, self._last_step)
        if isinstance(req, str):
            self._status(echo, req, t)
            return
        tag = echo[2 + 13 :]  # ";tag" or ""
        self._status(echo, "00", t)  # the ack carries the ORIGINAL count
        with self.stats.update() as c:
            c.stream_steps = (req.start, req.end)  # what a test checks a crop against
        self._laser = True
        self._stream = Stream(req, params[:11], tag, req.scans, self._scan_at(t) + 1)

    def _arity(self, params: str, n: int, echo: str, t: float) -> bool:
        """Reply 0C (too few) or 0F (too many parameter characters); True if it did."""
        if len(params) == n:
            return False
        self._status(echo, "0C" if len(params) < n else "0F", t)
        return True
