"""Headless Chromium for the page's tests: one browser per test module, driven over the Chrome
DevTools protocol, a page (a target of its own) per test.

A browser start costs a second or two of CPU, and the one-shot modes (``--screenshot``,
``--dump-dom``) render the page flat out for their whole virtual-time budget, and on a loaded
machine could shoot before the first grid came: one browser per module (the ``browser`` fixture, in
tests/conftest.py), waiting on the page's own state (its ``data-*`` attributes), does the same
checks for a fraction of that.
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import re
import shutil
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from websockets.sync.client import connect

from tests.support.png import decode_png

NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable", "chrome")


def _chromium() -> str | None:
    if env := os.environ.get("LOCALMAP_CHROMIUM"):
        return env
    return next((p for n in NAMES if (p := shutil.which(n))), None)


BROWSER = _chromium()
needs_browser = pytest.mark.skipif(BROWSER is None, reason="no chromium binary found")


def flags(profile: Path) -> list[str]:
    """Chromium's command line: headless, quiet, its own profile."""
    assert BROWSER is not None
    return [
        BROWSER,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--hide-scrollbars",
        f"--user-data-dir={profile}",
    ]


def rgb(png: bytes) -> npt.NDArray[np.uint8]:
    img = decode_png(png)
    return img[:, :, :3] if img.ndim == 3 else np.dstack([img] * 3)


class Browser:
    """One headless Chromium on a DevTools WebSocket: commands, and each page's events."""

    def __init__(self, profile: Path) -> None:
        args = [*flags(profile), "--remote-debugging-port=0", "about:blank"]
        self.proc = subprocess.Popen(args, stderr=subprocess.PIPE, text=True)
        assert self.proc.stderr is not None
        for line in self.proc.stderr:  # the browser says where it listens: an event
            if m := re.search(r"DevTools listening on (ws://\S+)", line):
                break
        else:
            pytest.fail("chromium gave no DevTools address")
        threading.Thread(target=self.proc.stderr.read, daemon=True).start()  # keep it drained
        self._stack = contextlib.ExitStack()
        self.ws = self._stack.enter_context(connect(m.group(1), max_size=2**26))
        self.next_id = 0
        self.events: dict[str, list[dict[str, Any]]] = {}  # by page session

    def call(self, method: str, session: str | None = None, **params: Any) -> dict[str, Any]:
        self.next_id += 1
        msg: dict[str, Any] = {"id": self.next_id, "method": method, "params": params}
        if session is not None:
            msg["sessionId"] = session
        self.ws.send(json.dumps(msg))
        while True:
            reply = json.loads(self.ws.recv(timeout=30))
            if "id" not in reply:
                if (sid := reply.get("sessionId")) in self.events:
                    self.events[sid].append(reply)
            elif reply["id"] == self.next_id:
                assert "error" not in reply, reply
                result: dict[str, Any] = reply["result"]
                return result

    @contextlib.contextmanager
    def page(self, url: str, size: tuple[int, int] | None = (1000, 700)) -> Iterator[Page]:
        """A new page of ``size`` CSS pixels (None: the browser's default window) loading
        ``url``; closed after the block."""
        page = Page(self, url, size)
        try:
            yield page
        finally:
            page.close()

    def close(self) -> None:
        self._stack.close()
        self.proc.terminate()
        self.proc.wait(10)


class Page:
    """A page of a :class:`Browser`: JavaScript, input events, screenshots, its errors."""

    def __init__(self, browser: Browser, url: str, size: tuple[int, int] | None) -> None:
        self.browser = browser
        self.target = browser.call("Target.createTarget", url="about:blank")["targetId"]
        self.session = browser.call("Target.attachToTarget", targetId=self.target, flatten=True)[
            "sessionId"
        ]
        browser.events[self.session] = []
        self.call("Runtime.enable")
        self.call("Log.enable")
        if size is not None:
            self.call(
                "Emulation.setDeviceMetricsOverride",
                width=size[0],
                height=size[1],
                deviceScaleFactor=1,
                mobile=False,
            )
        self.call("Page.navigate", url=url)

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        return self.browser.call(method, self.session, **params)

    def errors(self) -> list[dict[str, Any]]:
        """Exceptions, console errors and browser log errors (CSP refusals among them)."""
        bad = []
        for e in self.browser.events[self.session]:
            p, method = e.get("params", {}), e.get("method")
            console_error = method == "Runtime.consoleAPICalled" and p.get("type") == "error"
            if method == "Runtime.exceptionThrown" or console_error:
                bad.append(p)
            elif method == "Log.entryAdded" and p["entry"]["level"] == "error":
                bad.append(p["entry"])
        return bad

    def js(self, expr: str) -> Any:
        return self.call("Runtime.evaluate", expression=expr, returnByValue=True)["result"].get(
            "value"
        )

    def wait_js(self, expr: str, timeout: float = 20.0) -> Any:
        deadline = time.monotonic() + timeout
        while not (value := self.js(expr)):
            assert time.monotonic() < deadline, f"never true: {expr}"
            time.sleep(0.05)
        return value

    def mouse(self, kind: str, x: float, y: float, **extra: Any) -> None:
        self.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, **extra)

    def screenshot(self) -> npt.NDArray[np.uint8]:
        """What the page shows now, as RGB."""
        return rgb(base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"]))

    def close(self) -> None:
        self.browser.call("Target.closeTarget", targetId=self.target)
        self.browser.events.pop(self.session, None)
