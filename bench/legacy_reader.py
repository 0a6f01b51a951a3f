"""The scanner service with the reader it had before scanner_service/port.py: pyserial's
``read(max(1, in_waiting))`` with a blocking timeout, which on ``socket://`` reads one byte a
call (its socket handler's ``in_waiting`` is 1 whenever anything is readable). For
bench_tcp.py's "before" row only; the product never runs this.

    python -m bench.legacy_reader SCANNER-FLAGS...
"""

from __future__ import annotations

import sys

import serial

from scanner_service import port
from scanner_service.__main__ import main


class LegacyPort(port.Port):
    """The port as the driver read it before: the blocking timeout, in_waiting-sized reads."""

    def __init__(self, url: str, *, baudrate: int, poll_s: float, write_timeout: float) -> None:
        self._poll_s = poll_s
        self._serial = serial.serial_for_url(
            url, baudrate=baudrate, timeout=poll_s, write_timeout=write_timeout
        )
        self._fd = None


if __name__ == "__main__":
    from scanner_service import driver

    vars(driver)["Port"] = LegacyPort  # what UrgDriver.open() constructs
    sys.exit(main())
