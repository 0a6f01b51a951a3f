"""The page on ``localmap demo --drive``: a spinning robot's blind sector comes back from the
mapper's memory, and headless Chromium draws it tinted (docs/images/viewer-drive.png is a
screenshot of the same)."""

from __future__ import annotations

from tests.conftest import Service
from tests.support.browser import Browser, needs_browser
from tests.support.demo import Demo

pytestmark = needs_browser

# Light, bluish pixels on the map canvas: the remembered cells' tint (grey mixed with blue).
TINTED = """(() => {
  const c = document.getElementById('map');
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  let n = 0;
  for (let i = 0; i < d.length; i += 4) if (d[i + 2] - d[i] > 20 && d[i] > 120) n++;
  return n;
})()"""


def test_the_page_on_demo_drive_tints_the_remembered_blind_sector(
    spawn: type[Service], browser: Browser
) -> None:
    demo = Demo(spawn, "--drive", "spin")
    with browser.page(demo.url) as page:
        # The 120° behind the scanner, remembered as the robot turns: thousands of cells.
        page.wait_js("Number(document.body.dataset.remembered || 0) > 3000", timeout=60)
        page.wait_js(f"{TINTED} > 1000", timeout=20)  # ... and drawn tinted on the canvas
        assert page.errors() == []
    assert demo.proc.stop() == 0
