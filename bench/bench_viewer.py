"""What the web viewer sends a browser: bytes on the socket per grid frame, with the
WebSocket permessage-deflate extension (what Chromium and Firefox negotiate) and without,
for the demo's room. A byte-counting TCP proxy sits between the page's socket and the viewer.

    python bench/bench_viewer.py [--frames 50] [--write]
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from websockets.asyncio.client import connect

from bench.common import machine, report
from localmap.demo.supervise import Child
from localmap.viewer.frames import GRID_MAGIC

ROOT = Path(__file__).resolve().parents[1]


class CountingProxy:
    """Forwards one TCP port to another and counts the bytes coming back."""

    def __init__(self, target_port: int) -> None:
        self.target_port = target_port
        self.down = 0
        self.port = 0

    async def _pipe(self, r: asyncio.StreamReader, w: asyncio.StreamWriter, *, count: bool) -> None:
        try:
            while data := await r.read(65536):
                if count:
                    self.down += len(data)
                w.write(data)
                await w.drain()
        except (ConnectionError, asyncio.CancelledError):
            pass
        finally:
            w.close()

    async def _handle(self, cr: asyncio.StreamReader, cw: asyncio.StreamWriter) -> None:
        sr, sw = await asyncio.open_connection("127.0.0.1", self.target_port)
        await asyncio.gather(self._pipe(cr, sw, count=False), self._pipe(sr, cw, count=True))

    async def start(self) -> asyncio.Server:
        server = await asyncio.start_server(self._handle, "127.0.0.1", 0)
        self.port = server.sockets[0].getsockname()[1]
        return server


async def measure(viewer_port: int, frames: int, compression: str | None) -> tuple[float, int]:
    """(bytes on the socket per grid frame, bytes of a grid frame's payload)."""
    proxy = CountingProxy(viewer_port)
    server = await proxy.start()
    async with server:
        url = f"ws://127.0.0.1:{proxy.port}/ws"
        origin = f"http://127.0.0.1:{proxy.port}"  # the page as the browser would load it
        async with connect(url, compression=compression, origin=origin, max_size=2**24) as ws:  # type: ignore[arg-type]
            sizes: list[int] = []
            start = None
            while len(sizes) < frames:
                msg = await ws.recv()
                if isinstance(msg, bytes) and msg[:4] == GRID_MAGIC:
                    if start is None:  # the window opens after the first grid frame
                        start = proxy.down
                        continue
                    sizes.append(len(msg))
            assert start is not None
            # Every byte sent down in the window, grids, scans and info frames alike, is
            # charged to the grids: an upper bound of a grid's share.
            per = (proxy.down - start) / len(sizes)
    return per, int(statistics.median(sizes))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=50)
    ap.add_argument("--write", action="store_true")
    ns = ap.parse_args()
    demo = Child("demo", ["-m", "localmap", "demo", "--no-browser", "--http-port", "0"], cwd=ROOT)
    demo.start()
    try:
        url = demo.wait_for(r"live map is at (http://\S+)", timeout=60)[1]
        port = int(url.rstrip("/").rsplit(":", 1)[1])
        raw, payload = asyncio.run(measure(port, ns.frames, None))
        deflated, _ = asyncio.run(measure(port, ns.frames, "deflate"))
    finally:
        demo.stop()
    lines = [
        f"Machine: {machine()}. `python bench/bench_viewer.py` ({ns.frames} grid frames each):",
        "the demo's room; a byte-counting proxy between the page's WebSocket and the viewer.",
        "*Per grid frame* charges every byte sent down in the window (scan and info frames",
        "too) to the grids.",
        "",
        "| WebSocket | grid frame payload | bytes on the socket per grid frame |",
        "|---|---|---|",
        f"| no extension | {payload / 1000:.1f} kB | {raw / 1000:.1f} kB |",
        f"| permessage-deflate (browsers' default) | {payload / 1000:.1f} kB "
        f"| {deflated / 1000:.1f} kB |",
    ]
    report("Viewer: bytes to the browser", lines, write=ns.write)


if __name__ == "__main__":
    main()
