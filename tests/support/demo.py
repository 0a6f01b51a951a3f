"""``localmap demo`` as a user starts it, with the pids, the page and the emulated link it
prints."""

from __future__ import annotations

import json
import re
import time
import urllib.request
from pathlib import Path
from typing import Any

from tests.support.services import Service


class Demo:
    def __init__(self, spawn: type[Service], *args: str) -> None:
        self.proc = spawn(["-m", "localmap", "demo", "--http-port", "0", "--no-browser", *args])
        found = self.proc.wait_for(r"demo: processes (.*)").group(1)
        self.pids = {k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", found)}
        self.url = self.proc.wait_for(r"live map is at (http://\S+)", timeout=60).group(1)
        # "emulated URG-04LX-UG01 on LINK," or, with --scanners 2, "URG-04LX-UG01s (front, rear)
        # on A and B,"; with an Ethernet --model, "emulated UST-10LX on socket://HOST:PORT,"
        ready = r"emulated ([\w-]+?)s? (?:\([\w, ]+\) )?on (\S+)(?:,| and)"
        said = self.proc.wait_for(ready)
        self.model, self.port_url = said.group(1), said.group(2)
        self.link = Path(self.port_url)  # the pty's link (a USB model)

    def info(self) -> dict[str, Any]:
        with urllib.request.urlopen(self.url + "info.json", timeout=5) as r:
            info: dict[str, Any] = json.loads(r.read())
        return info

    def wait_info(self, pred: Any, timeout: float = 30.0) -> dict[str, Any]:
        """Poll the viewer until ``pred(info)`` holds (an event, not a fixed delay)."""
        deadline = time.monotonic() + timeout
        info = self.info()
        while not pred(info):
            assert time.monotonic() < deadline, f"viewer never got there: {info}"
            time.sleep(0.1)
            info = self.info()
        return info

    def port(self) -> int:
        return int(self.url.rstrip("/").rsplit(":", 1)[1])
