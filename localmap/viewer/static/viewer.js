// localmap viewer: draws the latest grid, scan and figures pushed by `localmap view` over a
// WebSocket. No dependencies, no build step. Frame layouts: localmap/viewer/frames.py.
"use strict";

(() => {
  const $ = (id) => document.getElementById(id);
  const canvas = $("map");
  const ctx = canvas.getContext("2d", { alpha: false });
  const cells = document.createElement("canvas"); // one pixel per cell, in the palette
  const cellsCtx = cells.getContext("2d");
  // The mapper's costmap (--inflation-radius), in RViz's costmap colours, drawn over the map
  // at RViz's alpha when the "costmap" toggle is on.
  const costCells = document.createElement("canvas");
  const costCtx = costCells.getContext("2d");
  const COSTMAP_ALPHA = 0.7;

  const BG = "#23272e";
  const LINE = "rgba(34, 139, 230, 0.35)";
  const AXIS = "rgba(34, 139, 230, 0.8)";
  const SCAN = "#f76707";
  // Echoes coloured by intensity (the "intensity" toggle): dark blue for the scan's weakest,
  // through teal, to yellow for its strongest (its 95th percentile and above).
  const RAMP = [[48, 18, 143], [33, 145, 140], [253, 231, 37]];
  const SCANNER = "#1c7ed6";
  const HOVER = "#fcc419";
  // Zoom steps in device pixels per cell: whole numbers (or 1/n) keep every cell an exact
  // block of pixels in the palette's exact grey.
  const ZOOMS = [1 / 8, 1 / 4, 1 / 2, 1, 2, 3, 4, 5, 6, 8, 10, 12, 16, 20, 24, 32];

  let grid = null;
  // The mapper's age layer (--memory): { seq, width, height, mask } for the grid of that seq.
  let age = null;
  const REMEMBERED = [77, 171, 247]; // remembered cells: tinted toward this (light blue)
  // The latest scan of each scanner, by name ("" the unnamed one): each drawn at its own mount.
  const scans = new Map();
  // The server sends at most 17 (the unnamed one, 8 the mapper fuses, 8 others); the page drops
  // those the info frame no longer lists (forgetIdleScans).
  const MAX_SCANS = 17;
  let info = null;
  let dpr = 1;
  const view = { zoom: 1, x: 0, y: 0, fit: true };
  let hover = null; // device pixels over the canvas
  let drag = null;
  let socket = null;
  let connected = false;
  let retry = 500;
  let showScan = true;
  let costmap = null;
  let showCostmap = false;
  let showIntensity = false;

  // --- frames ------------------------------------------------------------------------

  function magic(buf) {
    return String.fromCharCode(...new Uint8Array(buf, 0, 4));
  }

  // A grid frame (LMG1: a 256-byte grey palette) or a costmap frame (LMC1: 1024 bytes RGBA).
  function parseGrid(buf, lutBytes = 256) {
    const d = new DataView(buf);
    const width = d.getUint32(4, true);
    const height = d.getUint32(8, true);
    const head = 76;
    return {
      width,
      height,
      seq: Number(d.getBigInt64(12, true)),
      stampNs: Number(d.getBigInt64(20, true)),
      scanSeq: Number(d.getBigInt64(28, true)),
      res: d.getFloat64(36, true),
      ox: d.getFloat64(44, true),
      oy: d.getFloat64(52, true),
      yaw: d.getFloat64(60, true),
      values: {
        free: d.getInt8(68),
        occupied: d.getInt8(69),
        unknown: d.getInt8(70),
        probablyFree: d.getInt8(71),
      },
      stale: d.getUint8(72) !== 0,
      lut: new Uint8Array(buf, head, lutBytes),
      data: new Int8Array(buf, head + lutBytes, width * height),
    };
  }

  function parseAge(buf) {
    const d = new DataView(buf);
    const width = d.getUint32(12, true);
    const height = d.getUint32(16, true);
    return { seq: Number(d.getBigInt64(4, true)), width, height, mask: new Uint8Array(buf, 20, width * height) };
  }

  // LMS1: x then y; LMSI: x, y, then each echo's intensity.
  function parseScan(buf, withIntensity) {
    const d = new DataView(buf);
    const n = d.getUint32(20, true);
    const nameLen = d.getUint32(24, true);
    const end = 52 + (withIntensity ? 12 : 8) * n;
    if (buf.byteLength !== end + nameLen) throw new Error("bad scan frame");
    const intensity = withIntensity ? new Float32Array(buf, 52 + 8 * n, n) : null;
    return {
      name: String.fromCharCode(...new Uint8Array(buf, end, nameLen)),
      seq: Number(d.getBigInt64(4, true)),
      pose: [d.getFloat64(28, true), d.getFloat64(36, true), d.getFloat64(44, true)],
      x: new Float32Array(buf, 52, n),
      y: new Float32Array(buf, 52 + 4 * n, n),
      intensity,
      span: intensity ? intensitySpan(intensity) : null,
    };
  }

  // The scan's own scale: its weakest echo to its 95th percentile (one glint does not dim
  // every other echo).
  function intensitySpan(v) {
    if (!v.length) return [0, 1];
    const sorted = Float32Array.from(v).sort();
    const lo = sorted[0];
    const hi = sorted[Math.min(sorted.length - 1, Math.floor(0.95 * (sorted.length - 1)))];
    return [lo, hi > lo ? hi : lo + 1];
  }

  function rampColour(v, [lo, hi]) {
    const t = Math.min(1, Math.max(0, (v - lo) / (hi - lo))) * (RAMP.length - 1);
    const i = Math.min(RAMP.length - 2, Math.floor(t));
    const f = t - i;
    const c = RAMP[i].map((a, k) => Math.round(a + (RAMP[i + 1][k] - a) * f));
    return `rgb(${c[0]}, ${c[1]}, ${c[2]})`;
  }

  // Paint the cells: image row 0 is the grid's top row (highest +y), so +y points up.
  // A costmap's lut is RGBA already (4 bytes a value); a grid's is one grey byte a value.
  function paintCells(g, canvasEl = cells, c2d = cellsCtx) {
    if (canvasEl.width !== g.width || canvasEl.height !== g.height) {
      canvasEl.width = g.width;
      canvasEl.height = g.height;
    }
    const img = c2d.createImageData(g.width, g.height);
    const px = new Uint32Array(img.data.buffer);
    const rgba = new Uint32Array(256);
    const le = new Uint8Array(new Uint32Array([1]).buffer)[0] === 1;
    const colour = g.lut.length === 1024;
    for (let v = 0; v < 256; v++) {
      const [r, gr, b, a] = colour ? g.lut.subarray(4 * v, 4 * v + 4) : [g.lut[v], g.lut[v], g.lut[v], 255];
      rgba[v] = le ? ((a << 24) | (b << 16) | (gr << 8) | r) >>> 0 : ((r << 24) | (gr << 16) | (b << 8) | a) >>> 0;
    }
    const bytes = new Uint8Array(g.data.buffer, g.data.byteOffset, g.data.length);
    for (let row = 0; row < g.height; row++) {
      const src = row * g.width;
      const dst = (g.height - 1 - row) * g.width;
      for (let col = 0; col < g.width; col++) px[dst + col] = rgba[bytes[src + col]];
    }
    // Remembered cells (not seen by this grid's own scan): the same grey, tinted (the
    // grid's canvas only, not the costmap's).
    const a = canvasEl === cells && age && age.seq === g.seq && age.width === g.width && age.height === g.height ? age : null;
    if (a) {
      const tint = new Uint32Array(256);
      for (let v = 0; v < 256; v++) {
        const c = g.lut[v];
        const [r, gr, b] = REMEMBERED.map((t) => Math.round(0.55 * c + 0.45 * t));
        tint[v] = le ? (0xff000000 | (b << 16) | (gr << 8) | r) >>> 0 : ((r << 24) | (gr << 16) | (b << 8) | 0xff) >>> 0;
      }
      for (let row = 0; row < g.height; row++) {
        const src = row * g.width;
        const dst = (g.height - 1 - row) * g.width;
        for (let col = 0; col < g.width; col++) {
          if (a.mask[src + col]) px[dst + col] = tint[bytes[src + col]];
        }
      }
    }
    if (canvasEl === cells) document.body.dataset.remembered = a ? String(a.mask.reduce((n, m) => n + m, 0)) : "0";
    c2d.putImageData(img, 0, 0);
  }

  // --- geometry ----------------------------------------------------------------------

  // A map-frame point (metres) to canvas device pixels.
  function toScreen(g, x, y) {
    const dx = x - g.ox;
    const dy = y - g.oy;
    const c = Math.cos(g.yaw);
    const s = Math.sin(g.yaw);
    const u = (dx * c + dy * s) / g.res; // cells along the grid's columns
    const v = (-dx * s + dy * c) / g.res; // cells along its rows
    return [view.x + u * view.zoom, view.y + (g.height - v) * view.zoom];
  }

  // Canvas device pixels to a cell and its centre in the map frame; null outside the grid.
  function cellAt(g, sx, sy) {
    const col = Math.floor((sx - view.x) / view.zoom);
    const row = g.height - 1 - Math.floor((sy - view.y) / view.zoom);
    if (col < 0 || row < 0 || col >= g.width || row >= g.height) return null;
    const u = (col + 0.5) * g.res;
    const v = (row + 0.5) * g.res;
    const c = Math.cos(g.yaw);
    const s = Math.sin(g.yaw);
    return { col, row, x: g.ox + u * c - v * s, y: g.oy + u * s + v * c, value: g.data[col + row * g.width] };
  }

  function fit() {
    if (!grid) return;
    const w = canvas.width;
    const h = canvas.height;
    const best = Math.min(w / grid.width, h / grid.height);
    let zoom = ZOOMS[0];
    for (const z of ZOOMS) if (z <= best) zoom = z;
    view.zoom = zoom;
    view.x = Math.round((w - grid.width * zoom) / 2);
    view.y = Math.round((h - grid.height * zoom) / 2);
    view.fit = true;
  }

  function zoomAt(sx, sy, step) {
    const i = ZOOMS.indexOf(view.zoom);
    const j = Math.max(0, Math.min(ZOOMS.length - 1, (i < 0 ? 3 : i) + step));
    const z = ZOOMS[j];
    if (z === view.zoom) return;
    view.x = Math.round(sx - ((sx - view.x) * z) / view.zoom);
    view.y = Math.round(sy - ((sy - view.y) * z) / view.zoom);
    view.zoom = z;
    view.fit = false;
    draw();
  }

  function resize() {
    dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(canvas.clientWidth * dpr));
    const h = Math.max(1, Math.round(canvas.clientHeight * dpr));
    if (canvas.width !== w || canvas.height !== h) {
      canvas.width = w;
      canvas.height = h;
      if (view.fit) fit();
    }
    draw();
  }

  // --- drawing -----------------------------------------------------------------------

  // Metres between grid lines, and the scale bar's length: the first round step (1, 2 or 5
  // times a power of ten) that is at least `minPixels` on screen; null when the grid's scale is
  // not a usable number.
  function niceStep(metresPerPixel, minPixels) {
    const want = metresPerPixel * minPixels;
    if (!(want > 0 && Number.isFinite(want))) return null;
    let p = 10 ** Math.floor(Math.log10(want));
    for (let i = 0; i < 4; i++, p *= 10) {
      for (const m of [p, 2 * p, 5 * p]) if (m >= want && Number.isFinite(m)) return m;
    }
    return null;
  }

  // The lines k * step (k whole) within [lo, hi] metres, as k values: at most `max` of them,
  // however large or odd the numbers (a loop over the data could run for ever).
  function lineSpan(lo, hi, step, max) {
    const first = Math.ceil(lo / step);
    const last = Math.floor(hi / step);
    if (!Number.isSafeInteger(first) || !Number.isSafeInteger(last) || last - first > max) return [];
    const ks = [];
    for (let k = first; k <= last; k++) ks.push(k);
    return ks;
  }

  // Metre lines over the part of the grid on the canvas: their number is bounded by the
  // canvas (one every 40 CSS pixels at least), never by the grid's size or resolution.
  function drawLines(g) {
    if (Math.abs(g.yaw) > 1e-9) return; // metre lines only for an unrotated grid
    const step = niceStep(g.res / view.zoom, 40 * dpr);
    if (step === null) return;
    const x0 = Math.max(0, view.x);
    const y0 = Math.max(0, view.y);
    const x1 = Math.min(canvas.width, view.x + g.width * view.zoom);
    const y1 = Math.min(canvas.height, view.y + g.height * view.zoom);
    if (!(x1 > x0 && y1 > y0)) return;
    // the visible stretch in metres (screen x grows with +x, screen y shrinks with +y)
    const mpp = g.res / view.zoom;
    const xmin = g.ox + (x0 - view.x) * mpp;
    const xmax = g.ox + (x1 - view.x) * mpp;
    const ymin = g.oy + (view.y + g.height * view.zoom - y1) * mpp;
    const ymax = g.oy + (view.y + g.height * view.zoom - y0) * mpp;
    const max = Math.ceil(Math.max(canvas.width, canvas.height) / (40 * dpr)) + 2;
    ctx.lineWidth = 1;
    for (const k of lineSpan(xmin, xmax, step, max)) {
      const sx = Math.round(toScreen(g, k * step, 0)[0]) + 0.5;
      ctx.strokeStyle = k === 0 ? AXIS : LINE;
      ctx.beginPath();
      ctx.moveTo(sx, y0);
      ctx.lineTo(sx, y1);
      ctx.stroke();
    }
    for (const k of lineSpan(ymin, ymax, step, max)) {
      const sy = Math.round(toScreen(g, 0, k * step)[1]) + 0.5;
      ctx.strokeStyle = k === 0 ? AXIS : LINE;
      ctx.beginPath();
      ctx.moveTo(x0, sy);
      ctx.lineTo(x1, sy);
      ctx.stroke();
    }
  }

  // Echo dots cover at most a quarter of a cell, so the occupied (black) cells they hit stay
  // visible; below 2 pixels per cell they are not drawn at all: the black cells are the echoes.
  function drawScan(g, s) {
    const size = Math.floor(view.zoom / 2);
    if (size < 1) return;
    const half = Math.floor(size / 2);
    const byIntensity = showIntensity && s.intensity;
    ctx.fillStyle = SCAN;
    for (let i = 0; i < s.x.length; i++) {
      const [sx, sy] = toScreen(g, s.x[i], s.y[i]);
      if (byIntensity) ctx.fillStyle = rampColour(s.intensity[i], s.span);
      ctx.fillRect(Math.floor(sx) - half, Math.floor(sy) - half, size, size);
    }
    if (byIntensity) document.body.dataset.intensityShown = String(s.seq);
  }

  // An outline around the cell under the pointer, once cells are big enough to outline.
  function drawHover(g) {
    const c = hover ? cellAt(g, hover[0], hover[1]) : null;
    if (!c || view.zoom < 3) return;
    const sx = view.x + c.col * view.zoom;
    const sy = view.y + (g.height - 1 - c.row) * view.zoom;
    ctx.strokeStyle = HOVER;
    ctx.lineWidth = 1;
    ctx.strokeRect(sx - 0.5, sy - 0.5, view.zoom + 1, view.zoom + 1);
  }

  function drawScanner(g, pose, missing) {
    const [sx, sy] = toScreen(g, pose[0], pose[1]);
    const heading = pose[2] - g.yaw; // on screen, +y is up: angles turn clockwise
    const r = 9 * dpr;
    ctx.save();
    ctx.translate(sx, sy);
    ctx.rotate(-heading);
    ctx.beginPath();
    ctx.moveTo(r * 1.4, 0);
    ctx.lineTo(-r * 0.8, -r * 0.8);
    ctx.lineTo(-r * 0.4, 0);
    ctx.lineTo(-r * 0.8, r * 0.8);
    ctx.closePath();
    ctx.fillStyle = missing ? "#9aa1ab" : SCANNER; // grey: not in this map (stale or gone)
    ctx.strokeStyle = "#fff";
    ctx.lineWidth = 1.5 * dpr;
    ctx.fill();
    ctx.stroke();
    ctx.restore();
  }

  function drawScaleBar(g) {
    const metresPerPixel = g.res / view.zoom;
    const m = niceStep(metresPerPixel, 40 * dpr);
    if (m === null) return;
    const len = Math.min(canvas.width, Math.round(m / metresPerPixel));
    const pad = 12 * dpr;
    const x = pad;
    const y = canvas.height - pad;
    const label = m >= 1000 ? `${m / 1000} km` : m >= 1 ? `${m} m` : m >= 0.01 ? `${Math.round(m * 100)} cm` : `${m.toPrecision(1)} m`;
    ctx.font = `${12 * dpr}px system-ui, sans-serif`;
    ctx.fillStyle = "rgba(26, 29, 34, 0.85)";
    ctx.fillRect(x - 6 * dpr, y - 26 * dpr, len + 12 * dpr, 32 * dpr);
    ctx.fillStyle = "#e4e6ea";
    ctx.fillRect(x, y - 6 * dpr, len, 4 * dpr);
    ctx.fillRect(x, y - 10 * dpr, 2 * dpr, 8 * dpr);
    ctx.fillRect(x + len - 2 * dpr, y - 10 * dpr, 2 * dpr, 8 * dpr);
    ctx.textBaseline = "bottom";
    ctx.fillText(label, x, y - 11 * dpr);
  }

  function draw() {
    ctx.fillStyle = BG;
    ctx.fillRect(0, 0, canvas.width, canvas.height);
    if (!grid) {
      ctx.fillStyle = "#9aa1ab";
      ctx.font = `${14 * dpr}px system-ui, sans-serif`;
      ctx.textAlign = "center";
      ctx.fillText("waiting for the first map…", canvas.width / 2, canvas.height / 2);
      ctx.textAlign = "start";
      return;
    }
    ctx.imageSmoothingEnabled = false;
    ctx.drawImage(cells, view.x, view.y, grid.width * view.zoom, grid.height * view.zoom);
    const cost = showCostmap && costmap && costmap.width === grid.width && costmap.height === grid.height;
    if (cost) {
      ctx.globalAlpha = COSTMAP_ALPHA;
      ctx.drawImage(costCells, view.x, view.y, grid.width * view.zoom, grid.height * view.zoom);
      ctx.globalAlpha = 1;
    }
    document.body.dataset.costmapShown = cost ? String(costmap.seq) : "";
    document.body.dataset.intensityShown = "";
    drawLines(grid);
    // Several scanners fused: each at its mount (the mapper's status, via the info frame); the
    // echoes of one the map does not hold (stale or gone) are not drawn.
    const several = info && Array.isArray(info.scanners) ? info.scanners : [];
    const missing = new Set(several.filter((m) => !m.fresh).map((m) => m.name));
    if (showScan) for (const [name, s] of scans) if (!missing.has(name)) drawScan(grid, s);
    drawHover(grid);
    if (several.length) {
      for (const m of several.slice(0, 16)) {
        const pose = [m.x, m.y, m.yaw];
        if (pose.every(Number.isFinite)) drawScanner(grid, pose, !m.fresh);
      }
    } else {
      const first = scans.get("") || scans.values().next().value;
      drawScanner(grid, first ? first.pose : [0, 0, 0], false);
    }
    drawScaleBar(grid);
  }

  // --- panel -------------------------------------------------------------------------

  function fmt(v, unit, digits) {
    if (v === null || v === undefined) return "–";
    return `${Number(v).toFixed(digits)}${unit}`;
  }

  function setFigure(id, text, bad) {
    const el = $(id);
    el.textContent = text;
    el.classList.toggle("bad", Boolean(bad));
  }

  function valueName(g, v) {
    const n = g.values;
    if (v === n.free) return "free";
    if (v === n.occupied) return "occupied";
    if (v === n.unknown) return "unknown";
    if (v === n.probablyFree) return "probably free";
    return "";
  }

  function showHover() {
    const el = $("hover");
    const c = grid && hover ? cellAt(grid, hover[0], hover[1]) : null;
    if (!c) {
      el.textContent = "point at the map for a cell";
      return;
    }
    const name = valueName(grid, c.value);
    el.textContent =
      `cell (${c.col}, ${c.row}) · index ${c.col + c.row * grid.width}\n` +
      `x ${c.x.toFixed(2)} m, y ${c.y.toFixed(2)} m · value ${c.value}${name ? ` (${name})` : ""}`;
  }

  function showGrid(g) {
    const w = (g.width * g.res).toFixed(1);
    const h = (g.height * g.res).toFixed(1);
    $("grid-info").textContent =
      `${g.width} × ${g.height} cells of ${(g.res * 100).toFixed(1)} cm (${w} × ${h} m) · map ${g.seq}` +
      (g.stale ? " · STALE" : "");
    $("v-free").textContent = g.values.free;
    $("v-occupied").textContent = g.values.occupied;
    $("v-unknown").textContent = g.values.unknown;
    $("v-probably-free").textContent = g.values.probablyFree;
  }

  function showBanners() {
    const list = info ? [...info.banners] : [];
    // Only the socket's own state here: timers are unreliable under a headless browser's
    // virtual clock, and the server already judges every delay by its real clock.
    if (!connected) list.unshift({ level: "error", text: "lost the connection to the viewer; reconnecting…" });
    const box = $("banners");
    box.replaceChildren(
      ...list.map((b) => {
        const div = document.createElement("div");
        div.className = `banner ${b.level}`;
        div.textContent = b.text;
        return div;
      }),
    );
  }

  let infoFrames = 0;
  function showInfo() {
    infoFrames += 1;
    document.body.dataset.infoFrames = String(infoFrames);
    const f = info.figures;
    // The total over every scanner; with several (or a named one), each one's beside it.
    const rates = f.scan_rates_hz && typeof f.scan_rates_hz === "object" ? Object.entries(f.scan_rates_hz) : [];
    const each = rates.length > 1 || (rates.length === 1 && rates[0][0] !== "")
      ? ` (${rates.map(([n, r]) => `${n || "scanner"} ${fmt(r, "", 1)}`).join(" · ")})` : "";
    setFigure("f-scan-rate", fmt(f.scan_rate_hz, " Hz", 1) + each, f.scan_rate_hz === 0);
    setFigure("f-map-rate", fmt(f.map_rate_hz, " Hz", 1), f.map_rate_hz === 0);
    setFigure("f-latency", fmt(f.scan_to_map_ms, " ms", 1));
    setFigure("f-age", fmt(f.age_ms, " ms", 0));
    const build = f.build_ms_p50 === null ? "–" : `${fmt(f.build_ms_p50, "", 1)} / ${fmt(f.build_ms_p99, " ms", 1)}`;
    setFigure("f-build", build);
    const dropped = f.scanner_dropped === null && f.mapper_dropped === null ? "–"
      : `${fmt(f.scanner_dropped, "", 0)} / ${fmt(f.mapper_dropped, "", 0)}`;
    setFigure("f-dropped", dropped, (f.scanner_dropped || 0) + (f.mapper_dropped || 0) > 0);
    setFigure("f-rejected", fmt(f.rejected, "", 0), f.rejected > 0);
    setFigure("f-checksum", fmt(f.checksum_errors, "", 0), f.checksum_errors > 0);
    setFigure("f-reconnects", fmt(f.reconnects, "", 0), f.reconnects > 0);
    const ul = $("services");
    ul.replaceChildren(
      ...Object.entries(info.services).map(([role, s]) => {
        const li = document.createElement("li");
        const dot = document.createElement("span");
        dot.className = `dot ${s.alive === true ? "alive" : s.alive === false ? "gone" : ""}`;
        const name = document.createElement("span");
        name.className = "role";
        name.textContent = role;
        const state = document.createElement("span");
        state.className = "state";
        state.textContent = s.alive === false ? "gone" : s.state || (s.alive ? "alive" : "not seen");
        li.append(dot, name, state);
        return li;
      }),
    );
    showBanners();
  }

  function setConn(text, cls) {
    const el = $("conn");
    el.textContent = text;
    el.className = `conn ${cls}`;
  }

  // --- WebSocket ---------------------------------------------------------------------

  // A frame the page cannot read is counted and skipped: the next one is drawn as usual.
  let badFrames = 0;
  function onFrame(ev) {
    try {
      if (typeof ev.data === "string") {
        info = JSON.parse(ev.data);
        forgetIdleScans(info.figures);
        showInfo();
      } else {
        onBinary(ev.data);
      }
    } catch (err) {
      badFrames += 1;
      document.body.dataset.badFrames = String(badFrames);
      if (badFrames === 1) console.warn("localmap: skipped a frame", err);
    }
  }

  // A scanner the viewer no longer lists (no scan for a while: its slot went) is not drawn.
  function forgetIdleScans(f) {
    const rates = f && f.scan_rates_hz && typeof f.scan_rates_hz === "object" ? f.scan_rates_hz : null;
    if (!rates) return;
    let changed = false;
    for (const name of [...scans.keys()]) {
      if (!Object.prototype.hasOwnProperty.call(rates, name)) {
        scans.delete(name);
        changed = true;
      }
    }
    if (changed) {
      document.body.dataset.scanners = [...scans.keys()].sort().join(",");
      if (grid) draw();
    }
  }

  function onBinary(buf) {
    const kind = magic(buf);
    if (kind === "LMG1") {
      const first = !grid;
      const g = parseGrid(buf);
      const resized = !grid || grid.width !== g.width || grid.height !== g.height;
      grid = g;
      paintCells(g);
      if (resized && view.fit) fit();
      draw();
      showGrid(g);
      showHover();
      document.title = `localmap · map ${g.seq}${g.stale ? " (stale)" : ""}`;
      document.body.dataset.gridSeq = String(g.seq);
      if (first) document.body.dataset.ready = "true";
    } else if (kind === "LMC1") {
      costmap = parseGrid(buf, 1024);
      paintCells(costmap, costCells, costCtx);
      const toggle = $("show-costmap");
      toggle.disabled = false;
      toggle.parentElement.title = "the mapper's costmap (nav2's inflation), in RViz's costmap colours (c)";
      document.body.dataset.costmapSeq = String(costmap.seq);
      if (grid) draw();
    } else if (kind === "LMA1") {
      age = parseAge(buf);
      if (grid && grid.seq === age.seq) {
        paintCells(grid);
        draw();
      }
    } else if (kind === "LMS1" || kind === "LMSI") {
      const s = parseScan(buf, kind === "LMSI");
      if (s.intensity && $("show-intensity").disabled) {
        $("show-intensity").disabled = false;
        $("show-intensity").parentElement.title = "colour the echoes by the device's intensity (i)";
      }
      if (scans.has(s.name) || scans.size < MAX_SCANS) scans.set(s.name, s);
      document.body.dataset.scanners = [...scans.keys()].sort().join(",");
      if (grid) draw();
    }
  }

  function connect() {
    const url = `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`;
    socket = new WebSocket(url);
    socket.binaryType = "arraybuffer";
    socket.onopen = () => {
      connected = true;
      retry = 500;
      setConn(`live from ${location.host}`, "up");
      showBanners();
    };
    socket.onmessage = onFrame;
    socket.onclose = () => {
      connected = false;
      setConn("disconnected", "down");
      showBanners();
      setTimeout(connect, retry);
      retry = Math.min(retry * 2, 5000);
    };
  }

  // --- input -------------------------------------------------------------------------

  function devicePos(ev) {
    const r = canvas.getBoundingClientRect();
    return [(ev.clientX - r.left) * dpr, (ev.clientY - r.top) * dpr];
  }

  canvas.addEventListener("wheel", (ev) => {
    ev.preventDefault();
    const [sx, sy] = devicePos(ev);
    zoomAt(sx, sy, ev.deltaY < 0 ? 1 : -1);
  }, { passive: false });
  canvas.addEventListener("pointerdown", (ev) => {
    drag = { pos: devicePos(ev), x: view.x, y: view.y };
    canvas.setPointerCapture(ev.pointerId);
    canvas.classList.add("dragging");
  });
  canvas.addEventListener("pointermove", (ev) => {
    hover = devicePos(ev);
    if (drag) {
      view.x = drag.x + Math.round(hover[0] - drag.pos[0]);
      view.y = drag.y + Math.round(hover[1] - drag.pos[1]);
      view.fit = false;
    }
    draw();
    showHover();
  });
  const endDrag = () => {
    drag = null;
    canvas.classList.remove("dragging");
  };
  canvas.addEventListener("pointerup", endDrag);
  canvas.addEventListener("pointercancel", endDrag);
  canvas.addEventListener("pointerleave", () => {
    hover = null;
    draw();
    showHover();
  });
  canvas.addEventListener("dblclick", () => {
    fit();
    draw();
  });
  const centre = () => [canvas.width / 2, canvas.height / 2];
  $("zoom-in").addEventListener("click", () => zoomAt(...centre(), 1));
  $("zoom-out").addEventListener("click", () => zoomAt(...centre(), -1));
  $("zoom-fit").addEventListener("click", () => {
    fit();
    draw();
  });
  window.addEventListener("keydown", (ev) => {
    const c = centre();
    if (ev.key === "+" || ev.key === "=") zoomAt(c[0], c[1], 1);
    else if (ev.key === "-") zoomAt(c[0], c[1], -1);
    else if (ev.key === "s") {
      showScan = !showScan;
      draw();
    } else if (ev.key === "c" && !$("show-costmap").disabled) {
      $("show-costmap").checked = !$("show-costmap").checked;
      showCostmap = $("show-costmap").checked;
      draw();
    } else if (ev.key === "i" && !$("show-intensity").disabled) {
      $("show-intensity").checked = !$("show-intensity").checked;
      showIntensity = $("show-intensity").checked;
      draw();
    } else if (ev.key === "0") {
      fit();
      draw();
    }
  });
  $("show-costmap").addEventListener("change", (ev) => {
    showCostmap = ev.target.checked;
    draw();
  });
  $("show-intensity").addEventListener("change", (ev) => {
    showIntensity = ev.target.checked;
    draw();
  });
  window.addEventListener("resize", resize);

  // The first map by plain HTTP (drawn at once, even before the WebSocket is up), then the
  // live stream; whichever grid is newer wins.
  function firstMap() {
    fetch("grid.bin", { cache: "no-store" })
      .then((r) => (r.ok ? r.arrayBuffer() : null))
      .then((buf) => {
        if (buf && !grid) onBinary(buf);
      })
      .catch(() => {});
  }

  resize();
  firstMap();
  connect();
})();
