"""A real browser on the demo: headless Chromium loads the viewer as a new user would and the
screenshots must show the article's palette, and change as the obstacle walks.

Skipped when no Chromium binary is installed (Debian: ``apt-get install chromium``).
"""

from __future__ import annotations

import http.client
import json
import math
import re
import time
from typing import Any

import msgpack
import numpy as np
import numpy.typing as npt
import zenoh

from common.grid_age import GridAge, encode_grid_age
from common.keys import Keys
from common.messages import CellValues, Grid, encode_grid
from localmap.render import BLACK, GREY, LIGHT_GREY, WHITE
from tests.conftest import Router, Service
from tests.support.browser import Browser, Page, needs_browser
from tests.support.demo import Demo
from tests.support.sync import matched_publisher

PANEL = 290  # the side panel's width (280 px and its border), right of the map
pytestmark = needs_browser


def map_area(img: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    return img[:, : img.shape[1] - PANEL]


def palette_counts(img: npt.NDArray[np.uint8]) -> dict[int, int]:
    grey = (img[:, :, 0] == img[:, :, 1]) & (img[:, :, 1] == img[:, :, 2])
    return {v: int((grey & (img[:, :, 0] == v)).sum()) for v in (WHITE, BLACK, GREY, LIGHT_GREY)}


def _assert_palette(img: npt.NDArray[np.uint8], what: str) -> None:
    counts = palette_counts(map_area(img))
    assert counts[WHITE] > 2000, (what, counts)  # free space around the scanner
    assert counts[GREY] > 2000, (what, counts)  # unknown beyond the walls
    assert counts[LIGHT_GREY] > 200, (what, counts)  # the doorway's no-echo beams
    assert counts[BLACK] > 30, (what, counts)  # the walls and furniture


# Counts the stale grids the page is given (the title says so), from the first call on.
_COUNT_STALE = """(() => {
  const stale = () => document.title.endsWith("(stale)");
  if (window.staleShown === undefined) {
    window.staleShown = 0;
    new MutationObserver(() => { if (stale()) window.staleShown++; })
      .observe(document.querySelector("title"), {childList: true, characterData: true});
  }
  return [Number(document.body.dataset.gridSeq), stale(), window.staleShown];
})()"""


def _shot_of_a_fresh_map(page: Page, after: int = -1) -> tuple[int, npt.NDArray[np.uint8]]:
    """The page's screenshot while it shows a grid newer than ``after`` that is not stale (a
    scanner starved on a loaded machine makes the demo's mapper publish an all-unknown stale
    grid), and that grid's seq: taken again if a stale grid came during the shot."""
    deadline = time.monotonic() + 30
    while True:
        assert time.monotonic() < deadline, f"no fresh grid after {after} shown"
        seq, stale, stale_count = page.js(_COUNT_STALE)
        if seq <= after or stale:
            page.wait_js(f"{_COUNT_STALE}[0] > {after} && !{_COUNT_STALE}[1]", timeout=30)
            continue
        img = page.screenshot()
        if page.js(_COUNT_STALE)[2] == stale_count:
            return int(seq), img


def test_headless_chromium_shows_the_live_map(spawn: type[Service], browser: Browser) -> None:
    demo = Demo(spawn)
    demo.wait_info(lambda i: i["grid"] is not None)
    with browser.page(demo.url) as page:
        page.wait_js("document.body.dataset.ready === 'true'")
        assert str(page.js("document.title")).startswith("localmap · map ")
        seq1, first = _shot_of_a_fresh_map(page)
        _assert_palette(first, "first")
        # Two seconds of maps later (the person walks 0.5 m/s), synchronised on the page's
        # grid counter.
        _, second = _shot_of_a_fresh_map(page, after=seq1 + 19)
        _assert_palette(second, "second")
        assert page.errors() == []
    changed = (map_area(first) != map_area(second)).any(axis=2).sum()
    assert changed > 200, f"only {changed} pixels of the map changed in 2 s"

    # the browser's default window too (what a checker gets without --window-size)
    with browser.page(demo.url, size=None) as page:
        page.wait_js("document.body.dataset.ready === 'true'")
        _assert_palette(_shot_of_a_fresh_map(page)[1], "default window")
    assert demo.proc.stop() == 0


def test_hover_readout_zoom_and_pan(spawn: type[Service], browser: Browser) -> None:
    demo = Demo(spawn)
    demo.wait_info(lambda i: i["grid"] is not None)
    with browser.page(demo.url) as dt:
        dt.wait_js("document.body.dataset.ready === 'true'")
        w, h = dt.js(
            "[document.getElementById('map').width, document.getElementById('map').height]"
        )
        zoom = int(min(w / 300, h / 300))
        vx, vy = round((w - 300 * zoom) / 2), round((h - 300 * zoom) / 2)

        def at(col: int, row: int, z: int, ox: int, oy: int) -> tuple[float, float]:
            return ox + (col + 0.5) * z, oy + (300 - 1 - row + 0.5) * z

        def hover_text() -> str:
            return str(dt.js("document.getElementById('hover').textContent"))

        # the scanner's cell: (150, 150), centre at (0.02, 0.02) m in the map frame
        x, y = at(150, 150, zoom, vx, vy)
        dt.mouse("mouseMoved", x, y)
        text = hover_text()
        assert "cell (150, 150) · index 45150" in text, text
        assert re.search(r"x 0\.02 m, y 0\.02 m · value -?\d+", text), text

        # zoom in around the cursor: the cell under it stays under it
        dt.mouse("mouseWheel", x, y, deltaX=0, deltaY=-100)
        dt.mouse("mouseMoved", x, y)
        assert "cell (150, 150)" in hover_text()

        # drag 40 px right: the cell under the original point is 40 / zoom columns further left
        dt.mouse("mousePressed", x, y, button="left", clickCount=1)
        dt.mouse("mouseMoved", x + 40, y, button="left")
        dt.mouse("mouseReleased", x + 40, y, button="left", clickCount=1)
        dt.mouse("mouseMoved", x, y)
        col = int(re.search(r"cell \((\d+), 150\)", hover_text()).group(1))  # type: ignore[union-attr]
        assert col == 150 - 40 // (zoom + 1), hover_text()
        dt.js("1")  # flush the events so far
        assert dt.errors() == []
    assert demo.proc.stop() == 0


def test_two_scanners_both_drawn_each_from_its_own_mount(
    spawn: type[Service], browser: Browser
) -> None:
    """``demo --scanners 2``: the page gets both scanners' scans and draws the rear one's echoes
    behind the robot, where the front scanner (240°, facing +x) cannot see: within 30° of -x
    only the rear scanner, drawn from its mount (x = -0.2 m, facing back), puts echoes."""
    demo = Demo(spawn, "--scanners", "2")
    demo.wait_info(lambda i: set(i["figures"]["scan_rates_hz"]) == {"front", "rear"})
    with browser.page(demo.url) as dt:
        dt.wait_js("document.body.dataset.scanners === 'front,rear'")
        rate = dt.wait_js(
            "(t => /front/.test(t) && /rear/.test(t) && t)"
            "(document.getElementById('f-scan-rate').textContent)"
        )
        assert re.fullmatch(r"\d+\.\d Hz \(front \d+\.\d · rear \d+\.\d\)", rate), rate
        # Echo pixels (the scan colour, #f76707) in a 30° cone behind the robot, beyond 1 m:
        # the fused grid is 300 x 300 cells of 4 cm centred on the robot's origin.
        behind = """(() => {
          const c = document.getElementById('map');
          const zoom = Math.floor(Math.min(c.width / 300, c.height / 300));
          const cx = Math.round((c.width - 300 * zoom) / 2) + 150 * zoom;
          const cy = Math.round((c.height - 300 * zoom) / 2) + 150 * zoom;
          const px = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
          let n = 0;
          for (let y = 0; y < c.height; y++) for (let x = 0; x < c.width; x++) {
            const i = 4 * (y * c.width + x);
            if (px[i] !== 247 || px[i + 1] !== 103 || px[i + 2] !== 7) continue;
            const dx = x - cx, dy = y - cy;
            if (dx < -25 * zoom && Math.abs(dy) < -dx * Math.tan(Math.PI / 6)) n++;
          }
          return n;
        })()"""
        assert dt.wait_js(f"{behind} > 20"), "no rear echoes drawn behind the robot"
        dt.js("1")  # flush the events so far
        assert dt.errors() == []
    assert demo.proc.stop() == 0


# --- hostile grids ------------------------------------------------------------------------


def _plain_grid(seq: int, value: int, **kw: Any) -> Grid:
    args: dict[str, Any] = {
        "seq": seq,
        "stamp_ns": 0,
        "frame_id": "laser",
        "resolution": 0.04,
        "width": 40,
        "height": 30,
        "position": (-0.8, -0.6, 0.0),
        "scan_seq": seq,
        **kw,
    }
    args.setdefault("data", np.full(args["width"] * args["height"], value, np.int8))
    return Grid(**args)


HOSTILE_GRIDS: dict[str, dict[str, Any]] = {
    "resolution inf": {"resolution": math.inf},
    "resolution 1e6": {"resolution": 1e6},
    "resolution 1e-300": {"resolution": 1e-300},
    "origin inf": {"position": (math.inf, 0.0, 0.0)},
    "origin 1e300": {"position": (1e300, -1e300, 0.0)},
    "origin 1e300, resolution 1e-300": {"position": (1e300, 1e300, 0.0), "resolution": 1e-300},
    "orientation nan": {"orientation": (0.0, 0.0, math.nan, 1.0)},
    "cell values outside int8": {"values": CellValues(free=1000)},
    "seq beyond int64": {"seq": 2**63},
    "2048 x 2048 cells": {"width": 2048, "height": 2048},
    "4000 x 4000 cells": {"width": 4000, "height": 4000},
}


def _viewer_with_a_grid(
    spawn: type[Service], router: Router, zsession: zenoh.Session, keys: Keys
) -> tuple[Service, str, Any]:
    """A viewer under ``keys``, its URL, and a grid publisher that has sent a white 40 x 30
    grid (seq 1)."""
    viewer = spawn(
        ["-m", "localmap.viewer", *router.client_args, "--prefix", keys.prefix, "--http-port", "0"]
    )
    url = viewer.wait_for(r"viewer ready: (http://\S+)").group(1)
    # (once the viewer's subscriber matches: a grid put before that reaches nobody)
    pub = matched_publisher(zsession, keys.grid, block=True)
    pub.put(encode_grid(_plain_grid(1, 0)))
    return viewer, url, pub


def _first_grid_drawn(dt: Page) -> tuple[int, int, int]:
    """Once the page drew grid 1: the canvas's width and height, and the zoom it fits at."""
    dt.wait_js("document.body.dataset.gridSeq === '1'")
    w, h = dt.js("[document.getElementById('map').width, document.getElementById('map').height]")
    zoom = max(z for z in (1, 2, 3, 4, 5, 6, 8, 10, 12, 16, 20) if z <= min(w / 40, h / 30))
    return int(w), int(h), zoom


def _cell_pixel(dt: Page, size: tuple[int, int, int], col: int, row: int) -> list[int]:
    """The RGB the page drew at the centre of cell (col, row) of a 40 x 30 grid fitted at
    ``size`` (canvas width, height, zoom: :func:`_first_grid_drawn`)."""
    w, h, zoom = size
    px = round((w - 40 * zoom) / 2) + int((col + 0.5) * zoom)
    py = round((h - 30 * zoom) / 2) + int((30 - row - 0.5) * zoom)
    got = dt.js(
        "Array.from(document.getElementById('map').getContext('2d')"
        f".getImageData({px}, {py}, 1, 1).data.slice(0, 3))"
    )
    return list(got)


def test_after_each_hostile_grid_a_good_one_is_drawn_at_once(
    spawn: type[Service], router: Router, zsession: zenoh.Session, browser: Browser
) -> None:
    keys = Keys("hostilepage")
    viewer, url, pub = _viewer_with_a_grid(spawn, router, zsession, keys)
    with browser.page(url) as dt:
        w, h, zoom = _first_grid_drawn(dt)
        # the centre of cell (3, 3), away from the metre lines and the scanner's arrow
        px = round((w - 40 * zoom) / 2) + int(3.5 * zoom)
        py = round((h - 30 * zoom) / 2) + int((30 - 3.5) * zoom)
        pixel = (
            "Array.from(document.getElementById('map').getContext('2d')"
            f".getImageData({px}, {py}, 1, 1).data.slice(0, 3))"
        )

        def answers_ms() -> float:
            t0 = time.monotonic()
            dt.js("1")
            return (time.monotonic() - t0) * 1e3

        seq = 1
        for name, change in HOSTILE_GRIDS.items():
            seq += 1
            bad = dict(change)
            if "width" in bad:
                bad["data"] = np.zeros(bad["width"] * bad["height"], np.int8)
            pub.put(encode_grid(_plain_grid(bad.pop("seq", seq), 100, **bad)))
            dt.mouse("mouseMoved", px, py)  # a redraw with whatever the page has now
            assert answers_ms() < 100, name
            seq += 1
            frames = int(dt.js("Number(document.body.dataset.infoFrames || 0)"))
            colour = 0 if seq % 4 == 1 else 100  # alternate black and white maps
            t0 = time.monotonic()
            pub.put(encode_grid(_plain_grid(seq, colour)))
            dt.wait_js(f"document.body.dataset.gridSeq === '{seq}'", timeout=5)
            assert time.monotonic() - t0 < 2.0, f"{name}: the good grid took too long"
            assert answers_ms() < 100, name
            want = [WHITE] * 3 if colour == 0 else [BLACK] * 3
            assert dt.js(pixel) == want, name
            dt.wait_js(f"Number(document.body.dataset.infoFrames) > {frames}", timeout=5)
        for name, (role, status) in HOSTILE_STATUS.items():
            zsession.put(keys.status(role), _status_payload(status))
            seq += 1
            frames = int(dt.js("Number(document.body.dataset.infoFrames || 0)"))
            pub.put(encode_grid(_plain_grid(seq, 0)))
            dt.wait_js(f"document.body.dataset.gridSeq === '{seq}'", timeout=5)
            assert answers_ms() < 100, name
            assert dt.js(pixel) == [WHITE] * 3, name
            dt.wait_js(f"Number(document.body.dataset.infoFrames) > {frames + 1}", timeout=5)
            code, _, body = _get(url, "/info.json")
            assert code == 200 and json.loads(body)["type"] == "info", name
        dt.js("1")
        assert [e for e in dt.errors() if "skipped a frame" not in str(e)] == []
    assert viewer.stop() == 0


HOSTILE_STATUS: dict[str, tuple[str, dict[Any, Any]]] = {
    "build_ms_p50 inf": ("mapper", {"build_ms_p50": math.inf}),
    "rejected_total nan": ("mapper", {"rejected_total": math.nan}),
    "a non-string field key": ("evil", {7: "x", "nested": {(1, 2): math.inf}}),
    "a role the key does not name": ("scanner", {"role": "mapper"}),
    "a state of a megabyte": ("mapper", {"state": "x" * 1_000_000}),
}


def _status_payload(change: dict[Any, Any]) -> bytes:
    """A Status v1 map as a hostile peer writes it (msgpack by hand: any key, any value)."""
    head = {"schema": "localmap.Status", "version": 1, "role": "mapper", "stamp_ns": 0}
    m: dict[Any, Any] = {**head, "state": "mapping", "fields": {}}
    for k, v in change.items():
        if k in ("role", "state"):
            m[k] = v
        else:
            m["fields"][k] = v
    out = msgpack.packb(m, use_bin_type=True, strict_types=False)
    assert isinstance(out, bytes)
    return out


def _get(url: str, path: str) -> tuple[int, str, bytes]:
    m = re.match(r"http://([^/]+)/", url)
    assert m is not None
    conn = http.client.HTTPConnection(m.group(1), timeout=5)
    try:
        conn.request("GET", path)
        r = conn.getresponse()
        return r.status, r.getheader("Content-Type") or "", r.read()
    finally:
        conn.close()


def test_remembered_cells_are_drawn_tinted(
    spawn: type[Service], router: Router, zsession: zenoh.Session, browser: Browser
) -> None:
    """The mapper's age layer (--memory) marks cells of a grid as remembered: the page draws
    them in their grey tinted blue, the others exactly as before, and counts them."""
    keys = Keys("agepage")
    ages = zsession.declare_publisher(keys.grid_age)
    viewer, url, pub = _viewer_with_a_grid(spawn, router, zsession, keys)
    with browser.page(url) as dt:
        size = _first_grid_drawn(dt)

        def pixel(col: int, row: int) -> list[int]:
            return _cell_pixel(dt, size, col, row)

        assert pixel(3, 3) == [WHITE] * 3
        age = np.zeros(40 * 30, np.uint16)
        age[3 + 3 * 40] = 150  # seen 1.5 s ago
        age[10 + 20 * 40] = 0xFFFF  # nothing known: not remembered
        ages.put(
            encode_grid_age(GridAge(seq=1, stamp_ns=0, width=40, height=30, unit_s=0.01, age=age))
        )
        dt.wait_js("document.body.dataset.remembered === '1'")
        r, g, b = pixel(3, 3)
        assert b > r and (r, g, b) != (WHITE, WHITE, WHITE)
        assert pixel(5, 5) == [WHITE] * 3
        # the next grid, with no layer of its own, is drawn plain
        pub.put(encode_grid(_plain_grid(2, 0)))
        dt.wait_js("document.body.dataset.gridSeq === '2'")
        assert pixel(3, 3) == [WHITE] * 3 and dt.js("document.body.dataset.remembered") == "0"
        assert dt.errors() == []
    assert viewer.stop() == 0


def test_the_costmap_toggle_draws_the_costmap_over_the_map(
    spawn: type[Service], router: Router, zsession: zenoh.Session, browser: Browser
) -> None:
    """The mapper's costmap (``<prefix>/costmap``) reaches the page; the toggle draws it over
    the map in RViz's costmap colours at RViz's alpha, and hides it again."""
    from localmap.render import COSTMAP_ALPHA, costmap_palette
    from mapper_service.costmap import Inflater, Inflation, costmap_grid

    keys = Keys("costmappage")
    costmaps = zsession.declare_publisher(
        keys.costmap, congestion_control=zenoh.CongestionControl.BLOCK
    )
    viewer, url, pub = _viewer_with_a_grid(spawn, router, zsession, keys)
    grid = _plain_grid(2, 0)
    grid.data[3 + 3 * 40] = 100  # one obstacle at cell (3, 3)
    inflater = Inflater(Inflation(inflation_radius=0.2, inscribed_radius=0.05), 40, 30, 0.04)
    with browser.page(url) as dt:
        size = _first_grid_drawn(dt)
        pub.put(encode_grid(grid))
        dt.wait_js("document.body.dataset.gridSeq === '2'")
        assert dt.js("document.getElementById('show-costmap').disabled") is True  # none yet
        costmaps.put(encode_grid(costmap_grid(grid, inflater)))
        dt.wait_js("document.body.dataset.costmapSeq === '2'")

        def pixel(col: int, row: int) -> list[int]:
            return _cell_pixel(dt, size, col, row)

        assert pixel(3, 3) == [BLACK] * 3 and pixel(30, 20) == [WHITE] * 3  # the plain map
        dt.js("document.getElementById('show-costmap').click()")
        dt.wait_js("document.body.dataset.costmapShown === '2'")
        purple = costmap_palette()[100][:3].astype(float)
        want = np.rint(purple * COSTMAP_ALPHA + BLACK * (1 - COSTMAP_ALPHA))
        assert np.abs(np.array(pixel(3, 3)) - want).max() <= 2, pixel(3, 3)
        cyan = costmap_palette()[99][:3].astype(float)  # 4 cm away: inscribed
        want = np.rint(cyan * COSTMAP_ALPHA + WHITE * (1 - COSTMAP_ALPHA))
        assert np.abs(np.array(pixel(4, 3)) - want).max() <= 2, pixel(4, 3)
        assert pixel(30, 20) == [WHITE] * 3  # cost 0 is transparent
        dt.js("document.getElementById('show-costmap').click()")
        dt.wait_js("document.body.dataset.costmapShown === ''")
        assert pixel(3, 3) == [BLACK] * 3
        dt.js("1")
        assert dt.errors() == []
    assert viewer.stop() == 0


def test_the_intensity_toggle_colours_the_echoes_by_intensity(
    spawn: type[Service], router: Router, zsession: zenoh.Session, browser: Browser
) -> None:
    """A scan with intensities (``--intensity``) enables the toggle; on, its weakest echo is
    drawn in the ramp's dark blue and its strongest in its yellow, off in the scan colour."""
    import dataclasses

    from common.messages import encode_scan
    from tests.support.messages import _scan

    keys = Keys("intensitypage")
    viewer, url, _ = _viewer_with_a_grid(spawn, router, zsession, keys)
    scans = matched_publisher(zsession, keys.scan, block=True)
    # two echoes at the centres of cells (30, 20) and (10, 20) of the 40 x 30 grid at the origin
    x = np.array([0.42, -0.38])
    y = np.array([0.22, 0.22])
    ranges, angles = np.hypot(x, y).astype(np.float32), np.arctan2(y, x).astype(np.float32)
    strengths = np.array([100.0, 9000.0], np.float32)
    scan = dataclasses.replace(_scan(), seq=5, ranges=ranges, angles=angles, intensities=strengths)
    with browser.page(url) as dt:
        size = _first_grid_drawn(dt)
        assert dt.js("document.getElementById('show-intensity').disabled") is True  # none yet
        scans.put(encode_scan(scan))
        dt.wait_js("!document.getElementById('show-intensity').disabled")
        assert _cell_pixel(dt, size, 30, 20) == [247, 103, 7]  # the scan colour
        dt.js("document.getElementById('show-intensity').click()")
        dt.wait_js("document.body.dataset.intensityShown === '5'")
        assert _cell_pixel(dt, size, 30, 20) == [48, 18, 143]  # the weakest
        assert _cell_pixel(dt, size, 10, 20) == [253, 231, 37]  # the strongest
        dt.js("document.getElementById('show-intensity').click()")
        dt.wait_js("document.body.dataset.intensityShown === ''")
        assert _cell_pixel(dt, size, 10, 20) == [247, 103, 7]
        dt.js("1")
        assert dt.errors() == []
    assert viewer.stop() == 0
